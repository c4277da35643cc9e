"""The schedule ψ: which steering prompt the next round gets, from the acceptance record alone.

This is the only scripted decision rule of the search (the method's Algorithm 1). It sees whether each
past round was accepted and which mode it ran in, and whether an incumbent exists; it never sees
candidate code, scores or the agent's notes.

Public surface:

- `ScheduleConfig`: the schedule's `kind` (default `alternating`) and the frozen constants `n0`, `mu`,
  `nu` (defaults 5, 20, 5).
- `next_mode(t, accepted, modes, has_incumbent, n0=5, mu=20, nu=5)`: the mode of round `t` under ψ.
- `ScheduleConfig.mode_of(...)`: the mode of round `t` under the configured kind: ψ for
  `alternating`, always explore for `explore-only`, always exploit for `exploit-only`, and `none` (no
  steering prompt) for `none`, the paper's ablations of the schedule.

ψ picks a `Steering` (explore or exploit); a round's `Mode` is a steering or `none` (both are
`arbo_mcp.shared.vocabulary`'s, the one definition the records, the prompts and the server use).

The rule, for the round `t` about to start (rounds are 1-based, the records cover rounds 1..t-1):

1. explore while `t <= n0` or no incumbent exists;
2. otherwise explore if the last `mu` or more rounds were all rejected *exploit* rounds (this opens a
   burst; explore rounds, accepted or not, break the run, so the count restarts after every burst);
3. otherwise keep exploring while a burst is under way: the rounds just before `t` that came after
   round `n0` ran in explore mode, there are fewer than `nu` of them, and the last one was rejected;
4. otherwise exploit.

A burst therefore lasts at most `nu` rounds and ends early after its first accepted round. A round with
no commit counts as rejected; deciding that is the host's job, not this module's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import get_args

from pydantic import BaseModel, ConfigDict, Field

from arbo_mcp.shared.vocabulary import NO_STEERING, Mode, Steering
from arbo_mcp.workspace.variants import Schedule

__all__ = ["ScheduleConfig", "next_mode"]

_N0 = 5
_MU = 20
_NU = 5


class ScheduleConfig(BaseModel):
    """The schedule's constants, frozen in `run.toml` for the whole search.

    All three are at least 1. Round 1 always explores (no incumbent exists yet), so `n0 = 0` would act
    exactly like `n0 = 1`; `mu = 0` would explore forever; `nu = 0` would still open a one-round burst,
    acting like `nu = 1`. Forbidding those values keeps every setting meaning what it says.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    kind: Schedule = "alternating"
    """The steering of each round: alternating (Algorithm 1, with --n0/--mu/--nu), always explore
    (explore-only), always exploit (exploit-only), or none (no steering, no branch rules, one agent
    launch for the whole budget)."""
    n0: int = Field(_N0, ge=1)
    """Opening explore rounds: rounds that explore unconditionally at the start of the search."""
    mu: int = Field(_MU, ge=1)
    """Rejected exploits before a burst: consecutive rejected exploit rounds after which the schedule
    explores again."""
    nu: int = Field(_NU, ge=1)
    """Longest explore burst, in rounds; an accepted round ends it sooner."""

    def next_mode(
        self, t: int, accepted: Sequence[bool], modes: Sequence[Steering], has_incumbent: bool
    ) -> Steering:
        """The mode of round `t` under these constants (see `next_mode`)."""
        return next_mode(t, accepted, modes, has_incumbent, n0=self.n0, mu=self.mu, nu=self.nu)

    def mode_of(self, t: int, accepted: Sequence[bool], modes: Sequence[Mode], has_incumbent: bool) -> Mode:
        """The mode of round `t` under this schedule's kind; `none` means no steering prompt.

        Only `alternating` reads the record; the record's modes are then all explore or exploit, since
        a run keeps its kind for good.
        """
        if self.kind == "explore-only":
            return "explore"
        if self.kind == "exploit-only":
            return "exploit"
        if self.kind == "none":
            return NO_STEERING
        return self.next_mode(t, accepted, modes, has_incumbent)


def next_mode(
    t: int,
    accepted: Sequence[bool],
    modes: Sequence[Steering],
    has_incumbent: bool,
    n0: int = _N0,
    mu: int = _MU,
    nu: int = _NU,
) -> Steering:
    """The steering mode of round `t`, given the acceptance record and modes of rounds 1..t-1.

    `accepted[i]` and `modes[i]` describe round `i + 1`. `has_incumbent` says whether any round so far
    produced an incumbent (with the method's acceptance rule it equals `any(accepted)`, but the host's
    own state is what counts). Raises `ValueError` on records that do not describe rounds 1..t-1.
    """
    ScheduleConfig(n0=n0, mu=mu, nu=nu)
    if t < 1:
        raise ValueError(f"round index t must be at least 1, got {t}")
    if len(accepted) != t - 1 or len(modes) != t - 1:
        raise ValueError(
            f"round {t} needs the records of rounds 1..{t - 1}: "
            f"got {len(accepted)} acceptances and {len(modes)} modes"
        )
    unknown = sorted({m for m in modes if m not in get_args(Steering)})
    if unknown:
        raise ValueError(f"unknown modes {unknown}; a mode is 'explore' or 'exploit'")

    if t <= n0 or not has_incumbent:
        return "explore"

    rejected_exploits = _trailing(range(t - 1), lambda i: not accepted[i] and modes[i] == "exploit")
    # Only rounds after n0 count: the opening explore rounds are not a burst.
    burst = _trailing(range(n0, t - 1), lambda i: modes[i] == "explore")
    if rejected_exploits >= mu or (0 < burst < nu and not accepted[t - 2]):
        return "explore"
    return "exploit"


def _trailing(indices: range, holds: Callable[[int], bool]) -> int:
    """How many of the last `indices`, read backwards, satisfy `holds` before the first that does not."""
    count = 0
    for i in reversed(indices):
        if not holds(i):
            break
        count += 1
    return count
