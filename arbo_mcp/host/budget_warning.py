"""The one-line warning `arbo run` prints when a run's budget ends the search before ψ ever exploits."""

from __future__ import annotations

import math

from arbo_mcp.host.schedule import ScheduleConfig

__all__ = ["never_exploits"]


def never_exploits(schedule: ScheduleConfig, budget: int, n_max: int, max_attempts: int) -> str | None:
    """The warning when the budget gives the alternating schedule no exploit round, else None.

    ψ explores for the first n0 rounds (and until a round is accepted), so a search of n0 rounds or
    fewer never exploits. The rounds counted are those the budget gives an agent that writes N_max
    candidates a round (an agent that writes fewer gets more rounds, up to --max-attempts)."""
    if schedule.kind != "alternating":
        return None
    rounds = min(max_attempts, math.ceil(budget / n_max))
    if rounds > schedule.n0:
        return None
    need = (schedule.n0 + 1) * n_max
    if max_attempts <= schedule.n0:
        fix = f"give --max-attempts {schedule.n0 + 1} or more"
        fix += f" and --budget {need} or more" if budget < need else ""
    else:
        fix = f"give --budget {need} or more"
    return (
        f"warning: --budget {budget} at --n-max {n_max} gives at most {rounds} rounds (--max-attempts "
        f"{max_attempts}), no more than --n0 {schedule.n0}: the schedule explores for its first "
        f"{schedule.n0} rounds, so this search never exploits; {fix}, or lower --n0."
    )
