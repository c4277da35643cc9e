"""evaluate_batch(): a round's candidates through an executor, with the host's cache around it."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import tasks
from oracle.cache import ResultCache
from oracle.evaluation import duplicate_of
from oracle.executors.local import LocalExecutor
from oracle.gates import Pruning
from oracle.job import CandidateJob, Progress, profile_label
from oracle.normalise import code_sha
from oracle.results import CandidateResult

if TYPE_CHECKING:
    from oracle.executors import Executor


def evaluate_batch(
    jobs: Sequence[CandidateJob],
    *,
    cache: ResultCache | None = None,
    progress: Progress | None = None,
    executor: Executor | None = None,
    pruning: Pruning | None = None,
) -> list[CandidateResult]:
    """Evaluate a round's candidates concurrently, one training per candidate; results in `jobs`' order.

    Jobs with the same task, budget, seed and normalised code train once: the later ones come back as
    duplicates, and so does code the cache already holds. The cache is read before anything is
    dispatched and written after, here on the host, whatever the executor: `executor` (default:
    `LocalExecutor()`, a pool on this machine with a CPU per candidate) only trains. `pruning` (a
    stopping rule and its evidence, oracle/gates.py) gates the dispatched jobs; None trains every one
    its whole budget.
    """
    keys = [_key(job) for job in jobs]  # a bad invocation (task, profile) fails before anything trains
    first: dict[tuple[str, str, int, str], int] = {}
    for index, key in enumerate(keys):
        first.setdefault(key, index)
    done: dict[int, CandidateResult] = {}
    misses: list[int] = []
    for index in sorted(set(first.values())):
        started = time.monotonic()
        job = jobs[index]
        cached = cache.get(*keys[index]) if cache is not None else None
        if cached is None:
            misses.append(index)
        else:
            done[index] = duplicate_of(cached, job.file, time.monotonic() - started)
    if misses:
        executor = executor or LocalExecutor()
        gate = pruning.gate(len(misses)) if pruning is not None else None
        dispatched = executor.run([jobs[i] for i in misses], progress, gate)
        for index, result in zip(misses, dispatched, strict=True):
            if cache is not None:
                cache.put(result)
            done[index] = result
    results = []
    for index, job in enumerate(jobs):
        original = first[keys[index]]
        if original == index:
            results.append(done[index])
        else:
            results.append(duplicate_of(done[original], job.file, 0.0))
    return results


def _key(job: CandidateJob) -> tuple[str, str, int, str]:
    """What makes two jobs one training: task, budget (as the cache labels it), seed and normalised code."""
    budget = tasks.make(job.task_id).spec.profile(job.profile)
    return (
        job.task_id,
        profile_label(job.profile, job.timesteps, budget.timesteps),
        job.seed,
        code_sha(job.code),
    )
