"""What an agent is told about its task, as one typed value: `TaskFacts`, written once per run.

The host builds it from the task spec the oracle trains with (`tasks.agent_facts`), renders TASK.md from
it (`prompts.render_task_prompt`) and writes it as `.arbo/task.json` in the workspace, where the MCP
server reads the few facts that shape its surface: the documented state fields (the reward contract
refuses a candidate that reads one that does not exist) and whether the task records trajectories
(`get_trajectories` is offered only where it does). The server never imports the task; an agent that
edits the file changes only what its own writes are checked against.

Standard library and pydantic only: the agent-facing server imports this module.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from arbo_mcp.shared.atomic import write_atomic

__all__ = [
    "MAX_FACTS_BYTES",
    "ReferenceSpread",
    "TaskFacts",
    "TrainingFacts",
    "WorldFact",
    "read_task_facts",
    "write_task_facts",
]

MAX_FACTS_BYTES = 256 * 1024
"""The largest `.arbo/task.json` the server reads; a larger file is treated as absent."""

_FACTS = ConfigDict(frozen=True, extra="forbid")


class WorldFact(BaseModel):
    """One number of the task's world an agent needs, measured from the environment's own code."""

    model_config = _FACTS

    name: str = Field(description="What is measured, e.g. 'control frequency' or 'intersection 1'.")
    value: str = Field(description="The measurement with its unit, in words.")


class ReferenceSpread(BaseModel):
    """How far seeds alone move the task's reference reward: the suite's range over training seeds."""

    model_config = _FACTS

    low: float = Field(description="The lowest score of the reference reward over the seeds.")
    high: float = Field(description="The highest.")
    mean: float = Field(description="Their mean.")
    seeds: tuple[int, ...] = Field(description="The training seeds measured.")
    profile: str = Field(description="The budget profile they were trained on.")
    measured: str = Field(description="When (the newest measurement's date, YYYY-MM-DD).")
    source: str = Field("benchmarks/results/suite.jsonl", description="The record the numbers come from.")

    @property
    def width(self) -> float:
        return self.high - self.low


Scalar = float | int | str | bool | None


class TrainingFacts(BaseModel):
    """How every candidate of the run is trained and scored: the spec's configuration and profile."""

    model_config = _FACTS

    algorithm: str = Field(description="The stable-baselines3 algorithm, PPO or DQN.")
    policy: str = Field(description="The SB3 policy class, e.g. MlpPolicy.")
    net_arch: str = Field(
        description="Hidden layers of the policy network ('[64, 64]'), or \"SB3's default\"."
    )
    n_envs: int = Field(ge=1, description="Environments stepped together.")
    gamma: float = Field(description="The discount factor of the learner and of reward normalisation.")
    hyperparameters: dict[str, Scalar] = Field(description="Every keyword argument of the algorithm.")
    normalize_obs: bool = Field(description="Observations normalised by running mean and variance.")
    normalize_reward: bool = Field(
        description="Rewards divided by the running standard deviation of the discounted return."
    )
    profile: str = Field(description="The run's budget profile.")
    timesteps: int = Field(ge=1, description="Environment steps of training per candidate, over all envs.")
    episodes: int | None = Field(description="Training episodes, for a task whose budget is counted in them.")
    checkpoints: int = Field(ge=1, description="Checkpoints saved, evenly spaced; the last is final.")
    eval_episodes: int = Field(ge=1, description="Held-out episodes each checkpoint is scored on.")
    scored_on: Literal["checkpoints", "training_episodes"] = Field(
        description="What is scored: held-out episodes of each checkpoint, or each training episode."
    )
    seconds: float | None = Field(description="Measured wall time of one candidate, where known.")
    source: str = Field(description="Where the configuration is published.")


class TaskFacts(BaseModel):
    """Everything TASK.md states about the task, and the facts the server checks candidates against."""

    model_config = _FACTS

    task_id: str
    title: str
    description: str = Field(description="The task prompt's description.")
    reward_contract: str
    acceptance_key: str
    metric_kind: str
    metric_range: tuple[float, float]
    higher_is_better: bool
    aggregation: str
    state_fields: tuple[str, ...] = Field(description="The keys of `state`, as env.py documents them.")
    episode_steps: int | None = Field(description="Environment steps per episode (at most).")
    step_seconds: float | None = Field(description="Simulated seconds per environment step.")
    training: TrainingFacts
    world: tuple[WorldFact, ...] = Field(description="The world's numbers, measured from its code.")
    reference_spread: ReferenceSpread | None = Field(
        description="Seed-to-seed range of the reference reward's score; None where not measured."
    )
    records_trajectories: bool = Field(
        description="The oracle records a few episodes of each scored policy (get_trajectories)."
    )


def write_task_facts(path: os.PathLike[str] | str, facts: TaskFacts) -> None:
    """Write `facts` to `path` (the workspace's `.arbo/task.json`) atomically, read-only."""
    write_atomic(Path(path), facts.model_dump_json(indent=2).encode() + b"\n", mode=0o444)


def read_task_facts(path: os.PathLike[str] | str) -> TaskFacts | None:
    """The facts at `path`, or None when there are none to trust: no file, a link, not a regular file,
    over `MAX_FACTS_BYTES`, or not valid facts. Never follows a link and never blocks (a FIFO is refused
    before it is read)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_FACTS_BYTES:
            return None
        data = os.read(fd, MAX_FACTS_BYTES + 1)
    except OSError:
        return None
    finally:
        os.close(fd)
    try:
        return TaskFacts.model_validate_json(data)
    except ValidationError:
        return None
