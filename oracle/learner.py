"""The learner process: trains the task's SB3 configuration on a candidate's reward.

Trusted. Run as `python -m oracle.learner` with a job (messages.LearnerJob, JSON) on stdin; writes
events (messages.LearnerEvent) as JSON lines on its stdout. It never imports the candidate's code: the
sandboxed reward worker computes the rewards, for a whole rollout in one batch at the rollout's end
(PPO), or for each vectorised step (DQN, which learns from its rewards as it acts); oracle/relay.py.
"""

from __future__ import annotations

import bisect
import hashlib
import os
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
import torch
from pydantic import BaseModel
from stable_baselines3.common.callbacks import BaseCallback

from oracle.children import pin_tree
from oracle.errors import CandidateFailure
from oracle.messages import (
    CheckpointEvent,
    DoneEvent,
    EpisodeEvent,
    FailedEvent,
    GateAnswer,
    IsolationEvent,
    LearnerJob,
    ProgressEvent,
)
from oracle.relay import RewardRelay
from oracle.results import Series
from oracle.sandbox import RewardWorker, set_parent_death_signal
from tasks.state import EPISODE_KEY

LOG_LINES = 40


class EventStream:
    """Events to the oracle, on a private copy of stdout; stray prints go to stderr instead."""

    def __init__(self) -> None:
        self._out = os.fdopen(os.dup(1), "w", buffering=1)
        os.dup2(2, 1)

    def emit(self, event: BaseModel) -> None:
        self._out.write(event.model_dump_json() + "\n")


def reward_batch(job: LearnerJob, algorithm: str) -> str:
    """When this job asks for rewards: the job's choice, else once per rollout for an on-policy learner."""
    if job.reward_batch == "rollout" and algorithm != "PPO":
        raise ValueError(f"rewards per rollout need an on-policy learner; {algorithm} learns as it acts")
    return job.reward_batch or ("rollout" if algorithm == "PPO" else "step")


@dataclass(frozen=True)
class CheckpointPlan:
    """When the policy is saved for the scorer: at the first rollout start at or past each threshold
    (the policy there is the one the last update made), and once more when training ends."""

    thresholds: tuple[int, ...]
    """Timesteps, rising; the last is the budget, which the save at the end of training serves."""
    on_records: bool = False
    """The scoring points are the training-episode records (a task scored on them), not these."""

    @classmethod
    def even(cls, total: int, count: int, on_records: bool = False) -> CheckpointPlan:
        """`count` checkpoints evenly spaced over `total` timesteps, the last at the end."""
        return cls(tuple(round(total * (k + 1) / count) for k in range(count)), on_records)

    def passed(self, timesteps: int) -> int:
        """How many thresholds `timesteps` has reached."""
        return bisect.bisect_right(self.thresholds, timesteps)


class Stopped(Exception):
    """The oracle answered stop at a scoring point: training ends here, as a normal outcome."""


class Answers:
    """A gated learner's side of the gate: at a scoring point, one GateAnswer line from the oracle."""

    def __init__(self, lines: TextIO):
        self.lines = lines

    def wait(self) -> None:
        """Block until the oracle answers; raise Stopped on stop (or if the oracle is gone)."""
        line = self.lines.readline()
        if not line:
            raise Stopped
        answer = GateAnswer.model_validate_json(line)
        if answer.stop:
            raise Stopped
        if answer.cpu is not None:  # the executor gave this candidate another CPU after a barrier
            pin_tree(os.getpid(), answer.cpu)


class Checkpoints:
    """Saves the policy with its observation statistics, hashes the file and reports it to the oracle;
    at a scoring point of a gated job, waits for the oracle's answer."""

    def __init__(self, events: EventStream, model, env, normalize_obs: bool, folder: Path):
        self.events, self.model, self.env = events, model, env
        self.normalize_obs, self.folder = normalize_obs, folder

    def save(self, timesteps: int, awaits: bool = False) -> None:
        path = self.folder / f"step_{timesteps:09d}.pt"
        obs_rms = self.env.obs_rms if self.normalize_obs else None
        torch.save(
            {
                "policy": self.model.policy.state_dict(),
                "obs_mean": torch.as_tensor(obs_rms.mean if obs_rms else np.zeros(1)),
                "obs_var": torch.as_tensor(obs_rms.var if obs_rms else np.ones(1)),
                "normalize_obs": self.normalize_obs,
                "clip_obs": float(self.env.clip_obs),
                "epsilon": float(self.env.epsilon),
                "timesteps": timesteps,
            },
            path,
        )
        event = CheckpointEvent(timesteps=timesteps, path=str(path), sha256=_sha256(path), awaits=awaits)
        self.events.emit(event)

    def episode(self, timesteps: int, record: str, awaits: bool = False) -> None:
        """A training episode ended: its record (the task's own metric input, SUMO's trip records, which
        the clean scorer reads) and the policy at its end."""
        digest = _sha256(Path(record))
        self.events.emit(EpisodeEvent(timesteps=timesteps, path=record, sha256=digest, awaits=awaits))
        self.save(timesteps)


