"""The Adroit door task: gymnasium-robotics' AdroitHandDoor-v1, reward removed, success-rate metric."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tasks.base import Policy
from tasks.spec import BudgetProfile, TaskSpec, TrainingConfig, success_rate_metric
from tasks.world_facts import recorded

DESCRIPTION = """\
A robotic hand with five fingers and 24 joints, mounted on an arm that can move and turn it, faces a
closed door. Each episode the door's frame stands at a slightly different place in front of the hand.
In 200 steps (two seconds) the hand must reach the door's lever handle, turn it to free the latch, and
pull the door open on its hinge, by commanding a target position for each of its 28 actuated joints.
Design the reward that teaches this: the trained policy is judged only by whether the door stands open
(at least 1.35 rad of its 1.57 rad swing) for more than 25 of the episode's 200 steps."""


class AdroitDoorTask:
    root = Path(__file__).parent

    def __init__(self) -> None:
        from tasks.adroit_door import env

        self._env = env
        self.spec = TaskSpec(
            id="adroit_door",
            **recorded("adroit_door"),
            title="Adroit hand door opening (gymnasium-robotics AdroitHandDoor-v1, reward removed)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(env.N_ACTUATORS,),
            action_doc=env.ACTION_DOC,
            metric=success_rate_metric(
                "share of held-out episodes in which the door hinge is at or past "
                f"{env.OPEN_ANGLE} rad on more than {env.OPEN_STEPS_FOR_SUCCESS} of the "
                f"{env.EPISODE_STEPS} steps (the benchmark's rule; deterministic policy)"
            ),
            # TrainingConfig's defaults: SB3 PPO, one env, VecNormalize (the zoo's `normalize: true`).
            training=TrainingConfig(
                hyperparameters={},
                source="rl-baselines3-zoo hyperparams/ppo.yml, MuJoCo defaults (normalize: true, SB3 "
                "PPO defaults); neither the zoo nor gymnasium-robotics publishes an Adroit entry",
            ),
            # The standard budget is more than this project's 2-core machine runs comfortably: measured
            # here (benchmarks/task_table.py), a 1M-step candidate takes ~29 min of a core, twice the
            # suite's 15-minute aim; at it the reference reward opens the door in 26% of held-out
            # episodes, the sparse reward in 1%. The quick profile exists for tests only.
            # sparse 0.01, reference 0.26 at the standard profile (docs/tasks-manipulation.md).
            thresholds=(0.1, 0.2),
            profiles={
                "quick": BudgetProfile(timesteps=4096, checkpoints=2, eval_episodes=5),
                "standard": BudgetProfile(
                    timesteps=1_000_000, checkpoints=10, eval_episodes=100, seconds=29.8 * 60
                ),
            },
        )

    def make_env(self):
        return self._env.make_env()

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.success_rate(policy, seeds)
