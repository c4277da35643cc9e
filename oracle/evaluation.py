"""evaluate(job): train one candidate reward and score it. Three fresh processes per candidate.

learner  (python -m oracle.learner)  trusted: env, SB3, checkpoints; starts the reward worker
worker   (oracle/reward_worker.py)   untrusted: the candidate file alone, sandboxed
scorer   (python -m oracle.scorer)   trusted, clean: checkpoint weights in, metric out

The steps: the cache and the static check here; the scorer started beside the learner
(oracle/scoring.py); training (oracle/training.py), whose every checkpoint the scorer scores as it is
saved and where a gate (oracle/gates.py) may stop it; the result, a function of the task, the
training, the job and the scores (oracle/scoring.py).
"""

from __future__ import annotations

import shutil
import tempfile
import time
import traceback
from pathlib import Path

import tasks
from oracle.cache import ResultCache
from oracle.children import pin_tree
from oracle.gates import CandidateGate, ScoringPoint
from oracle.job import CandidateJob, Progress, profile_label
from oracle.messages import CheckpointEvent, EpisodeEvent, GateAnswer
from oracle.normalise import code_sha
from oracle.recording import record_failure
from oracle.results import CandidateError, CandidateResult
from oracle.scoring import ScorerSession, Stop, score, unscored
from oracle.training import train
from tasks.contract import ContractViolation, check_source

__all__ = ["CandidateJob", "Progress", "duplicate_of", "evaluate", "profile_label", "scoring_points"]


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


class _ScoringPoints:
    """The step between the learner and the scorer: each artefact is scored as it is saved, and at a
    scoring point where the learner waits, the gate decides whether it trains on."""

    def __init__(self, task, job: CandidateJob, scorer: ScorerSession, gate: CandidateGate | None):
        self.scorer, self.gate = scorer, gate
        self.on_records = scorer.on_records
        self.points = scoring_points(task.spec, job)
        self.curve: list[float] = []
        self.stop: Stop | None = None

    def __call__(self, event: CheckpointEvent | EpisodeEvent) -> GateAnswer | None:
        self.scorer.request(event)
        if not event.awaits or isinstance(event, EpisodeEvent) != self.on_records:
            return None
        value = self.scorer.value_at(event.timesteps)
        if value is None:  # the scorer failed: the candidate cannot be scored, so its training ends here
            return GateAnswer(stop=True)
        self.curve.append(value)
        k = len(self.curve) - 1
        units = k + 1 if self.on_records else event.timesteps
        decision = self.gate.decide(ScoringPoint(k, self.points, units, tuple(self.curve)))
        if decision.verdict.stop:
            self.stop = Stop(at=units, rule=decision.rule, reason=decision.verdict.reason or "")
        elif decision.cpu is not None:
            pin_tree(self.scorer.pid, decision.cpu)
        return GateAnswer(stop=decision.verdict.stop, cpu=decision.cpu)


def scoring_points(spec, job: CandidateJob) -> int:
    """P: the job's scoring points, its checkpoints or, for a task scored on them, its training episodes."""
    budget = spec.profile(job.profile)
    if spec.metric.scored_on != "training_episodes":
        return budget.checkpoints
    episodes = budget.episodes or budget.checkpoints
    return max(1, episodes * (job.timesteps or budget.timesteps) // budget.timesteps)


def evaluate(
    job: CandidateJob,
    *,
    cache: ResultCache | None = None,
    progress: Progress | None = None,
    gate: CandidateGate | None = None,
) -> CandidateResult:
    """Train the task's fixed configuration on `job.code`'s reward and score the best checkpoint.

    The job says everything about the candidate: its budget (`timesteps` overrides the profile's;
    checkpoints and episodes stay the profile's), its sandbox `limits`, its `cpu`, where it records to
    Rerun (`recording`: the learner's curves and the scorer's rollout) and where its best policy is kept.
    `cache` answers a repeat without training; `progress` hears of the timesteps done; `gate` (a stopping
    rule's, oracle/gates.py) may stop training at a scoring point: the result is then scored on the
    points it reached and says where and why it stopped. Without a gate the whole budget trains.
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
            return duplicate_of(cached, job.file, time.monotonic() - started)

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
    scorer: ScorerSession | None = None
    try:
        scorer = ScorerSession(task, job, workdir)  # beside the learner, from its first checkpoint on
        points = _ScoringPoints(task, job, scorer, gate)
        training = train(task, job, workdir, progress, points, gated=gate is not None)
        if training.failure is None:
            result = score(task, training, job, scorer.finish(time.monotonic()), points.stop)
        else:
            result = unscored(task, training, job, scorer.abandon())
        scorer = None
        if result.error is not None:
            record_failure(job.recording, result.error, result.timesteps)
    finally:
        if scorer is not None:
            scorer.abandon()
        shutil.rmtree(workdir, ignore_errors=True)
    result = result.model_copy(update={"seconds": time.monotonic() - started})
    if cache is not None:
        cache.put(result)
    return result


def duplicate_of(result: CandidateResult, file: str, seconds: float) -> CandidateResult:
    """`result` again for another file with the same code: nothing trained, so nothing spent."""
    return result.model_copy(
        update={
            "file": file,
            "duplicate": True,
            "seconds": seconds,
            "trained": 0,
            "cpu_seconds": 0.0,
            "score_cpu_seconds": 0.0,
        }
    )
