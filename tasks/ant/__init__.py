"""The Ant velocity-tracking tasks: gymnasium's MuJoCo Ant-v5 world, reward removed, on flat and rough
ground. Both read tasks/ant/env.py and share its reference reward."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np

from tasks.base import Policy
from tasks.rollout import Marker
from tasks.spec import WIDE_PPO, WIDE_PPO_ENVS, BudgetProfile, MetricSpec, TaskSpec, TrainingConfig
from tasks.world_facts import recorded

_DESCRIPTION = """\
A four-legged robot (MuJoCo's Ant: a ball-shaped torso with four two-jointed legs) stands on {ground}.
Each episode it receives one velocity command, kept for the whole 20 s episode: a forward and a sideways
speed in its own heading frame and a turning rate, drawn from [0, 1] m/s, [-0.5, 0.5] m/s and
[-0.5, 0.5] rad/s. It sees the command and its own measured velocity, and sets a target angle for each
of its eight joints, which position servos follow. Design the reward that teaches it to move as
commanded without falling: the trained policy is judged only by how closely its velocity follows the
command over held-out episodes, and a fall (the torso below 0.2 m or above 1.0 m) is billed the
command's speed for every step it cuts off."""

_GROUNDS = {
    "flat": "flat ground",
    "rough": (
        "rough ground it cannot see: a fixed field of bumps up to 8 cm high on a 25 cm grid, the same in "
        "every episode"
    ),
}

# The policy settings of rl-baselines3-zoo's tuned MuJoCo entries (hyperparams/ppo.yml: Hopper-v4,
# HalfCheetah-v4, Humanoid-v4), except the initial action noise: log_std_init -1 (std 0.37 of the
# [-1, 1] joint-target range) in place of -2, so the servo targets explore more than 0.14 of it.
ANT_POLICY = {
    "log_std_init": -1,
    "ortho_init": False,
    "activation_fn": "relu",
    "net_arch": {"pi": [256, 256], "vf": [256, 256]},
}


def velocity_arrows(data, command) -> list[Marker]:
    """The Ant's command and measured velocity as arrows 0.5 m above its torso, in world coordinates."""
    from tasks.ant.env import _heading

    yaw = _heading(data.qpos[3:7])
    c, s = np.cos(yaw), np.sin(yaw)
    above = np.add(data.qpos[:3], (0.0, 0.0, 0.5)).tolist()
    commanded = [c * command[0] - s * command[1], s * command[0] + c * command[1], 0.0]
    return [
        Marker("command", above, vector=commanded, color=(255, 200, 0, 255)),
        Marker("command_yaw_rate", above, vector=[0.0, 0.0, float(command[2])], color=(255, 120, 0, 255)),
        Marker("velocity", above, vector=[*data.qvel[:2].tolist(), 0.0], color=(80, 160, 255, 255)),
    ]


class _AntTask:
    root = Path(__file__).parent
    terrain = "flat"
    profiles: ClassVar[dict[str, BudgetProfile]] = {}
    thresholds: ClassVar[tuple[float, ...]] = ()

    def __init__(self) -> None:
        from tasks.ant import env

        self._env = env
        low, high = env.METRIC_RANGE
        self.spec = TaskSpec(
            id=f"ant_{self.terrain}",
            **recorded(f"ant_{self.terrain}"),
            title=f"MuJoCo Ant velocity tracking on {self.terrain} ground (reward removed)",
            description=_DESCRIPTION.format(ground=_GROUNDS[self.terrain]),
            state=env.STATE_FIELDS,
            action_shape=(8,),
            action_doc=env.ACTION_DOC,
            metric=MetricSpec(
                key="tracking_score",
                kind="negative_error",
                range=(round(low, 4), high),
                aggregation=(
                    "minus the mean over held-out episodes of (mean per-step tracking error over the steps "
                    "lived + the command's speed x the share of the 400 steps a fall removed), in m/s; "
                    "deterministic policy"
                ),
                episodes=self.profiles["standard"].eval_episodes,
                seed_base=1_000_000,
            ),
            # rl-baselines3-zoo's Ant-v4 PPO (hyperparams/ppo.yml: the MuJoCo defaults, normalize: true,
            # so VecNormalize, TrainingConfig's default) in the wide layout of tasks.spec.WIDE_PPO. Measured
            # here: the servo ant walked with it (-0.23 at 1M steps) where one env with batch 64 reached
            # -0.56 at 300k, and it runs 3-4x the steps per second.
            training=TrainingConfig(
                n_envs=WIDE_PPO_ENVS,
                hyperparameters=WIDE_PPO,
                policy_kwargs=ANT_POLICY,
                source=(
                    "rl-baselines3-zoo hyperparams/ppo.yml: Ant-v4 (SB3 PPO, normalize: true) and the "
                    "policy_kwargs of its tuned Hopper/HalfCheetah/Humanoid entries, in Isaac Lab's rsl_rl "
                    "layout (16 envs, 5 epochs, 4 mini-batches per rollout); log_std_init -1 (measured)"
                ),
            ),
            thresholds=self.thresholds,
            profiles=self.profiles,
        )

    def make_env(self):
        return self._env.make_env(self.terrain)

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.tracking_score(policy, seeds, self.terrain)

    def rollout_markers(self, env) -> list[Marker]:
        """Arrows over the torso for the rollout (tasks/rollout.py): the commanded planar velocity (the
        heading-frame command turned into the world frame), the measured one, and the commanded yaw
        rate as a vertical arrow (right-hand rule; 1 m per m/s or rad/s)."""
        return velocity_arrows(env.unwrapped.data, env.command)


# Standard budget: 1M steps, where the tracking curve had flattened in the measurements
# (docs/tasks-locomotion.md: -0.255 at its best checkpoint against the untrained policy's -0.710). `seconds` was
# measured through the oracle on a core of its own.
class AntFlatTask(_AntTask):
    terrain = "flat"
    thresholds = (-0.5, -0.3)  # untrained -0.710, reference -0.255 (docs/tasks-locomotion.md)
    profiles: ClassVar[dict[str, BudgetProfile]] = {
        "quick": BudgetProfile(timesteps=2048, checkpoints=1, eval_episodes=2),
        "standard": BudgetProfile(timesteps=1_000_000, checkpoints=10, eval_episodes=20, seconds=7.5 * 60),
    }


# Shares ant_flat's configuration and standard budget. Blind on the bumps it learns more slowly and is
# still improving at 1M steps, so a `long` profile of 2M steps is there for searches that can pay for it.
class AntRoughTask(_AntTask):
    terrain = "rough"
    thresholds = (-0.65, -0.6)  # untrained -0.714, reference -0.583 at 1M steps (docs/tasks-locomotion.md)
    profiles: ClassVar[dict[str, BudgetProfile]] = {
        "quick": BudgetProfile(timesteps=2048, checkpoints=1, eval_episodes=2),
        "standard": BudgetProfile(timesteps=1_000_000, checkpoints=10, eval_episodes=20, seconds=9.9 * 60),
        "long": BudgetProfile(timesteps=2_000_000, checkpoints=10, eval_episodes=20, seconds=18.8 * 60),
    }
