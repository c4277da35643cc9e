"""One candidate's training: the learner process run on a job, and what it left, as one frozen value.

`train(task, job, workdir, progress, on_artefact)` starts `python -m oracle.learner`, follows its events
(oracle/messages.py) and returns a `Training`: the checkpoints and episode records it wrote for the
scorer, its sandbox, its curves and log, its cost, and how it ended (`failure` is None when it trained
to the end or was stopped). Each checkpoint and episode record goes to `on_artefact` as it is reported;
a gated learner waits at a scoring point for the answer `on_artefact` returns. A learner that dies
before reporting, or writes an event the oracle cannot read, is a named failure.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from oracle.children import Child, MalformedEvent, run_child, tail
from oracle.job import CandidateJob, Progress
from oracle.messages import (
    LEARNER_EVENT,
    CheckpointEvent,
    DoneEvent,
    EpisodeEvent,
    FailedEvent,
    GateAnswer,
    IsolationEvent,
    LearnerJob,
    ProgressEvent,
)
from oracle.recording import TrainingLog
from oracle.results import CandidateError, Series


@dataclass(frozen=True)
class Training:
    """What one learner run left for the scorer and the result."""

    checkpoints: tuple[CheckpointEvent, ...]
    """Saved policies, in training order; the last is the policy training ended with."""
    episodes: tuple[EpisodeEvent, ...]
    """Training-episode records (the metric's input for a task scored on training episodes)."""
    isolation: str
    """How the reward worker was sandboxed: namespaces or none ("" if the learner never said)."""
    series: Mapping[str, Series] = field(default_factory=dict)
    """gpt_reward and rew_<term>: the reward curves over training."""
    log: str = ""
    """Tail of the training log and of the reward's own output."""
    timesteps: int = 0
    """Timesteps trained before training ended or failed."""
    seconds: float = 0.0
    """Wall time of the learner process, start-up included."""
    reward_seconds: float = 0.0
    """Wall time the learner waited for the reward worker (0 for a failed run)."""
    failure: CandidateError | None = None
    """Why training did not end normally, or None."""
    stopped: bool = False
    """Training ended early at the gate's answer (a normal end, not a failure)."""
    cpu_seconds: float = 0.0
    """CPU time of the learner and its reward worker's processes."""


OnArtefact = Callable[[CheckpointEvent | EpisodeEvent], GateAnswer | None]
"""Hears of each checkpoint and episode record as the learner reports it; where the learner waits (the
event `awaits`), its answer is sent to the learner (None: train on)."""


def run_learner(job: LearnerJob, log_path: Path, on_event) -> int:
    """Train one job in a fresh learner process, handing its events to `on_event`; its exit status."""
    return run_child("oracle.learner", job, LEARNER_EVENT, log_path, on_event)


class _Follower:
    """Collects a learner's events as they come, and passes its curves on as they grow."""

    def __init__(self, job: CandidateJob, progress: Progress | None):
        self.job, self.progress = job, progress
        self.checkpoints: list[CheckpointEvent] = []
        self.episodes: list[EpisodeEvent] = []
        self.isolation = ""
        self.outcome: DoneEvent | FailedEvent | None = None
        # The curves are logged here, off the learner's CPU: the learner never imports Rerun.
        self.curves = TrainingLog(job.recording) if job.recording is not None else None

    def __call__(self, event: Any) -> None:
        if isinstance(event, ProgressEvent):
            if self.progress is not None:
                self.progress(self.job.file, event.timesteps, event.total)
            if self.curves is not None:
                self.curves.add(event.timesteps, event.means)
        elif isinstance(event, CheckpointEvent):
            self.checkpoints.append(event)
            if self.curves is not None:
                self.curves.checkpoint()
        elif isinstance(event, EpisodeEvent):
            self.episodes.append(event)
        elif isinstance(event, IsolationEvent):
            self.isolation = event.isolation
        else:
            self.outcome = event


def _follow(child: Child, follower: _Follower, on_artefact: OnArtefact | None) -> None:
    for event in child:
        follower(event)
        if isinstance(event, CheckpointEvent | EpisodeEvent):
            answer = on_artefact(event) if on_artefact is not None else None
            if event.awaits:
                child.send(answer or GateAnswer(stop=False))


def train(
    task,
    job: CandidateJob,
    workdir: Path,
    progress: Progress | None = None,
    on_artefact: OnArtefact | None = None,
    gated: bool = False,
) -> Training:
    """Train `job` on the task's fixed configuration in a learner process working in `workdir`; a
    `gated` learner waits at each scoring point but the last for `on_artefact`'s answer."""
    budget = task.spec.profile(job.profile)
    learner_job = LearnerJob(
        task=job.task_id,
        code=job.code,
        filename=job.file,
        seed=job.seed,
        profile=job.profile,
        timesteps=job.timesteps or budget.timesteps,
        workdir=str(workdir),
        limits=job.limits,
        cpu=job.cpu,
        gated=gated,
    )
    started = time.monotonic()
    follower = _Follower(job, progress)
    log_path = workdir / "learner.log"
    child = Child("oracle.learner", learner_job, LEARNER_EVENT, log_path, keep_stdin=gated)
    try:
        _follow(child, follower, on_artefact)
    except MalformedEvent as exc:
        message = "the learner wrote an event the oracle cannot read (oracle/messages.py)"
        child.kill()
        follower.outcome = FailedEvent(kind="internal", message=message, traceback=str(exc))
    except BaseException:
        child.kill()
        raise
    finally:
        status = child.reap()
    if follower.curves is not None:
        follower.curves.close()
    seconds = time.monotonic() - started
    outcome = follower.outcome
    if outcome is None:
        how = "was killed" if status < 0 else f"exited with status {status}"
        outcome = FailedEvent(
            kind="killed" if status < 0 else "internal",
            message=f"the learner {how} before reporting",
            traceback=tail(log_path),
        )
    failure = None
    if isinstance(outcome, FailedEvent):
        failure = CandidateError(kind=outcome.kind, message=outcome.message, traceback=outcome.traceback)
    return Training(
        checkpoints=tuple(follower.checkpoints),
        episodes=tuple(follower.episodes),
        isolation=follower.isolation,
        series=dict(outcome.series),
        log="\n".join(outcome.log),
        timesteps=outcome.timesteps,
        seconds=seconds,
        reward_seconds=outcome.reward_seconds if isinstance(outcome, DoneEvent) else 0.0,
        failure=failure,
        stopped=isinstance(outcome, DoneEvent) and outcome.stopped,
        cpu_seconds=child.cpu_seconds + outcome.worker_cpu_seconds,
    )
