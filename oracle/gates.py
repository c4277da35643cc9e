"""The trusted gate of `--prune`: after each scoring point of a batch's candidates, train on or stop.

    host --Pruning--> evaluate_batch --Gate (one per batch)--> executor --CandidateGate (one per job)--> evaluate

The host says which rule and gives the evidence (`Pruning`: the rule, its parameters, and the curves of
the run's fully trained candidates of earlier rounds, read from its own observation log). The batch
gets one `Gate` over its dispatched candidates (cache hits and duplicates never train, so never take
part). The executor hands each job's evaluation a `CandidateGate`: after the clean scorer scored a
point, `evaluate` asks it, and answers the waiting learner.

Decisions depend only on scores the oracle computed (oracle/stopping.py), so they are the same however
the threads are scheduled: the median rule looks at earlier rounds only and never waits; halving waits
at each rung until every candidate of the batch still training has reached it or ended (a barrier:
`leave` releases it for a candidate that failed or finished), then decides for all at once. A decision,
once made, is kept: a job that runs again (a Ray worker that died) gets the same answer at the same point.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

from oracle.stopping import (
    DEFAULT_RULES,
    StopRules,
    Verdict,
    halving_verdicts,
    margin,
    median_verdict,
    rung_points,
)

StopRule = Literal["median", "halving"]
STOP_RULES: tuple[StopRule, ...] = ("median", "halving")


@dataclass(frozen=True)
class ScoringPoint:
    """One candidate's metric at one scoring point, as its clean scorer computed it."""

    index: int
    """k: the point's place among the candidate's scoring points, from 0."""
    points: int
    """P: how many scoring points its whole budget has."""
    units: int
    """What it had trained there, in the task's budget unit (timesteps, or training episodes)."""
    curve: tuple[float, ...]
    """The metric at points 0..k, this one last."""


@dataclass(frozen=True)
class Decision:
    """A gate's answer at a scoring point, as the executor hands it to `evaluate`."""

    verdict: Verdict
    rule: StopRule
    cpu: int | None = None
    """The CPU to train on from here (a candidate that waited at a barrier may get another), or None."""


class CandidateGate(Protocol):
    """One job's view of the gate: what `evaluate` asks after each scored point but the last."""

    def decide(self, point: ScoringPoint) -> Decision: ...


class Gate(Protocol):
    """A batch's gate; thread-safe. `decide` may block (halving's rungs are barriers)."""

    rule: StopRule
    blocks: bool
    """Whether `decide` can wait for other candidates (then a waiting candidate's CPU is free)."""

    def decide(self, candidate: int, point: ScoringPoint) -> Verdict: ...

    def leave(self, candidate: int) -> None:
        """The candidate's evaluation ended (trained, stopped or failed): never wait for it again."""


@dataclass(frozen=True)
class Pruning:
    """What the host asks for: a stopping rule, its parameters, and the evidence from earlier rounds."""

    rule: StopRule
    history: tuple[tuple[float, ...], ...] = ()
    """The acceptance curves (one value per scoring point) of the run's fully trained candidates of
    earlier rounds, on the same profile: `fully_trained_curves` reads them from results or records."""
    rules: StopRules = field(default_factory=StopRules)

    def gate(self, candidates: int) -> Gate:
        """The gate of a batch of `candidates` dispatched jobs (numbered 0..candidates-1)."""
        if self.rule == "median":
            return MedianGate(self.history, self.rules)
        if self.rule == "halving":
            return HalvingGate(candidates, self.history, self.rules)
        raise ValueError(f"stopping rule {self.rule!r}: use one of {', '.join(STOP_RULES)}")


def fully_trained_curves(results: Iterable, key: str) -> tuple[tuple[float, ...], ...]:
    """The acceptance curves of the results (CandidateResult or the host's CandidateRecord) that trained
    their whole budget: scored, not stopped, not a duplicate of another (each training counts once)."""
    curves = []
    for r in results:
        if r.ok and not r.duplicate and getattr(r, "stopped_at", None) is None and key in r.series:
            curves.append(tuple(r.series[key].values))
    return tuple(curves)


class MedianGate:
    """The median rule: each candidate against earlier rounds' fully trained ones; never waits."""

    rule: StopRule = "median"
    blocks = False

    def __init__(self, history: Sequence[Sequence[float]], rules: StopRules = DEFAULT_RULES):
        self.history, self.rules = history, rules

    def decide(self, candidate: int, point: ScoringPoint) -> Verdict:
        return median_verdict(point.curve, point.points, self.history, self.rules)

    def leave(self, candidate: int) -> None:
        pass


class HalvingGate:
    """Successive halving over one batch, each rung a barrier of the candidates still training."""

    rule: StopRule = "halving"
    blocks = True

    def __init__(self, candidates: int, history: Sequence[Sequence[float]], rules: StopRules = DEFAULT_RULES):
        self.history, self.rules = history, rules
        self._training = set(range(candidates))
        self._reached: dict[int, dict[int, float]] = {}  # rung point -> candidate -> best so far
        self._decided: dict[int, dict[int, Verdict]] = {}
        self._changed = threading.Condition()

    def decide(self, candidate: int, point: ScoringPoint) -> Verdict:
        k = point.index
        if k not in rung_points(point.points, self.rules):
            return Verdict.go_on()
        with self._changed:
            if k not in self._decided:
                self._reached.setdefault(k, {})[candidate] = max(point.curve)
                self._changed.notify_all()
                self._changed.wait_for(lambda: k in self._decided or self._training <= set(self._reached[k]))
                if k not in self._decided:
                    self._decide(k, point.points)
            return self._decided[k].get(candidate, Verdict.go_on())

    def _decide(self, k: int, points: int) -> None:
        at_rung = {c: best for c, best in self._reached[k].items() if c in self._training}
        verdicts = halving_verdicts(at_rung, k, points, margin(self.history, k, self.rules), self.rules)
        self._decided[k] = verdicts
        self._training -= {c for c, v in verdicts.items() if v.stop}
        self._changed.notify_all()

    def leave(self, candidate: int) -> None:
        with self._changed:
            self._training.discard(candidate)
            self._changed.notify_all()


@dataclass
class BoundGate:
    """A batch gate seen from one of its jobs, for an executor that needs nothing more."""

    gate: Gate
    candidate: int

    def decide(self, point: ScoringPoint) -> Decision:
        return Decision(self.gate.decide(self.candidate, point), self.gate.rule)
