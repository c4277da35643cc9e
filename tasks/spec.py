"""The task contract's data: what a task declares about its state, metric, training and budgets."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from arbo_mcp.workspace.task_facts import ReferenceSpread, TaskFacts, TrainingFacts, WorldFact

REWARD_CONTRACT = """\
A candidate is one Python file that defines

    def compute_reward(state: dict[str, numpy.ndarray], action: numpy.ndarray) -> tuple[float, dict[str, float]]

called once per environment step, after the step. `state` maps each field documented in env.py to a
read-only float64 array of the documented shape (a 0-d array for scalars); `action` is the action the
environment received. It returns the total reward and its named terms: every term name is an
identifier (letters, digits, underscores; at most 64 characters), every value is a finite real number,
and the same names come back on every call. The file may import `numpy` and the common standard-library
modules (`math`, `random`, `statistics`, `functools`, `itertools`, `collections` and the like); it runs
alone in a sandbox with no network, no files of the project and limits on memory and time."""


class Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class StateField(Frozen):
    """One named array of the state a reward may consume."""

    name: str = Field(description="Key in the state dict.")
    shape: tuple[int, ...] = Field(description="Array shape; () for a scalar.")
    frame: str = Field(description="Coordinate frame or 'n/a'.")
    unit: str = Field(description="Physical unit or '1' for dimensionless.")
    description: str = Field(description="What the value is, in one sentence.")

    @property
    def size(self) -> int:
        size = 1
        for n in self.shape:
            size *= n
        return size


class MetricSpec(Frozen):
    """The fixed acceptance metric F the oracle scores every policy with."""

    key: str = Field(description="Acceptance key: metrics are named <key>_mean/min/max/final.")
    kind: Literal["success_rate", "negative_error", "negative_delay", "competition_score"] = Field(
        description="What F measures."
    )
    range: tuple[float, float] = Field(description="Closed range F lies in.")
    higher_is_better: bool = True
    aggregation: str = Field(description="How episodes are aggregated into one value, in words.")
    episodes: int = Field(ge=1, description="Held-out evaluation episodes per checkpoint (standard profile).")
    seed_base: int = Field(description="Evaluation episode i is reset with seed seed_base + i.")
    scored_on: Literal["checkpoints", "training_episodes"] = Field(
        "checkpoints",
        description=(
            "checkpoints: F of held-out episodes per saved policy; training_episodes: F of each training "
            "episode's own record (the learner's env writes it, the clean scorer computes F from it)."
        ),
    )


class TrainingConfig(Frozen):
    """The task's fixed RL configuration: the same for every candidate."""

    algorithm: Literal["PPO", "DQN"] = "PPO"
    policy: str = "MlpPolicy"
    n_envs: int = Field(1, ge=1, description="Environments stepped together (DummyVecEnv).")
    normalize_obs: bool = Field(
        True, description="VecNormalize observations (statistics saved with each checkpoint)."
    )
    normalize_reward: bool = Field(
        True, description="VecNormalize the candidate's reward by its return scale."
    )
    hyperparameters: dict[str, Any] = Field(
        default_factory=dict, description="Keyword arguments of the SB3 algorithm."
    )
    policy_kwargs: dict[str, Any] = Field(
        default_factory=dict, description="Keyword arguments of the policy network."
    )
    source: str = Field(description="Where the configuration is published.")
    record_every: int = Field(
        0, ge=0, description="Timesteps between points of the reward curves; 0 = one point per rollout."
    )


class BudgetProfile(Frozen):
    """How much training one candidate gets."""

    timesteps: int = Field(ge=1, description="Environment steps of training (summed over envs).")
    checkpoints: int = Field(
        ge=1, description="Checkpoints scored by the metric, evenly spaced; the last is final."
    )
    eval_episodes: int = Field(ge=1, description="Held-out episodes per checkpoint.")
    episodes: int | None = Field(
        None, ge=1, description="Training episodes, for a task whose budget unit is episodes."
    )
    seconds: float | None = Field(
        None,
        description="Measured wall time of one candidate on this profile (the machine of the task's measurement).",
    )


