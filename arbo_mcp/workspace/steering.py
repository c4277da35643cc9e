"""The steering prompt of one round: the branch protocol, what is true of the run now (its incumbent, what
its schedule does with the rounds left) and what the round's mode asks for.

Under `--history none` (a variant whose `results_shown` is False) the texts name no incumbent and no
earlier round: the protocol says every round starts from the bootstrap commit alone, explore asks for
candidates that differ from one another, exploit for variants of one method the agent chooses.

Standard library only: the host renders it into round.json, the server serves it in the round prompt.
"""

from __future__ import annotations

from typing import Protocol

from arbo_mcp.shared.vocabulary import Steering
from arbo_mcp.workspace.variants import Variant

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

_BRANCH_PROTOCOL_BLIND = """\
# Search mode: {mode}

You do all git work yourself through the tools `checkout`, `merge` and `commit_round`; the host never \
touches git. This run shows you nothing of earlier rounds: every round starts in a fresh workspace that \
holds the bootstrap commit `{bootstrap_sha}` alone, with no earlier round's branches, commits or files, \
and no result of any round is shown to you. Every round ends with exactly one commit, made by \
`commit_round` on `main` or on an `explore/<name>` branch started from the bootstrap commit, never on a \
detached HEAD. The host trains and scores every candidate and keeps the best.{situation}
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


_EXPLORE_BLIND = """\
This round explores. Propose candidates that differ from one another in structure: different methods, \
not one method with other constants. Call `checkout` with a new branch `explore/<short-name>`, naming \
the idea in a few lowercase words; it is created from the bootstrap commit `{bootstrap_sha}`. Then \
write the candidates and make the round's one commit there.

search_mode: explore
"""

_EXPLOIT_BLIND = """\
This round exploits. With no result to go on, choose the one method you judge most likely to reach the \
goal and propose careful variants of it (its weights, its shaping, its thresholds) rather than \
unrelated ideas. Call `checkout` with `main`. Then write the candidates and make the round's one commit \
on `main`.

search_mode: exploit
"""

_FULL = Variant()


class ScheduleView(Protocol):
    """What the steering prompt says of the schedule (host.schedule.ScheduleConfig has it)."""

    kind: str
    n0: int
    mu: int
    nu: int


def schedule_plan(
    schedule: ScheduleView, round_number: int, rounds_left: int, variant: Variant = _FULL
) -> str:
    """What the schedule will do with this run, as one paragraph: true of this run's settings and of
    the rounds its budget has left (`rounds_left`, this one included). Where `variant` shows no results,
    ψ reads an empty acceptance record, so `alternating` explores every round."""
    blind = not variant.results_shown
    if schedule.kind in ("explore-only", "exploit-only"):
        rule = f"This run's schedule steers every round to {schedule.kind.removesuffix('-only')}."
    elif blind:
        rule = (
            "This run's schedule steers every round to explore: it would exploit after an accepted round, "
            "and in this run it reads no results."
        )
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
    if schedule.kind == "alternating" and last <= schedule.n0 and not blind:
        return rule + where + f": the search ends by round {last}, before the schedule would exploit."
    return rule + where + "."


def steering_prompt(
    mode: Steering,
    *,
    bootstrap_sha: str,
    incumbent: IncumbentView | object | None = _UNSAID,
    plan: str = "",
    variant: Variant = _FULL,
) -> str:
    """The steering prompt of a round in `mode` (explore or exploit): the branch protocol and what this mode
    asks for.

    Given `incumbent` (None: there is none yet), it says whether the search has an incumbent and where;
    given `plan` (`schedule_plan`), what the schedule will do next. Left out, neither is said. Where
    `variant` shows no results, the history-free texts, and never an incumbent."""
    blind = not variant.results_shown
    if mode == "explore":
        guidance = _EXPLORE_BLIND if blind else _EXPLORE
    elif mode == "exploit":
        guidance = _EXPLOIT_BLIND if blind else _EXPLOIT
    else:
        raise ValueError(f"unknown mode {mode!r}; a mode is 'explore' or 'exploit'")
    situation = [] if blind else _incumbent_line(incumbent)
    if plan:
        situation.append(plan)
    fields = {"mode": mode, "bootstrap_sha": bootstrap_sha}
    template = _BRANCH_PROTOCOL_BLIND if blind else _BRANCH_PROTOCOL
    protocol = template.format(**fields, situation="".join(f"\n\n{p}" for p in situation))
    return protocol + "\n" + guidance.format(**fields)


def _incumbent_line(incumbent: IncumbentView | object | None) -> list[str]:
    if incumbent is _UNSAID:
        return []
    if incumbent is None:
        return [_NO_INCUMBENT]
    return [_AN_INCUMBENT.format(file=incumbent.file, score=incumbent.score, commit=incumbent.commit)]