class Curves:
    """The reward curves of training, a point per rollout (or per `record_every` timesteps), the log's
    last lines, and the timesteps trained so far, each point sent to the oracle as it is made."""

    def __init__(self, events: EventStream, total: int, record_every: int):
        self.events, self.total, self.record_every = events, total, record_every
        self.log: deque[str] = deque(maxlen=LOG_LINES)
        self.points: dict[str, dict[str, list]] = {}
        self.timesteps = 0
        self.recorded = 0
        self.started = time.monotonic()

    def rollout_end(self, t: int, take_means) -> None:
        self.timesteps = t
        if self.record_every and t - self.recorded < self.record_every:
            return
        self.recorded = t
        means = take_means()
        for key, value in means.items():
            curve = self.points.setdefault(key, {"timesteps": [], "values": []})
            curve["timesteps"].append(t)
            curve["values"].append(value)
        fps = t / max(time.monotonic() - self.started, 1e-9)
        terms = "  ".join(f"{k} {v:+.4f}" for k, v in means.items())
        self.log.append(f"{t:>9} steps  {fps:6.0f} steps/s  {terms}")
        self.events.emit(ProgressEvent(timesteps=t, total=self.total, means=means))

    def series(self) -> dict[str, Series]:
        return {name: Series(**curve) for name, curve in self.points.items()}


class Recorder(BaseCallback):
    """The learner's one SB3 callback: checkpoints by the plan, episode records as they end, curves.

    The scoring points are the plan's checkpoints, or the episode records for a task scored on its
    training episodes; at each but the last, a gated job waits for the oracle's answer (`answers`)."""

    def __init__(
        self,
        plan: CheckpointPlan,
        checkpoints: Checkpoints,
        curves: Curves,
        relay: RewardRelay,
        answers: Answers | None = None,
    ):
        super().__init__()
        self.plan, self.checkpoints, self.curves, self.relay = plan, checkpoints, curves, relay
        self.answers = answers
        self.saved = 0
        """Thresholds already served by a checkpoint."""

    def _on_step(self) -> bool:
        record = self.locals["infos"][0].get(EPISODE_KEY)
        if record is not None:
            awaits = self._awaits(self.plan.on_records)
            self.checkpoints.episode(self.num_timesteps, record, awaits)
            if awaits:
                self.answers.wait()
        return True

    def _on_rollout_start(self) -> None:
        # Called after the previous rollout's update: the policy here is the one that update made.
        passed = self.plan.passed(self.num_timesteps)
        if passed > self.saved:
            self.saved = passed
            awaits = self._awaits(not self.plan.on_records)
            self.checkpoints.save(self.num_timesteps, awaits)
            if awaits:
                self.answers.wait()

    def _on_rollout_end(self) -> None:
        # After the rollout buffer computed returns: with rewards per rollout, after they came.
        self.curves.rollout_end(self.num_timesteps, self.relay.take_means)

    def _awaits(self, scoring_point: bool) -> bool:
        # Nothing is decided at the end of training: the last point is not waited at.
        return scoring_point and self.answers is not None and self.num_timesteps < self.plan.thresholds[-1]


