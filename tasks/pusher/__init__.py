"""The Pusher task: gymnasium's MuJoCo Pusher-v5 world, reward removed, success-rate metric."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tasks.base import Policy
from tasks.spec import WIDE_PPO, WIDE_PPO_ENVS, BudgetProfile, TaskSpec, TrainingConfig, success_rate_metric
from tasks.world_facts import recorded

DESCRIPTION = """\
A seven-joint arm stands beside a table on which a small cylinder rests. Each episode the cylinder
starts at a random spot 17-36 cm from a fixed goal marker on the table, and the arm has 100 steps
(five seconds) to bring its hand to the cylinder and push it onto the marker, by commanding a torque
at each of its seven joints. Only the hand can touch the cylinder, which slides and soon stops when no
longer pushed. Design the reward that teaches this: the trained policy is judged only by whether the
cylinder's centre ends the episode within 8 cm of the goal's centre (on the marker)."""


class PusherTask:
    root = Path(__file__).parent

    def __init__(self) -> None:
        from tasks.pusher import env

        self._env = env
        self.spec = TaskSpec(
            id="pusher",
            **recorded("pusher"),
            title="MuJoCo Pusher (reward removed)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(env.N_JOINTS,),
            action_doc=env.ACTION_DOC,
            metric=success_rate_metric(
                "share of held-out episodes whose last step leaves the object's centre within "
                f"{env.SUCCESS_DISTANCE} m of the goal in the table plane (deterministic policy)"
            ),
            # rl-baselines3-zoo has no Pusher entry; its ppo.yml gives MuJoCo tasks without one SB3's PPO
            # defaults with `normalize: true` (VecNormalize, TrainingConfig's default). Here in the wide
            # layout: measured, 0.30 at its best checkpoint in 3.4 min per candidate at 1M steps, the
            # score one env with batch 64 reached at 300k steps in 6.6 min.
            training=TrainingConfig(
                n_envs=WIDE_PPO_ENVS,
                hyperparameters=WIDE_PPO,
                source="rl-baselines3-zoo hyperparams/ppo.yml, MuJoCo defaults (normalize: true, SB3 PPO "
                "defaults; the zoo has no Pusher entry), in Isaac Lab's rsl_rl layout (16 envs, 5 epochs, "
                "4 mini-batches per rollout)",
            ),
            # sparse 0.00, reference 0.30 at the standard profile (docs/tasks-manipulation.md).
            thresholds=(0.1, 0.25),
            profiles={
                "quick": BudgetProfile(timesteps=4096, checkpoints=2, eval_episodes=10),
                # seconds: measured per candidate through the oracle (benchmarks/task_table.py; docs/tasks-manipulation.md).
                "standard": BudgetProfile(
                    timesteps=1_000_000, checkpoints=10, eval_episodes=100, seconds=204
                ),
            },
        )

    def make_env(self):
        return self._env.make_env()

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.success_rate(policy, seeds)
