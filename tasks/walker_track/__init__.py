"""The Walker speed-tracking task: gymnasium's MuJoCo Walker2d-v5 world, reward removed."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tasks.base import Policy
from tasks.rollout import Marker
from tasks.spec import WIDE_PPO, WIDE_PPO_ENVS, BudgetProfile, MetricSpec, TaskSpec, TrainingConfig
from tasks.world_facts import recorded

DESCRIPTION = """\
A two-legged robot walks in a vertical plane (MuJoCo's Walker2d: a torso on two legs of thigh, shin and
foot). Each episode it receives one forward-speed command, kept for the whole 8 s episode and drawn
from [0.5, 1.5] m/s; it sees the command and commands a torque at each of its six joints. Design the
reward that teaches it to walk at the commanded speed without falling: the trained policy is judged only
by how closely its forward speed follows the command over held-out episodes, and a fall (the torso
below 0.8 m or pitched more than 1 rad) is billed the commanded speed for every step it cuts off."""


class WalkerTrackTask:
    root = Path(__file__).parent

    def __init__(self) -> None:
        from tasks.walker_track import env

        self._env = env
        profiles = {
            "quick": BudgetProfile(timesteps=2048, checkpoints=1, eval_episodes=2),
            # Measured (benchmarks/locomotion_table.py --task walker_track, seed 0): reference -0.316 at its
            # best checkpoint (501k) against the untrained policy's -2.171; the zoo trains Walker2d for 1M.
            "standard": BudgetProfile(
                timesteps=1_000_000, checkpoints=10, eval_episodes=20, seconds=4.4 * 60
            ),
        }
        self.spec = TaskSpec(
            id="walker_track",
            **recorded("walker_track"),
            title="MuJoCo Walker2d speed tracking (reward removed)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(6,),
            action_doc=env.ACTION_DOC,
            metric=MetricSpec(
                key="tracking_score",
                kind="negative_error",
                range=env.METRIC_RANGE,
                aggregation=(
                    "minus the mean over held-out episodes of (mean per-step |forward speed - command| "
                    "over the steps lived + the command x the share of the 1000 steps a fall removed), "
                    "in m/s; deterministic policy"
                ),
                episodes=profiles["standard"].eval_episodes,
                seed_base=1_000_000,
            ),
            # SB3's PPO defaults with VecNormalize (TrainingConfig's default; the zoo's `normalize: true`) in
            # the wide layout of tasks.spec.WIDE_PPO. Measured here, it beat the zoo's tuned Walker2d-v4
            # entry (one env, n_steps 512, batch 32, 20 epochs, lr 5e-5) at every count: -0.316 best and
            # -0.545 final at 1M steps in 4.4 min, against -0.612 and -1.032 at 300k in 11.3 min.
            training=TrainingConfig(
                n_envs=WIDE_PPO_ENVS,
                hyperparameters=WIDE_PPO,
                source="rl-baselines3-zoo hyperparams/ppo.yml, MuJoCo defaults (SB3 PPO, normalize: true), in "
                "Isaac Lab's rsl_rl layout (16 envs, 5 epochs, 4 mini-batches per rollout); measured better "
                "here than the zoo's tuned Walker2d-v4 entry",
            ),
            # untrained -2.171, reference -0.316 at the standard profile (docs/tasks-locomotion.md).
            thresholds=(-1.0, -0.5),
            profiles=profiles,
        )

    def make_env(self):
        return self._env.make_env()

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.tracking_score(policy, seeds)

    def rollout_markers(self, env) -> list[Marker]:
        """Arrows above the torso for the rollout (tasks/rollout.py): the commanded forward speed and
        the measured one (1 m per m/s; the walker moves along +x)."""
        data = env.unwrapped.data
        above = np.add(data.body("torso").xpos, (0.0, 0.0, 0.6)).tolist()
        return [
            Marker("command", above, vector=[env.command, 0.0, 0.0], color=(255, 200, 0, 255)),
            Marker("velocity", above, vector=[float(data.qvel[0]), 0.0, 0.0], color=(80, 160, 255, 255)),
        ]