def train(job: LearnerJob, events: EventStream, stdin: TextIO) -> DoneEvent | FailedEvent:
    """Train the job, reporting as it goes; how it ended, once the reward worker is gone."""
    from stable_baselines3.common.utils import set_random_seed

    import tasks
    from oracle.algorithms import pin

    pin(job.cpu)
    task = tasks.make(job.task)
    spec = task.spec
    training = spec.training
    workdir = Path(job.workdir)
    (workdir / "checkpoints").mkdir(mode=0o700, exist_ok=True)
    set_random_seed(job.seed)
    per_rollout = reward_batch(job, training.algorithm) == "rollout"
    rollout_steps = training.hyperparameters.get("n_steps", 2048) if per_rollout else None
    curves = Curves(events, job.timesteps, training.record_every)
    worker = RewardWorker(
        code=job.code,
        filename=job.filename,
        fields=[(f.name, f.shape) for f in spec.state],
        action_shape=spec.action_shape,
        n_envs=training.n_envs,
        limits=job.limits,
        log_path=workdir / "reward.log",
        max_rows=(rollout_steps or 1) * training.n_envs,
    )
    events.emit(IsolationEvent(isolation=worker.isolation))
    try:
        worker.start()
        relay = RewardRelay(_vec_env(task, job), worker, spec, rollout_steps)
        outcome = _learn(task, job, relay, curves, Answers(stdin) if job.gated else None)
    except CandidateFailure as failure:
        outcome = FailedEvent(
            kind=failure.kind,
            message=failure.message,
            traceback=failure.traceback,
            series=curves.series(),
            log=list(curves.log) + _tail(workdir / "reward.log"),
            timesteps=curves.timesteps,
        )
    finally:
        worker.close()
    return outcome.model_copy(update={"worker_cpu_seconds": worker.unreaped_cpu_seconds})


def _learn(task, job: LearnerJob, relay: RewardRelay, curves: Curves, answers: Answers | None) -> DoneEvent:
    """The SB3 run itself: to the end of the budget, or to the scoring point the oracle stops it at."""
    from oracle.algorithms import build_model

    spec = task.spec
    training = spec.training
    per_rollout = relay.rollout_steps is not None
    model, env = build_model(training, relay, job.seed, rollout_relay=relay if per_rollout else None)
    folder = Path(job.workdir) / "checkpoints"
    checkpoints = Checkpoints(curves.events, model, env, training.normalize_obs, folder)
    on_records = spec.metric.scored_on == "training_episodes"
    plan = CheckpointPlan.even(job.timesteps, spec.profile(job.profile).checkpoints, on_records)
    recorder = Recorder(plan, checkpoints, curves, relay, answers)
    curves.started = time.monotonic()
    stopped = False
    try:
        model.learn(total_timesteps=job.timesteps, callback=recorder)
    except Stopped:
        stopped = True  # its last scoring point's artefacts are saved: nothing more to save
    curves.timesteps = model.num_timesteps
    if not stopped:
        checkpoints.save(model.num_timesteps)
    return DoneEvent(
        series=curves.series(),
        log=list(curves.log) + _tail(Path(job.workdir) / "reward.log"),
        timesteps=model.num_timesteps,
        reward_seconds=relay.reward_seconds,
        reward_batch="rollout" if per_rollout else "step",
        stopped=stopped,
    )


def _vec_env(task, job: LearnerJob):
    """The learner's vectorised env: the task's own (a traffic network: one sub-env per agent of one
    world) or n_envs copies of its env."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    n_envs = task.spec.training.n_envs
    make_vec_env = getattr(task, "make_vec_env", None)
    if make_vec_env is None:
        return DummyVecEnv([task.make_env for _ in range(n_envs)])
    venv = make_vec_env(Path(job.workdir) / "episodes")
    if venv.num_envs != n_envs:
        raise RuntimeError(f"{job.task}: {venv.num_envs} agents but n_envs = {n_envs}")
    return venv


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tail(path: Path, limit: int = 4096) -> list[str]:
    try:
        with path.open("rb") as f:
            f.seek(max(0, path.stat().st_size - limit))
            text = f.read().decode(errors="replace")
    except OSError:
        return []
    lines = [line for line in text.splitlines() if line.strip()]
    return ["--- reward output ---", *lines[-LOG_LINES:]] if lines else []


def main() -> None:
    set_parent_death_signal()
    # A hostile reward must not be able to read or trace this process's memory.
    from oracle.sandbox import _libc

    _libc.prctl(4, 0, 0, 0, 0)  # PR_SET_DUMPABLE = 4
    events = EventStream()
    try:
        events.emit(train(LearnerJob.model_validate_json(sys.stdin.readline()), events, sys.stdin))
    except Exception:
        events.emit(
            FailedEvent(kind="internal", message="the learner crashed", traceback=traceback.format_exc())
        )


if __name__ == "__main__":
    main()
