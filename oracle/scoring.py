"""Scoring a candidate: the clean scorer beside its learner, and the result made of what both reported.

`ScorerSession(task, job, workdir)` starts `python -m oracle.scorer` (which never loads candidate code)
when training starts; each checkpoint, or for a task scored on its training episodes each episode
record, is sent to it as the learner reports it and scored at once (`value_at` waits for one point's
value), and `finish()` ends it once training is over: it then records the best policy's trajectories.
`score(task, training, job, scores, stop)` makes the candidate's result: F per point as the acceptance
curve, the best as the score (the later checkpoint on a tie), the best policy kept where the job asks;
`unscored(...)` is the result of a candidate whose training failed. Both leave `seconds` to the caller,
who knows when the evaluation began.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from oracle import trajectories
from oracle.children import Child, MalformedEvent, tail
from oracle.job import CandidateJob, profile_label
from oracle.messages import (
    SCORER_EVENT,
    CheckpointEvent,
    EpisodeEvent,
    ScoredEvent,
    ScorerDoneEvent,
    ScoreRequest,
    ScorerFailedEvent,
    ScorerStart,
    TrajectoriesEvent,
    TrajectoryRequest,
)
from oracle.normalise import code_sha
from oracle.results import CandidateError, CandidateResult, Series, Trajectories
from oracle.training import Training


@dataclass(frozen=True)
class Scores:
    """What the scorer reported, once it ended."""

    values: Mapping[int, float] = field(default_factory=dict)
    """F per scored point, by the timesteps of its checkpoint or record."""
    trajectories: Trajectories | None = None
    failure: str | None = None
    """The scorer's traceback (or its log's tail) if it failed, else None."""
    seconds: float = 0.0
    """Wall time from the end of training to the scorer's end."""
    cpu_seconds: float = 0.0


@dataclass(frozen=True)
class Stop:
    """Where and why a gate stopped the candidate's training."""

    at: int
    """Units trained at the scoring point it stopped at (timesteps, or training episodes)."""
    rule: str
    reason: str


class ScorerSession:
    """The clean scorer of one candidate, fed artefacts one at a time over its stdin."""

    def __init__(self, task, job: CandidateJob, workdir: Path):
        self.on_records = task.spec.metric.scored_on == "training_episodes"
        episodes = task.spec.profile(job.profile).eval_episodes
        # A task scored on its training episodes has no checkpoint policy to replay: no trajectories.
        wanted = None
        if not self.on_records:
            wanted = TrajectoryRequest(
                seed=job.seed,
                episodes=trajectories.EPISODES,
                max_values=trajectories.MAX_VALUES,
                held_out=episodes,
            )
        start = ScorerStart(
            task=job.task_id,
            episodes=episodes,
            cpu=job.cpu,
            recording=job.recording,
            on_records=self.on_records,
            trajectories=wanted,
        )
        self.log_path = workdir / "scorer.log"
        self.child = Child("oracle.scorer", start, SCORER_EVENT, self.log_path, keep_stdin=True)
        self.values: dict[int, float] = {}
        self.trajectories: list[Trajectories] = []
        self.failure: str | None = None
        self.done = False
        self._ended = False
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="scorer-events", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.child.proc.pid

    def request(self, event: CheckpointEvent | EpisodeEvent) -> None:
        """Send one artefact the learner reported: scored if it is what the task is scored on."""
        kind = "record" if isinstance(event, EpisodeEvent) else "checkpoint"
        self.child.send(
            ScoreRequest(kind=kind, timesteps=event.timesteps, path=event.path, sha256=event.sha256)
        )

    def value_at(self, timesteps: int) -> float | None:
        """F of the point at `timesteps`, once scored; None if the scorer failed or ended without it."""
        with self._changed:
            self._changed.wait_for(lambda: timesteps in self.values or self._ended)
            return self.values.get(timesteps)

    def finish(self, training_over: float) -> Scores:
        """End the scorer's input (training is over, at monotonic time `training_over`) and wait for it."""
        self.child.end_input()
        self._reader.join()
        status = self.child.reap()
        failure = None
        if self.failure is not None or status != 0 or not self.done:
            failure = self.failure or tail(self.log_path) or f"the scorer ended with status {status}"
        return Scores(
            values=dict(self.values),
            trajectories=self.trajectories[-1] if self.trajectories else None,
            failure=failure,
            seconds=time.monotonic() - training_over,
            cpu_seconds=self.child.cpu_seconds,
        )

    def abandon(self) -> Scores:
        """Kill the scorer (its candidate failed, or the evaluation is cancelled); only its cost is kept."""
        self.child.kill()
        self._reader.join()
        self.child.reap()
        return Scores(cpu_seconds=self.child.cpu_seconds)

    def _read(self) -> None:
        try:
            for event in self.child:
                with self._changed:
                    if isinstance(event, ScoredEvent):
                        self.values[event.timesteps] = event.value
                    elif isinstance(event, TrajectoriesEvent):
                        self.trajectories.append(event.trajectories)
                    elif isinstance(event, ScorerFailedEvent):
                        self.failure = event.traceback
                    elif isinstance(event, ScorerDoneEvent):
                        self.done = True
                    self._changed.notify_all()
        except MalformedEvent as exc:
            self.failure = str(exc)
            self.child.kill()
        finally:
            with self._changed:
                self._ended = True
                self._changed.notify_all()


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
    task, job: CandidateJob, training: Training, scores: Scores, series: dict[str, Series], **fields
) -> CandidateResult:
    """A result with the job's identity, the training's facts and cost, and `series` with its summaries."""
    budget = task.spec.profile(job.profile)
    return CandidateResult(
        task=job.task_id,
        file=job.file,
        seed=job.seed,
        profile=profile_label(job.profile, job.timesteps, budget.timesteps),
        code_sha=code_sha(job.code),
        train_log=training.log,
        timesteps=training.timesteps,
        trained=len(training.episodes) if budget.episodes else training.timesteps,
        isolation=training.isolation,
        train_seconds=training.seconds,
        cpu_seconds=training.cpu_seconds + scores.cpu_seconds,
        score_cpu_seconds=scores.cpu_seconds,
        series=series,
        metrics=summaries(series),
        seconds=0.0,
        **fields,
    )


