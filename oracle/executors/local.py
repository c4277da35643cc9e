"""The local executor: a round's candidates in parallel on this machine, one CPU each (the default)."""

from __future__ import annotations

import os
import queue
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

from oracle.evaluation import evaluate
from oracle.gates import BoundGate, Decision, Gate, ScoringPoint
from oracle.job import CandidateJob, Progress
from oracle.results import CandidateResult


class LocalExecutor:
    """A thread per concurrent candidate, each running `evaluate` (three fresh processes) on a CPU of
    its own; `workers` candidates at once (default: one per CPU this process may use).

    With a gate that waits (halving's rungs), every job gets a thread, and a candidate waiting at a
    rung gives its CPU back: the candidates that have not reached the rung yet (some not started) train
    on it, and no rung waits for a candidate that cannot get a CPU. After the rung it takes a free CPU
    again, maybe another one; its processes move there."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers

    def run(
        self, jobs: Sequence[CandidateJob], progress: Progress | None = None, gate: Gate | None = None
    ) -> list[CandidateResult]:
        allowed = sorted(os.sched_getaffinity(0))
        slots = self.workers or len(allowed)
        # Each concurrent candidate gets a CPU of its own, for its learner, worker and scorer together.
        cpus: queue.SimpleQueue[int] = queue.SimpleQueue()
        for k in range(slots):
            cpus.put(allowed[k % len(allowed)])

        def run(index: int) -> CandidateResult:
            seat = _Seat(gate, index, cpus, cpus.get()) if gate is not None else None
            cpu = seat.cpu if seat is not None else cpus.get()
            try:
                job = jobs[index].model_copy(update={"cpu": cpu})
                return evaluate(job, progress=progress, gate=seat)
            finally:
                if seat is not None:
                    gate.leave(index)
                    cpu = seat.cpu
                cpus.put(cpu)

        threads = len(jobs) if gate is not None and gate.blocks else slots
        with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
            return list(pool.map(run, range(len(jobs))))


class _Seat:
    """One job's view of the gate on this machine: a CPU held while training, given back while waiting."""

    def __init__(self, gate: Gate, candidate: int, cpus: queue.SimpleQueue[int], cpu: int):
        self.bound = BoundGate(gate, candidate)
        self.blocks = gate.blocks
        self.cpus, self.cpu = cpus, cpu

    def decide(self, point: ScoringPoint) -> Decision:
        if not self.blocks:
            return self.bound.decide(point)
        self.cpus.put(self.cpu)
        try:
            decision = self.bound.decide(point)
        finally:
            self.cpu = self.cpus.get()
        if decision.verdict.stop:
            return decision
        return Decision(decision.verdict, decision.rule, cpu=self.cpu)
