"""check_task(): verify that a task, built-in or a user's own, satisfies the task contract."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from tasks.base import Task, env_file, reference_reward_file, sparse_reward_file
from tasks.contract import ContractViolation, check_output, check_source, is_finite
from tasks.errors import TaskCheckError
from tasks.spec import TaskSpec
from tasks.state import STATE_KEY, unpack, vector_size

REQUIRED_PROFILES = ("quick", "standard")


def _fail(task_id: str, message: str) -> TaskCheckError:
    return TaskCheckError(f"task {task_id!r}: {message}")


def _load_reward(task_id: str, path: Path):
    code = path.read_text()
    try:
        check_source(code, str(path))
    except (SyntaxError, ContractViolation) as exc:
        raise _fail(task_id, f"{path.name} breaks the reward contract: {exc}") from exc
    namespace: dict[str, Any] = {"__name__": f"arbo_check_{path.stem}"}
    exec(compile(code, str(path), "exec"), namespace)
    return namespace["compute_reward"]


def _check_state(
    task_id: str, spec: TaskSpec, vector: object
) -> list[tuple[dict[str, np.ndarray], np.ndarray]]:
    """The (state, action) of each agent: one row per agent when the env holds several (a matrix)."""
    if not isinstance(vector, np.ndarray) or vector.dtype != np.float64 or vector.ndim not in (1, 2):
        raise _fail(task_id, f"the env must put tasks.state.pack(...) in info[{STATE_KEY!r}] on every step")
    expected = vector_size(spec.state, spec.action_shape)
    if vector.shape[-1] != expected:
        raise _fail(
            task_id,
            f"info[{STATE_KEY!r}] has {vector.shape[-1]} values{' per agent' if vector.ndim == 2 else ''}; "
            f"the spec's state and action need {expected}",
        )
    if not np.all(np.isfinite(vector)):
        raise _fail(task_id, f"info[{STATE_KEY!r}] holds non-finite values")
    return [unpack(spec.state, spec.action_shape, row) for row in np.atleast_2d(vector)]


def check_task(task: Task, rollout_steps: int = 120, metric_episodes: int = 3) -> dict[str, Any]:
    """Raise TaskCheckError (saying what to fix) unless `task` satisfies the contract; else a summary."""
    spec = _check_spec(task)
    rewards = _check_files(task, spec)
    rng = np.random.default_rng(0)  # one stream: the rollout's resets, then the random policy
    term_names = _check_rollout(task, spec, rewards, rollout_steps, rng)
    value = _check_metric(task, spec, metric_episodes, rng)
    return {
        "task": spec.id,
        "rollout_steps": rollout_steps,
        "terms": {label: sorted(names) for label, names in term_names.items()},
        "metric_of_random_policy": value,
    }


def _check_spec(task: Task) -> TaskSpec:
    if not isinstance(task, Task):
        raise TaskCheckError(f"{task!r} is not a Task: it needs spec, root, make_env() and evaluate_policy()")
    spec = task.spec
    if not isinstance(spec, TaskSpec):
        raise TaskCheckError(f"{type(task).__name__}.spec must be a tasks.TaskSpec")
    for name in REQUIRED_PROFILES:
        if name not in spec.profiles:
            raise _fail(spec.id, f"the spec needs a {name!r} budget profile")
    return spec


def _check_files(task: Task, spec: TaskSpec) -> dict[str, Any]:
    """env.py documents the state and the metric; the rewards the task ships load under the contract."""
    task_id = spec.id
    env_path = env_file(task)
    if not env_path.is_file():
        raise _fail(task_id, f"{env_path} is missing: every task ships the env.py its agent reads")
    env_text = env_path.read_text()
    undocumented = [f.name for f in spec.state if f.name not in env_text]
    if undocumented:
        raise _fail(task_id, f"env.py does not document the state fields {undocumented}")
    if spec.metric.key not in env_text:
        raise _fail(task_id, f"env.py must contain the code of the acceptance metric {spec.metric.key!r}")

    reference_path = reference_reward_file(task)
    if not reference_path.is_file():
        raise _fail(task_id, f"{reference_path} is missing: the reference reward is part of every task")
    rewards = {"reference": _load_reward(task_id, reference_path)}
    sparse_path = sparse_reward_file(task)
    if sparse_path is not None:
        rewards["sparse"] = _load_reward(task_id, sparse_path)
    return rewards


def _check_rollout(
    task: Task, spec: TaskSpec, rewards: dict[str, Any], rollout_steps: int, rng: np.random.Generator
) -> dict[str, set[str]]:
    """A random rollout: the env is rewardless and packs the state on every step, and every reward
    keeps the contract on it with the same term names throughout; the term names of each reward."""
    task_id = spec.id
    env = task.make_env()
    term_names: dict[str, set[str]] = {}
    try:
        env.reset(seed=0)
        env.action_space.seed(0)
        for step in range(rollout_steps):
            action = env.action_space.sample()
            _, reward, terminated, truncated, info = env.step(action)
            if reward != 0:
                raise _fail(
                    task_id, f"the env returned reward {reward} at step {step}: it must be rewardless (0)"
                )
            for state, applied in _check_state(task_id, spec, info.get(STATE_KEY)):
                for label, reward_fn in rewards.items():
                    terms = _check_reward(task_id, label, reward_fn, state, applied, step)
                    names = term_names.setdefault(label, set(terms))
                    if names != set(terms):
                        raise _fail(task_id, f"the {label} reward changed its term names at step {step}")
            if terminated or truncated:
                env.reset(seed=int(rng.integers(1 << 30)))
    finally:
        env.close()
    return term_names


def _check_reward(
    task_id: str, label: str, reward_fn: Any, state: dict[str, np.ndarray], applied: np.ndarray, step: int
) -> dict[str, float]:
    """The terms of one reward call that keeps the contract and stays finite."""
    try:
        total, terms = check_output(reward_fn(state, applied))
    except ContractViolation as exc:
        raise _fail(task_id, f"the {label} reward broke the contract at step {step}: {exc}") from exc
    if not is_finite(total, terms):
        raise _fail(task_id, f"the {label} reward returned a non-finite value at step {step}")
    return terms


def _check_metric(task: Task, spec: TaskSpec, metric_episodes: int, rng: np.random.Generator) -> float:
    """The metric of a uniformly random policy, which must lie in the spec's declared range."""
    low, high = spec.metric.range
    # The policy acts in the learner's action space: a task with make_vec_env trains on that env.
    make_vec_env = getattr(task, "make_vec_env", None)
    learner_env = make_vec_env() if make_vec_env is not None else task.make_env()
    action_space = learner_env.action_space
    learner_env.close()

    import gymnasium as gym  # here, not at import: making the registry must not load a simulator

    def random_policy(obs: np.ndarray) -> np.ndarray:
        if isinstance(action_space, gym.spaces.Discrete):
            return rng.integers(action_space.start, action_space.start + action_space.n, size=len(obs))
        return rng.uniform(action_space.low, action_space.high, size=(len(obs), *action_space.shape))

    seeds = [spec.metric.seed_base + i for i in range(metric_episodes)]
    value = task.evaluate_policy(random_policy, seeds)
    if not isinstance(value, float) or not math.isfinite(value) or not low <= value <= high:
        raise _fail(spec.id, f"the metric returned {value!r}, outside its declared range [{low}, {high}]")
    return value
