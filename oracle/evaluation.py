"""evaluate(job): train one candidate reward and score it. Three fresh processes per candidate.

learner  (python -m oracle.learner)  trusted: env, SB3, checkpoints; starts the reward worker
worker   (oracle/reward_worker.py)   untrusted: the candidate file alone, sandboxed
scorer   (python -m oracle.scorer)   trusted, clean: checkpoint weights in, metric out

The steps, each its own module: the cache and the static check here; training (oracle/training.py),
which leaves a `Training`; scoring (oracle/scoring.py), a function of the task, the training and the job.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import traceback
from pathlib import Path

import tasks
from oracle.cache import ResultCache
from oracle.job import CandidateJob, Progress, profile_label
from oracle.normalise import code_sha
from oracle.recording import record_failure
from oracle.results import CandidateError, CandidateResult
from oracle.scoring import score, unscored
from oracle.training import train
from tasks.contract import ContractViolation, check_source

__all__ = ["CandidateJob", "Progress", "evaluate", "profile_label"]


def _refused_before_training(code: str, file: str) -> CandidateError | None:
    """The file's `syntax` or `contract` failure by the one static rule, found without starting a learner."""
    try:
        check_source(code, file)
    except SyntaxError as error:
        where = f"line {error.lineno}" if error.lineno else "unknown line"
        return CandidateError(
            kind="syntax",
            message=f"{error.msg} ({file}, {where})",
            traceback="".join(traceback.format_exception_only(error)),
        )
    except ContractViolation as error:
        return CandidateError(kind="contract", message=str(error))
    return None


def evaluate(
    job: CandidateJob, *, cache: ResultCache | None = None, progress: Progress | None = None
) -> CandidateResult:
    """Train the task's fixed configuration on `job.code`'s reward and score the best checkpoint.

    The job says everything about the candidate: its budget (`timesteps` overrides the profile's;
    checkpoints and episodes stay the profile's), its sandbox `limits`, its `cpu`, where it records to
    Rerun (`recording`: the learner's curves and the scorer's rollout) and where its best policy is kept.
    `cache` answers a repeat without training; `progress` hears of the timesteps done.
    A failing candidate comes back with `score=None` and a named `error`; this function raises only for
    a bad invocation (unknown task or profile).
    """
    started = time.monotonic()
    task = tasks.make(job.task_id)
    label = profile_label(job.profile, job.timesteps, task.spec.profile(job.profile).timesteps)
    sha = code_sha(job.code)
    if cache is not None:
        cached = cache.get(job.task_id, label, job.seed, sha)
        if cached is not None:
            return cached.model_copy(
                update={"file": job.file, "duplicate": True, "seconds": time.monotonic() - started}
            )

    refused = _refused_before_training(job.code, job.file)
    if refused is not None:
        result = CandidateResult(
            task=job.task_id,
            file=job.file,
            seed=job.seed,
            profile=label,
            score=None,
            error=refused,
            code_sha=sha,
            seconds=time.monotonic() - started,
        )
        record_failure(job.recording, refused, 0)
        if cache is not None:
            cache.put(result)
        return result

    workdir = Path(tempfile.mkdtemp(prefix="arbo-eval-"))
    try:
        training = train(task, job, workdir, progress)
        if training.failure is None:
            result = score(task, training, job, workdir)
        else:
            result = unscored(task, training, job)
        if result.error is not None:
            record_failure(job.recording, result.error, result.timesteps)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    result = result.model_copy(update={"seconds": time.monotonic() - started})
    if cache is not None:
        cache.put(result)
    return result
