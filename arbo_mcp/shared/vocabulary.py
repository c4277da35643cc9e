"""The words the records use, defined once: a round's mode and a candidate's named failure.

Steering: the schedule ψ picks a steering prompt, `explore` or `exploit` (`Steering`); a run whose
schedule is `none` gives no steering prompt at all, and its rounds record the mode `none`. So `Mode`,
the mode a round ran in (round.json, the journal, the observation line), is a `Steering` or `none`;
only a `Steering` has a steering prompt. The schedule decides which (`ScheduleConfig.mode_of`).

Failures: the oracle names what went wrong with a candidate, the records carry the name, the server
filters on it; none of them may import another, so the name lives here.
"""

from __future__ import annotations

from typing import Final, Literal

__all__ = ["NO_STEERING", "FailureKind", "Mode", "Steering"]

Steering = Literal["explore", "exploit"]
"""A steering prompt, as ψ picks it: explore (a new explore branch) or exploit (refine on main)."""

NO_STEERING: Final = "none"
"""The mode of a round under the schedule `none`: no steering prompt."""

Mode = Literal[Steering, "none"]
"""The mode a round ran in: its steering, or `none` when the run's schedule is `none`."""

FailureKind = Literal[
    "syntax", "contract", "exception", "nan_reward", "timeout", "memory", "killed", "internal"
]
"""Named failures of a candidate, as the oracle names them. `internal` is the oracle's own fault, never
the candidate's."""
