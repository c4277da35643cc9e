"""The Reacher task: gymnasium's MuJoCo Reacher-v5 world, reward removed, success-rate metric."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tasks.base import Policy
from tasks.rollout import Marker
from tasks.spec import BudgetProfile, TaskSpec, TrainingConfig, success_rate_metric
from tasks.world_facts import recorded

DESCRIPTION = """\
A two-link arm lies flat on a table, its shoulder fixed at the origin. Each episode a target appears at
a random point within reach, and the arm has 50 steps (one second) to bring its fingertip to the target
and hold it there, by commanding a torque at each of its two joints. Design the reward that teaches this:
the trained policy is judged only by whether the fingertip ends the episode within 5 cm of the target."""

# rl-baselines3-zoo, hyperparams/ppo.yml, entry for Reacher (tuned with Optuna; normalize: true).
RL_ZOO_REACHER_PPO = {
    "n_steps": 512,
    "batch_size": 32,
    "gamma": 0.9,
    "learning_rate": 0.000104019,
    "ent_coef": 7.52585e-08,
    "clip_range": 0.3,
    "n_epochs": 5,
    "gae_lambda": 1.0,
    "max_grad_norm": 0.9,
    "vf_coef": 0.950368,
}


class ReacherTask:
    root = Path(__file__).parent

    def __init__(self) -> None:
        from tasks.reacher import env

        self._env = env
        self.spec = TaskSpec(
            id="reacher",
            **recorded("reacher"),
            title="MuJoCo Reacher (reward removed)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(2,),
            action_doc=env.ACTION_DOC,
            metric=success_rate_metric(
                "share of held-out episodes whose last step leaves the fingertip within "
                f"{env.SUCCESS_DISTANCE} m of the target (deterministic policy)"
            ),
            # TrainingConfig's defaults: SB3 PPO, one env, VecNormalize (the zoo's `normalize: true`).
            training=TrainingConfig(
                hyperparameters=RL_ZOO_REACHER_PPO,
                source="rl-baselines3-zoo hyperparams/ppo.yml, Reacher (tuned, normalize: true)",
            ),
            # sparse 0.17, reference 0.91 at the standard profile (docs/tasks-reacher.md).
            thresholds=(0.5, 0.8),
            profiles={
                "quick": BudgetProfile(timesteps=2048, checkpoints=2, eval_episodes=10),
                # seconds: the measured 5.9 min per candidate of docs/tasks-reacher.md (benchmarks/task_table.py).
                "standard": BudgetProfile(timesteps=300_000, checkpoints=12, eval_episodes=100, seconds=354),
            },
        )

    def make_env(self):
        return self._env.make_env()

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        return self._env.success_rate(policy, seeds)

    def rollout_markers(self, env) -> list[Marker]:
        """The success zone around the target, for the rollout the oracle logs (tasks/rollout.py)."""
        target = env.unwrapped.data.body("target").xpos
        zone = Marker(
            "success_zone", target.tolist(), radius=self._env.SUCCESS_DISTANCE, color=(80, 200, 80, 70)
        )
        return [zone]