def unscored(task, training: Training, job: CandidateJob, scores: Scores) -> CandidateResult:
    """The result of a candidate whose training failed: its named failure and the curves it reached."""
    return _result(task, job, training, scores, dict(training.series), score=None, error=training.failure)


def score(
    task, training: Training, job: CandidateJob, scores: Scores, stop: Stop | None = None
) -> CandidateResult:
    """The result of a candidate that trained (to the end, or to where `stop` ended it): F of each
    checkpoint (or training record), the best kept."""
    on_records = task.spec.metric.scored_on == "training_episodes"
    entries = training.episodes if on_records else training.checkpoints
    values = scores.values
    timing = {"reward_seconds": training.reward_seconds, "score_seconds": scores.seconds}
    if scores.failure is not None or not entries or len(values) != len(entries):
        error = CandidateError(
            kind="internal",
            message="the scorer failed: the candidate trained but could not be scored"
            + ("" if entries else " (training finished no episode: raise the budget)"),
            traceback=scores.failure or "",
        )
        return _result(task, job, training, scores, dict(training.series), score=None, error=error, **timing)
    steps = sorted(values)
    key = task.spec.metric.key
    series = {**training.series, key: Series(timesteps=steps, values=[values[t] for t in steps])}
    best = max(steps, key=lambda t: (values[t], t))
    if job.keep_policy is not None:
        _keep(training, best, Path(job.keep_policy), on_records)
    stopped = (
        {} if stop is None else {"stopped_at": stop.at, "stop_rule": stop.rule, "stop_reason": stop.reason}
    )
    return _result(
        task,
        job,
        training,
        scores,
        series,
        score=values[best],
        best_checkpoint=best,
        trajectories=scores.trajectories,
        **timing,
        **stopped,
    )


def _keep(training: Training, best: int, target: Path, on_records: bool) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    # The best checkpoint; a task scored on its training episodes keeps the policy it ended with.
    checkpoints = training.checkpoints
    kept = checkpoints[-1] if on_records else next(c for c in checkpoints if c.timesteps == best)
    shutil.copyfile(kept.path, target)
