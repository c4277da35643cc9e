"""The Pusher task: gymnasium's MuJoCo Pusher-v5 world, reward removed, success-rate metric."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tasks.base import Policy
from tasks.spec import BudgetProfile, TaskSpec, TrainingConfig, success_rate_metric

DESCRIPTION = """\
A seven-joint arm stands beside a table on which a small cylinder rests. Each episode the cylinder
starts at a random spot 17-36 cm from a fixed goal marker on the table, and the arm has 100 steps
(five seconds) to bring its hand to the cylinder and push it onto the marker, by commanding a torque
at each of its seven joints. Only the hand can touch the cylinder, which slides and soon stops when no
longer pushed. Design the reward that teaches this: the trained policy is judged only by whether the
cylinder's centre ends the episode within 8 cm of the goal's centre (on the marker)."""

# rl-baselines3-zoo has no Pusher entry; its ppo.yml gives MuJoCo tasks without a tuned entry the SB3
# defaults with `normalize: true` (the `mujoco-defaults` anchor, Ant-v4).
RL_ZOO_MUJOCO_DEFAULT_PPO: dict = {}


class PusherTask:
    root = Path(__file__).parent

    def __init__(self) -> None:
        from tasks.pusher import env

        self._env = env
        self.spec = TaskSpec(
            id="pusher",
            title="MuJoCo Pusher (reward removed)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(env.N_JOINTS,),
            action_doc=env.ACTION_DOC,
            metric=success_rate_metric(
                "share of held-out episodes whose last step leaves the object's centre within "
                f"{env.SUCCESS_DISTANCE} m of the goal in the table plane (deterministic policy)"
            ),
            # TrainingConfig's defaults: SB3 PPO, one env, VecNormalize (the zoo's `normalize: true`).
            training=TrainingConfig(
                hyperparameters=RL_ZOO_MUJOCO_DEFAULT_PPO,
                source="rl-baselines3-zoo hyperparams/ppo.yml, MuJoCo defaults (normalize: true, SB3 "
                "PPO defaults); the zoo has no Pusher entry",
            ),
            profiles={
                "quick": BudgetProfile(timesteps=4096, checkpoints=2, eval_episodes=10),
                # seconds: 6.6 CPU min per candidate measured (benchmarks/task_table.py; README "Tasks").
                "standard": BudgetProfile(timesteps=300_000, checkpoints=10, eval_episodes=100, seconds=396),
            },
        )

    def make_env(self):
        return self._env.make_env()

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.success_rate(policy, seeds)
