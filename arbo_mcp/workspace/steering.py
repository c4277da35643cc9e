"""The steering prompt of one round: the branch protocol, what is true of the run now (its incumbent, what
its schedule does with the rounds left) and what the round's mode asks for.

Standard library only: the host renders it into round.json, the server serves it in the round prompt.
"""

from __future__ import annotations

from typing import Protocol

from arbo_mcp.shared.vocabulary import Steering

__all__ = ["IncumbentView", "ScheduleView", "schedule_plan", "steering_prompt"]


class IncumbentView(Protocol):
    """The best candidate so far, as the prompts show it."""

    @property
    def file(self) -> str: ...

    @property
    def score(self) -> float: ...

    @property
    def commit(self) -> str: ...


_BRANCH_PROTOCOL = """\
# Search mode: {mode}

You do all git work yourself through the tools `checkout`, `merge` and `commit_round`; the host never \
touches git. `main` is the incumbent's line, where exploit rounds refine it, and every explore probe \
lives on its own `explore/<name>` branch, started from the bootstrap commit `{bootstrap_sha}`. Every \
round ends with exactly one commit, made by `commit_round` on a named branch, never on a detached HEAD. \
The host accepts or rejects the round by score alone, whichever branch you chose.{situation}
"""

_NO_INCUMBENT = (
    "No round has been accepted yet: there is no incumbent, and `main` holds no accepted candidate."
)
_AN_INCUMBENT = (
    "The incumbent is `{file}` (score {score:.6g}), committed at `{commit}`; `get_lineage` shows whether "
    "`main` contains that commit yet."
)
_UNSAID = object()

_EXPLORE = """\
This round explores. Propose candidates that differ in structure from what has been tried: a \
different method, not the same method with other constants. Call `checkout` with a new branch \
`explore/<short-name>`, naming the idea in a few lowercase words; it is created from the bootstrap \
commit `{bootstrap_sha}`, not from `main` or an earlier probe. Then write the candidates and make the \
round's one commit there.

search_mode: explore
"""

_EXPLOIT = """\
This round exploits. Refine the incumbent: keep its method and improve it (tune it, repair it, \
combine it with what else worked) rather than discarding what works. Call `checkout` with `main`. If \
the winning probe still lives on an `explore/*` branch that `main` does not contain yet (`get_lineage` \
shows this), fold it into `main` with `merge` before you write. Then write the candidates and make the \
round's one commit on `main`.

search_mode: exploit
"""


class ScheduleView(Protocol):
    """What the steering prompt says of the schedule (host.schedule.ScheduleConfig has it)."""

    kind: str
    n0: int
    mu: int
    nu: int


def schedule_plan(schedule: ScheduleView, round_number: int, rounds_left: int) -> str:
    """What the schedule will do with this run, as one paragraph: true of this run's settings and of
    the rounds its budget has left (`rounds_left`, this one included)."""
    if schedule.kind in ("explore-only", "exploit-only"):
        rule = f"This run's schedule steers every round to {schedule.kind.removesuffix('-only')}."
    else:
        rule = (
            f"The schedule explores for the first {schedule.n0} rounds and until a round is accepted, then "
            f"exploits; after {schedule.mu} rejected exploit rounds in a row it explores again, for at most "
            f"{schedule.nu} rounds."
        )
    last = round_number + rounds_left - 1
    where = (
        f" This is round {round_number}; the budget leaves at most {rounds_left} rounds, this one included"
    )
    if schedule.kind == "alternating" and last <= schedule.n0:
        return rule + where + f": the search ends by round {last}, before the schedule would exploit."
    return rule + where + "."


def steering_prompt(
    mode: Steering, *, bootstrap_sha: str, incumbent: IncumbentView | object | None = _UNSAID, plan: str = ""
) -> str:
    """The steering prompt of a round in `mode` (explore or exploit): the branch protocol and what this mode
    asks for.

    Given `incumbent` (None: there is none yet), it says whether the search has an incumbent and where;
    given `plan` (`schedule_plan`), what the schedule will do next. Left out, neither is said."""
    if mode == "explore":
        guidance = _EXPLORE
    elif mode == "exploit":
        guidance = _EXPLOIT
    else:
        raise ValueError(f"unknown mode {mode!r}; a mode is 'explore' or 'exploit'")
    situation = []
    if incumbent is None:
        situation.append(_NO_INCUMBENT)
    elif incumbent is not _UNSAID:
        situation.append(
            _AN_INCUMBENT.format(file=incumbent.file, score=incumbent.score, commit=incumbent.commit)
        )
    if plan:
        situation.append(plan)
    fields = {"mode": mode, "bootstrap_sha": bootstrap_sha}
    protocol = _BRANCH_PROTOCOL.format(**fields, situation="".join(f"\n\n{p}" for p in situation))
    return protocol + "\n" + guidance.format(**fields)
