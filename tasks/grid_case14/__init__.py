"""Power-grid operation on Grid2Op's L2RPN Case14 sandbox, scored by the L2RPN 2020 competition score.

Nothing here imports grid2op, lightsim2grid or SB3 until an env is made or a policy is scored.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tasks.base import Policy
from tasks.grid_case14 import env
from tasks.spec import HELD_OUT_SEED_BASE, BudgetProfile, MetricSpec, TaskSpec, TrainingConfig
from tasks.world_facts import recorded

DESCRIPTION = """\
Operate a small power transmission grid (the IEEE 14-bus case of Grid2Op's L2RPN sandbox: 14
substations, 20 lines, 6 generators, 11 loads) through half a day of recorded demand and renewable
output, one decision every 5 minutes. Each step the operator may do nothing, move the elements of one
substation between its two busbars, switch one line, redispatch one thermal or hydro generator, or
curtail one wind or solar unit. Lines loaded past their thermal limit for too long are tripped by their
protections, and a cascade of trips blacks the grid out, ending the episode. Keep every load supplied
for the whole window; intervene to relieve overloads, and otherwise avoid costly switching and
redispatch. The trained policy is judged only by the L2RPN 2020 competition score on 16 held-out
windows: the operating cost of each, with every step after a blackout charged the whole demand,
interpolated between reference costs to 100 (idealised), 80 (a protections-off safe finish), 0
(do-nothing) and -100 (immediate blackout), then averaged."""

# PPO as the paper trains this task (arbo-paper.tex, appendix "Policy-training configuration": Grid2Op
# Case14, PPO, MLP 256-256, learning rate 3e-4; discount 0.99 in its "Environments" appendix), SB3's PPO
# defaults otherwise. Measured against SB3's DQN at the same budget: docs/tasks-grid.md, "How we got here".
PAPER_PPO = {
    "n_steps": 2048,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
}
PAPER_SOURCE = (
    "ARBO paper (seed/arbo-paper.tex), appendix table 'Policy-training configuration of the four oracles': "
    "Grid2Op Case14, PPO, MLP 256-256, learning rate 3e-4; discount 0.99 (appendix 'Environments'); "
    "stable-baselines3's PPO defaults otherwise (n_steps 2048, batch 64, 10 epochs, GAE 0.95, clip 0.2)."
)


class GridCase14Task:
    """The L2RPN Case14 sandbox with its 276 competition-like actions, as an arbo task."""

    root = Path(__file__).parent
    rollout_view = "2d"
    """The rollout is the grid drawn as a graph (tasks/grid_case14/rollout.py), in a 2D view."""

    def __init__(self) -> None:
        self.spec = TaskSpec(
            id="grid_case14",
            **recorded("grid_case14"),
            title="Power grid, L2RPN Case14 sandbox (Grid2Op)",
            description=DESCRIPTION,
            state=env.STATE_FIELDS,
            action_shape=(4,),
            action_doc=env.ACTION_DOC,
            metric=MetricSpec(
                key="l2rpn_score",
                kind="competition_score",
                range=(-100.0, 100.0),
                aggregation=(
                    "per held-out scenario window, the L2RPN 2020 score of the greedy policy's episode cost "
                    "(operating cost plus the demand lost after a blackout) against four cached anchor costs "
                    "(100 / 80 / 0 / -100); the mean over the 16 held-out windows"
                ),
                episodes=len(env.HELD_OUT_SCENARIOS),
                seed_base=HELD_OUT_SEED_BASE,
            ),
            training=TrainingConfig(
                algorithm="PPO",
                hyperparameters=PAPER_PPO,
                policy_kwargs={"net_arch": [256, 256]},
                source=PAPER_SOURCE,
            ),
            profiles={
                "quick": BudgetProfile(timesteps=2_048, checkpoints=1, eval_episodes=2),
                # seconds: the CPU time of one standard candidate measured through the oracle (a core to
                # itself gives that wall time; docs/tasks-grid.md, "The suite row").
                "standard": BudgetProfile(timesteps=40_960, checkpoints=4, eval_episodes=16, seconds=348),
            },
            training_seed_note=(
                "Training episode windows are drawn from the 10 training scenarios by each env's generator, "
                "seeded from the run's seed; held-out windows replay deterministically."
            ),
        )

    def make_env(self):
        from tasks.grid_case14.data import data_dir
        from tasks.grid_case14.world import GridWorld

        return GridWorld(data_dir())

    def rollout_logger(self):
        from tasks.grid_case14.rollout import GridRolloutLogger

        return GridRolloutLogger()

    def rollout_action(self, policy: Policy, obs: np.ndarray) -> int:
        return int(np.asarray(policy(obs[None])).reshape(-1)[0])

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        """F: the mean L2RPN score of the greedy policy over the held-out windows of `seeds`."""
        return env.l2rpn_score([s for _, s in self.scenario_scores(policy, seeds)])

    def do_nothing_score(self, seeds: Sequence[int]) -> float:
        """F of the do-nothing operator (action 0 at every step: the competition score's zero) on `seeds`."""
        return self.evaluate_policy(lambda obs: np.zeros(len(obs), dtype=np.int64), seeds)

    def scenario_scores(self, policy: Policy, seeds: Sequence[int]) -> list[tuple[str, float]]:
        """(window, score) per seed: seed HELD_OUT_SEED_BASE + i plays held-out window i."""
        from tasks.grid_case14.data import data_dir, load_anchors
        from tasks.grid_case14.world import GridWorld, play

        anchors = load_anchors()
        world = GridWorld(data_dir(), cached=False)
        out = []
        try:
            for seed in seeds:
                index = int(seed) - HELD_OUT_SEED_BASE
                if not 0 <= index < len(env.HELD_OUT_SCENARIOS):
                    raise ValueError(f"seed {seed} is no held-out window: use {HELD_OUT_SEED_BASE} + 0..15")
                record = play(
                    world, int(seed), lambda obs, _: int(np.asarray(policy(obs[None])).reshape(-1)[0])
                )
                out.append((record.scenario, score_record(record, anchors[record.scenario])))
        finally:
            world.close()
        return out


def score_record(record, anchor: dict) -> float:
    """The score of one played window against its cached anchor record."""
    cost = env.episode_cost(record.step_costs, anchor["demand"], anchor["max_price"], record.blackout)
    fields = {k: anchor[k] for k in ("best", "reco", "do_nothing", "worst", "do_nothing_completes")}
    return env.scenario_score(cost, env.Anchors(**fields))