class TaskSpec(Frozen):
    """Everything the oracle and the agent are told about one task."""

    id: str
    title: str
    description: str = Field(description="The task prompt's description, in our words.")
    reward_contract: str = REWARD_CONTRACT
    state: tuple[StateField, ...]
    action_shape: tuple[int, ...]
    action_doc: str
    metric: MetricSpec
    training: TrainingConfig
    profiles: dict[str, BudgetProfile]
    training_seed_note: str = "Training episodes are seeded from the run's seed (a small integer)."
    episode_steps: int | None = Field(None, ge=1, description="Environment steps per episode, at most.")
    step_seconds: float | None = Field(None, gt=0, description="Simulated seconds per environment step.")
    world: tuple[WorldFact, ...] = Field(
        (),
        description="The world's numbers an agent needs (joint ranges, control step, lanes and phases, grid "
        "size), measured from the environment's code: tasks/world_facts.py, recorded in tasks/measured.py.",
    )
    reference_spread: ReferenceSpread | None = Field(
        None,
        description="The reference reward's score range over training seeds, from the suite record "
        "(benchmarks/results/suite.jsonl): how far seeds alone move a score.",
    )
    thresholds: tuple[float, ...] = Field(
        (),
        description=(
            "Scores worth clearing, in rising order: the report counts the share of candidates scoring at "
            "least each. The built-in tasks set two: about half-way from their second reference point "
            "(sparse reward, untrained policy or fixed-time signals) to the reference reward's score, and "
            "close to the reference's score."
        ),
    )

    @property
    def records_trajectories(self) -> bool:
        """Whether the oracle records a few episodes of each scored policy: a task scored on checkpoints
        has a policy to replay; one scored on its training episodes has none (oracle/evaluation.py)."""
        return self.metric.scored_on == "checkpoints"

    def profile(self, name: str) -> BudgetProfile:
        try:
            return self.profiles[name]
        except KeyError:
            known = ", ".join(sorted(self.profiles))
            raise KeyError(f"task {self.id!r} has no profile {name!r}; known profiles: {known}") from None

    def agent_facts(self, profile: str) -> TaskFacts:
        """What the agent is told about this task trained on `profile`: TASK.md is rendered from it and the
        server checks candidates against it. Every number is this spec's, the configuration the oracle trains."""
        budget = self.profile(profile)
        training = self.training
        net_arch = training.policy_kwargs.get("net_arch")
        return TaskFacts(
            task_id=self.id,
            title=self.title,
            description=self.description,
            reward_contract=self.reward_contract,
            acceptance_key=self.metric.key,
            metric_kind=self.metric.kind,
            metric_range=self.metric.range,
            higher_is_better=self.metric.higher_is_better,
            aggregation=self.metric.aggregation,
            state_fields=tuple(f.name for f in self.state),
            episode_steps=self.episode_steps,
            step_seconds=self.step_seconds,
            training=TrainingFacts(
                algorithm=training.algorithm,
                policy=training.policy,
                net_arch=str(list(net_arch)) if net_arch is not None else "SB3's default",
                n_envs=training.n_envs,
                # The learner and VecNormalize both take SB3's default when the spec sets none.
                gamma=float(training.hyperparameters.get("gamma", 0.99)),
                hyperparameters=dict(training.hyperparameters),
                normalize_obs=training.normalize_obs,
                normalize_reward=training.normalize_reward,
                profile=profile,
                timesteps=budget.timesteps,
                episodes=budget.episodes,
                checkpoints=budget.checkpoints,
                eval_episodes=budget.eval_episodes,
                scored_on=self.metric.scored_on,
                seconds=budget.seconds,
                source=training.source,
            ),
            world=self.world,
            reference_spread=self.reference_spread,
            records_trajectories=self.records_trajectories,
        )


HELD_OUT_SEED_BASE = 1_000_000
"""Held-out evaluation episode i of the MuJoCo tasks is reset with seed 1,000,000 + i."""


def success_rate_metric(aggregation: str, episodes: int = 100) -> MetricSpec:
    """A sparse-success task's metric: the share of held-out episodes whose `aggregation` rule holds."""
    return MetricSpec(
        key="success_rate",
        kind="success_rate",
        range=(0.0, 1.0),
        aggregation=aggregation,
        episodes=episodes,
        seed_base=HELD_OUT_SEED_BASE,
    )


WIDE_PPO_ENVS = 16
WIDE_PPO = {
    "n_steps": 128,
    "batch_size": 512,
    "n_epochs": 5,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}
"""SB3's PPO defaults (rl-baselines3-zoo's MuJoCo defaults) laid out the way Isaac Lab's rsl_rl PPO trains:
WIDE_PPO_ENVS envs stepped together, a few epochs over a few large mini-batches (Isaac Lab:
num_learning_epochs 5, num_mini_batches 4). A rollout stays SB3's 2,048 steps (16 envs x 128). Measured
here, it runs 3-4x the Ant's steps per second of one env with batch 64 and 10 epochs (docs/tasks-locomotion.md)."""
