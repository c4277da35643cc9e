"""Scoring a trained candidate: the task's metric F on what training left, in the clean scorer process.

`score(task, training, job, workdir)` sends the scorer (`python -m oracle.scorer`, which never loads
candidate code) the checkpoints, or for a task scored on its training episodes the episode records, and
makes the candidate's result: F per checkpoint as the acceptance curve, the best as the score (the later
checkpoint on a tie), the best policy kept where the job asks. `unscored(task, training, job)` is the
result of a candidate whose training failed. Both leave `seconds` to the caller, who knows when the
evaluation began.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from oracle import trajectories
from oracle.children import MalformedEvent, run_child, tail
from oracle.job import CandidateJob, profile_label
from oracle.messages import (
    SCORER_EVENT,
    Artefact,
    ScoredEvent,
    ScorerFailedEvent,
    ScorerJob,
    TrajectoriesEvent,
    TrajectoryRequest,
)
from oracle.normalise import code_sha
from oracle.results import CandidateError, CandidateResult, Series, Trajectories
from oracle.training import Training


def summaries(series: dict[str, Series]) -> dict[str, float]:
    """<name>_{mean,min,max,final} of every curve that has points."""
    metrics: dict[str, float] = {}
    for name, curve in series.items():
        if curve.values:
            metrics[f"{name}_mean"] = sum(curve.values) / len(curve.values)
            metrics[f"{name}_min"] = min(curve.values)
            metrics[f"{name}_max"] = max(curve.values)
            metrics[f"{name}_final"] = curve.values[-1]
    return metrics


def _result(
    task, job: CandidateJob, training: Training, series: dict[str, Series], **fields
) -> CandidateResult:
    """A result with the job's identity, the training's facts and `series` with its summaries."""
    budget = task.spec.profile(job.profile)
    return CandidateResult(
        task=job.task_id,
        file=job.file,
        seed=job.seed,
        profile=profile_label(job.profile, job.timesteps, budget.timesteps),
        code_sha=code_sha(job.code),
        train_log=training.log,
        timesteps=training.timesteps,
        isolation=training.isolation,
        train_seconds=training.seconds,
        series=series,
        metrics=summaries(series),
        seconds=0.0,
        **fields,
    )


def unscored(task, training: Training, job: CandidateJob) -> CandidateResult:
    """The result of a candidate whose training failed: its named failure and the curves it reached."""
    return _result(task, job, training, dict(training.series), score=None, error=training.failure)


class _Scored:
    """What the scorer reported: F per checkpoint (or record), trajectories, and whether it failed."""

    def __init__(self) -> None:
        self.values: dict[int, float] = {}
        self.trajectories: list[Trajectories] = []
        self.failure: list[ScorerFailedEvent] = []

    def __call__(self, event) -> None:
        if isinstance(event, ScoredEvent):
            self.values[event.timesteps] = event.value
        elif isinstance(event, TrajectoriesEvent):
            self.trajectories.append(event.trajectories)
        elif isinstance(event, ScorerFailedEvent):
            self.failure.append(event)


def _artefacts(events) -> list[Artefact]:
    return [Artefact(timesteps=e.timesteps, path=e.path, sha256=e.sha256) for e in events]


def scorer_job(task, training: Training, job: CandidateJob) -> ScorerJob:
    """What the scorer is asked: every checkpoint's F, or every training record's for a task scored on
    them (whose trained policy is still drawn), and trajectories of the best policy where there is one."""
    episodes = task.spec.profile(job.profile).eval_episodes
    on_records = task.spec.metric.scored_on == "training_episodes"
    # A task scored on its training episodes has no checkpoint policy to replay: no trajectories.
    wanted = None
    if not on_records:
        wanted = TrajectoryRequest(
            seed=job.seed,
            episodes=trajectories.EPISODES,
            max_values=trajectories.MAX_VALUES,
            held_out=episodes,
        )
    return ScorerJob(
        task=job.task_id,
        episodes=episodes,
        cpu=job.cpu,
        recording=job.recording,
        checkpoints=_artefacts(training.checkpoints),
        records=_artefacts(training.episodes) if on_records else None,
        trajectories=wanted,
    )


def score(task, training: Training, job: CandidateJob, workdir: Path) -> CandidateResult:
    """The result of a candidate that trained: F of each checkpoint (or training record), the best kept."""
    request = scorer_job(task, training, job)
    entries = request.records if request.records is not None else request.checkpoints
    scored = _Scored()
    started = time.monotonic()
    try:
        status = run_child("oracle.scorer", request, SCORER_EVENT, workdir / "scorer.log", scored)
    except MalformedEvent as exc:
        status, scored.failure[:] = 0, [ScorerFailedEvent(traceback=str(exc))]
    timing = {"reward_seconds": training.reward_seconds, "score_seconds": time.monotonic() - started}
    values = scored.values
    if scored.failure or status != 0 or not entries or len(values) != len(entries):
        error = CandidateError(
            kind="internal",
            message="the scorer failed: the candidate trained but could not be scored"
            + ("" if entries else " (training finished no episode: raise the budget)"),
            traceback=(scored.failure[0].traceback if scored.failure else "") or tail(workdir / "scorer.log"),
        )
        return _result(task, job, training, dict(training.series), score=None, error=error, **timing)
    steps = sorted(values)
    key = task.spec.metric.key
    series = {**training.series, key: Series(timesteps=steps, values=[values[t] for t in steps])}
    best = max(steps, key=lambda t: (values[t], t))
    if job.keep_policy is not None:
        _keep(training, best, Path(job.keep_policy), on_records=request.records is not None)
    return _result(
        task,
        job,
        training,
        series,
        score=values[best],
        best_checkpoint=best,
        trajectories=scored.trajectories[-1] if scored.trajectories else None,
        **timing,
    )


def _keep(training: Training, best: int, target: Path, on_records: bool) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    # The best checkpoint; a task scored on its training episodes keeps the policy it ended with.
    checkpoints = training.checkpoints
    kept = checkpoints[-1] if on_records else next(c for c in checkpoints if c.timesteps == best)
    shutil.copyfile(kept.path, target)
