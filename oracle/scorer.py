"""The scorer process: the task's fixed metric on each checkpoint, in a process no candidate touched.

Trusted and clean. Run as `python -m oracle.scorer` beside the learner: a messages.ScorerStart line on
stdin, then one messages.ScoreRequest line per artefact as the learner reports it. It builds the policy
network afresh, loads each checkpoint with `torch.load(weights_only=True)` after checking the hash the
learner reported, and writes one event (messages.ScorerEvent) per scored artefact as a JSON line on
stdout as soon as it is scored. The end of stdin is the end of training.
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
import traceback
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from oracle.messages import (
    Artefact,
    ScoredEvent,
    ScorerDoneEvent,
    ScoreRequest,
    ScorerFailedEvent,
    ScorerStart,
    TrajectoriesEvent,
    TrajectoryRequest,
)


def load_policy(task, checkpoint: dict[str, Any]):
    """A deterministic policy (raw observations -> actions) from one checkpoint's saved tensors."""
    import torch

    from oracle.algorithms import fresh_policy

    spaces = getattr(task, "policy_spaces", None)
    if spaces is not None:  # the policy acts on part of the env's observation (one traffic intersection)
        observation_space, action_space = spaces()
    else:
        probe = task.make_env()
        observation_space, action_space = probe.observation_space, probe.action_space
        probe.close()
    policy = fresh_policy(task.spec.training, observation_space, action_space)
    policy.load_state_dict(checkpoint["policy"])
    mean = checkpoint["obs_mean"].numpy()
    std = np.sqrt(checkpoint["obs_var"].numpy() + checkpoint["epsilon"])
    clip = checkpoint["clip_obs"]
    normalize = checkpoint["normalize_obs"]

    def act(obs: np.ndarray) -> np.ndarray:
        if normalize:
            obs = np.clip((obs - mean) / std, -clip, clip)
        with torch.no_grad():
            actions, _ = policy.predict(obs.astype(np.float32), deterministic=True)
        return actions

    return act


def score(start: ScorerStart, requests: Iterable[ScoreRequest], out) -> None:
    """Score each request as it comes; when they end, record trajectories and the rollout of the best."""
    import tasks
    from oracle.algorithms import pin

    pin(start.cpu)
    task = tasks.make(start.task)
    seeds = [task.spec.metric.seed_base + i for i in range(start.episodes)]
    scored_kind = "record" if start.on_records else "checkpoint"
    values: dict[int, float] = {}
    policies: dict[int, Any] = {}
    last: ScoreRequest | None = None
    for entry in requests:
        if entry.kind == "checkpoint":
            last = entry
        if entry.kind != scored_kind:
            continue  # a checkpoint of a task scored on records: only the last is drawn
        if start.on_records:
            _checked(entry)
            value = float(task.episode_metric(Path(entry.path)))
        else:
            policies[entry.timesteps] = policy = load_policy(task, _load(entry))
            value = task.evaluate_policy(policy, seeds)
        values[entry.timesteps] = value
        out.write(ScoredEvent(timesteps=entry.timesteps, value=value).model_dump_json() + "\n")
    if start.trajectories is not None and policies:
        _record_trajectories(task, start.trajectories, values, policies, out)
    if start.recording and values:
        _record(task, start, values, policies, last)


def _record(task, start: ScorerStart, values, policies, last: ScoreRequest | None) -> None:
    from oracle.rollout import record_scoring

    seed = task.spec.metric.seed_base  # the first held-out episode's
    try:
        if start.on_records:
            # Training episodes cannot be replayed (they explored); show the trained policy instead.
            policy = load_policy(task, _load(last))
            about = f"The policy at the end of training ({last.timesteps:,} timesteps), greedy"
        else:
            # The same choice as the oracle's: the best value, the later checkpoint on a tie.
            best = max(values, key=lambda t: (values[t], t))
            policy = policies[best]
            about = f"Checkpoint at {best:,} timesteps ({task.spec.metric.key} {values[best]:g})"
        record_scoring(task, start.recording, values, policy, f"{about}, held-out seed {seed}.", seed)
    except Exception:  # the recording is for watching; the score stands without it
        traceback.print_exc()


def _record_trajectories(task, wanted: TrajectoryRequest, values, policies, out) -> None:
    from oracle import trajectories

    # The oracle's own choice of checkpoint: the best value, the later one on a tie.
    best = max(values, key=lambda t: (values[t], t))
    metric = task.spec.metric
    held_out = range(metric.seed_base, metric.seed_base + max(metric.episodes, wanted.held_out))
    seeds = trajectories.training_seeds(wanted.seed, wanted.episodes, held_out)
    recorded = trajectories.record(task, policies[best], seeds, wanted.max_values)
    out.write(TrajectoriesEvent(trajectories=recorded).model_dump_json() + "\n")


def _checked(entry: Artefact) -> bytes:
    """The bytes of the file the learner reported, once they are checked against the hash it reported
    (these bytes are what is used: the file is not read a second time)."""
    data = Path(entry.path).read_bytes()
    if hashlib.sha256(data).hexdigest() != entry.sha256:
        raise RuntimeError(f"{entry.path} changed after the learner wrote it")
    return data


def _load(entry: Artefact) -> dict[str, Any]:
    import torch

    return torch.load(io.BytesIO(_checked(entry)), weights_only=True)


def _requests(lines: Iterable[str]) -> Iterator[ScoreRequest]:
    for line in lines:
        yield ScoreRequest.model_validate_json(line)


def main() -> None:
    from oracle.sandbox import set_parent_death_signal

    set_parent_death_signal()
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    try:
        start = ScorerStart.model_validate_json(sys.stdin.readline())
        score(start, _requests(sys.stdin), out)
        out.write(ScorerDoneEvent().model_dump_json() + "\n")
    except Exception:
        out.write(ScorerFailedEvent(traceback=traceback.format_exc()).model_dump_json() + "\n")


if __name__ == "__main__":
    main()
