"""What the round texts say of one round: its number, folder, budget, incumbent and deadline, as one
frozen value, checked once when it is made (a round number, N_max or budget below 1, or a negative count,
is refused with the name of the value).

Standard library only: the host and the server both render the texts that read it (`prompts.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

from arbo_mcp.workspace.steering import IncumbentView

__all__ = ["Incumbent", "RoundFacts"]


@dataclass(frozen=True)
class Incumbent:
    """A plain incumbent record."""

    file: str
    """Workspace path of the candidate file, e.g. `iteration_003/reward2.py`."""
    score: float
    """Its acceptance score."""
    commit: str
    """The commit that holds it."""


@dataclass(frozen=True)
class RoundFacts:
    """One round as the instruction and the session prompt fill it in."""

    round_number: int
    """The round, from 1."""
    candidate_dir: str
    """The round's candidate folder, e.g. `iteration_012`."""
    acceptance_key: str
    """The task's acceptance metric, the score every candidate gets."""
    n_max: int
    """The most candidates the round may hold (N_max)."""
    samples_used: int
    """Candidate files spent before this round."""
    max_samples: int
    """The search's sample budget."""
    attempts_used: int
    """Rounds spent before this round, committed or not."""
    max_attempts: int
    """The search's round budget."""
    incumbent: IncumbentView | None = None
    """The best candidate so far; None while no round has been accepted."""
    deadline: str | None = None
    """When the round's commit is due (ISO 8601), or None for no deadline."""

    def __post_init__(self) -> None:
        for name in ("round_number", "n_max", "max_samples", "max_attempts"):
            value = getattr(self, name)
            if value < 1:
                raise ValueError(f"{name} must be at least 1, got {value}")
        if self.samples_used < 0 or self.attempts_used < 0:
            raise ValueError("samples_used and attempts_used cannot be negative")
