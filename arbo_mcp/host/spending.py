"""What a search has spent, read from its observation log alone, and when its budgets end it.

A search ends before a round would open once any of its budgets is spent:

- samples:  `samples_used >= budget` (one sample per candidate trained, failures and repeats included);
- attempts: `attempts_used >= max_attempts` (one per round, rounds without a commit included);
- training (only with `--train-budget N`): `trained >= N`, where `trained` is the sum of the `trained`
  of every candidate in the log, in the task's budget unit (timesteps, or training episodes for a task
  budgeted in episodes): the whole profile for a candidate that trained it, what it reached for one a
  stopping rule ended early or that failed, 0 for a repeat (it trained nothing). A round that opens
  trains all its candidates, so the last round may pass N, by at most one round's training.

`cpu_seconds` is the sum of the candidates' own (learner, sandboxed reward worker, scorer; 0 for a
repeat): the training's CPU, not the agent's nor the host's. Pure: the same lines give the same counts,
which is what lets `arbo summary`, `arbo experiment status` and the report say what a run cost without
any number the host did not write.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from arbo_mcp.host.runconfig import RunOptions
from arbo_mcp.workspace import CandidateRecord, Observation


@dataclass(frozen=True)
class Spent:
    """A search's spending so far."""

    samples: int = 0
    attempts: int = 0
    trained: int = 0
    """Training in the task's budget unit, over every candidate (see the module)."""
    cpu_seconds: float = 0.0
    """CPU seconds of the candidates' processes."""
    stopped: int = 0
    """Candidates a stopping rule (--prune) ended early."""

    @classmethod
    def of(cls, observations: Sequence[Observation]) -> Spent:
        """The spending of the rounds `observations` hold."""
        candidates = [c for o in observations for c in o.raw.candidates]
        last = observations[-1] if observations else None
        return cls(
            samples=last.samples_used if last else 0,
            attempts=last.attempts_used if last else 0,
            trained=trained(candidates),
            cpu_seconds=sum(c.cpu_seconds for c in candidates),
            stopped=sum(c.stopped_at is not None for c in candidates),
        )

    @property
    def cpu_hours(self) -> float:
        return self.cpu_seconds / 3600

    def finished(self, options: RunOptions) -> bool:
        """True once a budget of `options` is spent: no round opens."""
        return (
            self.samples >= options.budget
            or self.attempts >= options.max_attempts
            or (options.train_budget is not None and self.trained >= options.train_budget)
        )

    def train_left(self, options: RunOptions) -> int | None:
        """Training not spent yet (0 once spent); None without a training budget."""
        return None if options.train_budget is None else max(0, options.train_budget - self.trained)

    def after(self, records: Iterable[CandidateRecord]) -> Spent:
        """The spending once a round that trained `records` is recorded."""
        records = list(records)
        return Spent(
            samples=self.samples + len(records),
            attempts=self.attempts + 1,
            trained=self.trained + trained(records),
            cpu_seconds=self.cpu_seconds + sum(c.cpu_seconds for c in records),
            stopped=self.stopped + sum(c.stopped_at is not None for c in records),
        )


def trained(candidates: Iterable[CandidateRecord]) -> int:
    """The training the candidates spent, in the task's budget unit."""
    return sum(c.trained for c in candidates)


def spent_line(spent: Spent, options: RunOptions, unit: str) -> str:
    """`trained 12,288/20,000 timesteps (2 stopped early), 0.02 CPU-hours`: a run's training cost."""
    of = "" if options.train_budget is None else f"/{options.train_budget:,}"
    stopped = f" ({spent.stopped} stopped early)" if spent.stopped else ""
    return f"trained {spent.trained:,}{of} {unit}{stopped}, {spent.cpu_hours:.2f} CPU-hours"


def unit_of(profile) -> str:
    """The budget unit of a task's `BudgetProfile`: `training episodes` where it sets them, else `timesteps`."""
    return "training episodes" if profile.episodes else "timesteps"
