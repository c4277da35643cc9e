"""The local executor: a round's candidates in parallel on this machine, one CPU each (the default)."""

from __future__ import annotations

import os
import queue
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

from oracle.evaluation import evaluate
from oracle.job import CandidateJob, Progress
from oracle.results import CandidateResult


class LocalExecutor:
    """A thread per concurrent candidate, each running `evaluate` (three fresh processes) on a CPU of
    its own; `workers` candidates at once (default: one per CPU this process may use)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers

    def run(self, jobs: Sequence[CandidateJob], progress: Progress | None = None) -> list[CandidateResult]:
        allowed = sorted(os.sched_getaffinity(0))
        slots = self.workers or len(allowed)
        # Each concurrent candidate gets a CPU of its own, for its learner, worker and scorer together.
        cpus: queue.SimpleQueue[int] = queue.SimpleQueue()
        for k in range(slots):
            cpus.put(allowed[k % len(allowed)])

        def run(job: CandidateJob) -> CandidateResult:
            cpu = cpus.get()
            try:
                return evaluate(job.model_copy(update={"cpu": cpu}), progress=progress)
            finally:
                cpus.put(cpu)

        with ThreadPoolExecutor(max_workers=slots) as pool:
            return list(pool.map(run, jobs))
