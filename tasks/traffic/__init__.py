"""Traffic-signal control on SUMO via libsumo: the RESCO benchmark's networks, one task per network.

Nothing here imports SUMO, libsumo or SB3 until an env is made.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tasks.base import Policy
from tasks.spec import REWARD_CONTRACT, BudgetProfile, MetricSpec, TaskSpec, TrainingConfig
from tasks.state import EPISODE_KEY
from tasks.traffic import env
from tasks.traffic.networks import RESCO, TINY, Network
from tasks.world_facts import recorded

DESCRIPTION = """\
A road network runs its recorded or synthetic traffic demand (one hour on the RESCO networks) under
SUMO, the microscopic traffic simulator. Each signalised intersection picks, every 10 simulated seconds, which of its green
phases to show next; a change of phase costs 3 s of yellow first. Vehicles are never removed: a
vehicle a signal does not serve stays in its queue, and one that cannot enter the network waits at its
entry. All intersections share one learned policy, but each learns from its own reward only, computed
from its own lanes and signal. Design that per-intersection reward: the trained controllers are judged
only by the average delay of the network's trips (time lost against free flow plus time spent waiting
to enter), counting the vehicles still driving and those that never entered, at the best training
episode. {network}"""

NETWORK_NOTES = {
    "cologne1": "This network: one intersection of Cologne, Germany, morning peak (07:00-08:00).",
    "cologne8": "This network: eight intersections of a Cologne corridor, morning peak (07:00-08:00).",
    "ingolstadt7": "This network: seven intersections of Ingolstadt, Germany, afternoon (16:00-17:00).",
    "grid4x4": "This network: a synthetic 4 x 4 grid of intersections with one hour of generated demand.",
    "tiny": "This network: two four-way intersections 150 m apart, 10 minutes of random trips (a test task).",
}

STEPS_PER_EPISODE = {
    name: (n.end - n.begin) // env.CONTROL_STEP for name, n in {**RESCO, "tiny": TINY}.items()
}


def resco_dqn(agents: int) -> dict:
    """RESCO's IDQN configuration as SB3 DQN hyper-parameters, with parameters shared the way RESCO's
    own shared DQN (its MPLight agent) shares them: one update per joint step, the target network
    refreshed every 500 joint steps (SB3 counts timesteps over all sub-envs, hence the factor)."""
    return {
        "learning_rate": 1e-3,  # torch Adam's default, which RESCO's DQN agents use unchanged
        "buffer_size": 10_000,
        "learning_starts": 32,  # replay_start_size = BATCH_SIZE
        "batch_size": 32,
        "gamma": 0.99,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 500 * agents,
        "exploration_initial_eps": 1.0,
        "exploration_final_eps": 0.0,
        "exploration_fraction": 0.8,  # RESCO decays epsilon linearly over 80% of the training steps
    }


RESCO_SOURCE = (
    "RESCO (Ault & Sharon, 'Reinforcement Learning Benchmarks for Traffic Signal Control', NeurIPS 2021 "
    "Datasets and Benchmarks; github.com/Pi-Star-Lab/RESCO): config/agent_config.py 'IDQN' (BATCH_SIZE 32, "
    "GAMMA 0.99, EPS_START 1.0, EPS_END 0.0, TARGET_UPDATE 500, max_distance 200, state drq_norm, reward "
    "wait_norm) and agents/pfrl_dqn.py (Adam with defaults, replay buffer 10,000, replay start = batch size, "
    "epsilon decayed linearly over 80% of the steps, hidden layers 64-64); parameters shared as in its "
    "SharedDQN (MPLight). Not RESCO's: an MLP instead of its 2x2 convolution, SB3's gradient clip (10)."
)

PER_INTERSECTION = """

Here one environment step is one 10 s control step of one signalised intersection: compute_reward is
called once per intersection per step, `state` holds that intersection's fields only and `action` is
the phase index it chose (a 0-d array), and the total you return is that intersection's reward alone."""

LICENCES = {name: n.licence for name, n in {**RESCO, "tiny": TINY}.items()}


class TrafficTask:
    """One network of the RESCO benchmark (or the tiny test network) as an arbo task."""

    root = Path(__file__).parent

    def __init__(
        self,
        network: Network,
        standard_episodes: int,
        seconds: dict[str, float] | None = None,
        thresholds: tuple[float, ...] = (),
    ):
        self.network = network
        agents, lanes, out_lanes, phases = network.dims
        steps = STEPS_PER_EPISODE[network.name]
        seconds = seconds or {}
        quick_episodes = 3 if network is TINY else 1

        def profile(name: str, episodes: int) -> BudgetProfile:
            return BudgetProfile(
                timesteps=episodes * steps * agents,
                checkpoints=1,
                eval_episodes=1,
                episodes=episodes,
                seconds=seconds.get(name),
            )

        self.spec = TaskSpec(
            id=f"traffic-{network.name}",
            **recorded(f"traffic-{network.name}"),
            title=f"Traffic signals, RESCO {network.name} (SUMO)"
            if network is not TINY
            else "Traffic signals, tiny grid (SUMO)",
            reward_contract=REWARD_CONTRACT + PER_INTERSECTION,
            description=DESCRIPTION.format(
                network=f"{NETWORK_NOTES[network.name]} Licence of its files: {network.licence}."
            ),
            state=env.state_fields(lanes, out_lanes, phases),
            action_shape=(),
            action_doc=env.ACTION_DOC,
            metric=MetricSpec(
                key="negative_delay",
                kind="negative_delay",
                range=(-float(network.end - network.begin), 0.0),
                aggregation=(
                    "per training episode, minus the mean over every trip due in the episode of SUMO's time "
                    "loss plus departure delay (vehicles still driving and never departed included); the "
                    "score is the best (least delay) training episode"
                ),
                episodes=1,
                seed_base=1_000_000,
                scored_on="training_episodes",
            ),
            training=TrainingConfig(
                algorithm="DQN",
                policy="MlpPolicy",
                n_envs=agents,
                normalize_obs=False,
                normalize_reward=False,
                hyperparameters=resco_dqn(agents),
                policy_kwargs={"net_arch": [64, 64]},
                source=RESCO_SOURCE,
                record_every=steps * agents,
            ),
            thresholds=thresholds,
            profiles={
                "quick": profile("quick", quick_episodes),
                "standard": profile("standard", standard_episodes),
            },
            training_seed_note=(
                "Training episode k runs SUMO with a seed drawn from the run's seed and k; the demand is the "
                "network's own route file."
            ),
        )

    def make_env(self):
        from tasks.traffic.simulation import NetworkEnv

        return NetworkEnv(self.network)

    rollout_view = "2d"
    """The rollout is a map (tasks/traffic/rollout.py), shown in a 2D view."""

    def rollout_logger(self):
        from tasks.traffic.rollout import TrafficRolloutLogger

        return TrafficRolloutLogger()

    def rollout_action(self, policy: Policy, obs: np.ndarray) -> np.ndarray:
        """The shared policy acts on every intersection's row at once."""
        return np.asarray(policy(obs)).reshape(-1)

    def policy_spaces(self):
        """What the shared policy sees and picks: one intersection's observation row and green phase."""
        from tasks.traffic.simulation import row_spaces

        return row_spaces(self.network)

    def make_vec_env(self, record_dir: Path | None = None):
        """The learner's env: each intersection one sub-env of an SB3 VecEnv (shared parameters)."""
        from tasks.traffic.vec import IntersectionVecEnv

        return IntersectionVecEnv(self.network, record_dir)

    def episode_metric(self, record: Path) -> float:
        """F of one training episode from its tripinfo record: minus RESCO's average delay."""
        return env.negative_delay(record)

    def evaluate_policy(self, policy: Policy, seeds: Sequence[int]) -> float:
        """F of a policy over fresh episodes, one per seed (each intersection a row of the batch)."""
        values = []
        world = self.make_env()
        try:
            for seed in seeds:
                obs, _ = world.reset(seed=int(seed))
                while True:
                    obs, _, _, done, info = world.step(np.asarray(policy(obs)).reshape(-1))
                    if done:
                        break
                values.append(self.episode_metric(Path(info[EPISODE_KEY])))
        finally:
            world.close()
        return float(np.mean(values))

    def fixed_time_training_episodes(self, seed: int, episodes: int) -> list[float]:
        """F of each of the first `episodes` training episodes of a run with `seed`, played by the network's
        fixed-time programmes instead of a policy: the same SUMO seeds, so the same demand draws."""
        from tasks.traffic.simulation import training_episode_seed

        return [self.fixed_time_score([training_episode_seed(seed, k)]) for k in range(episodes)]

    def fixed_time_score(self, seeds: Sequence[int]) -> float:
        """F of the network's own fixed-time signal programmes (the second reference point)."""
        from tasks.traffic.simulation import fixed_time_tripinfo

        with tempfile.TemporaryDirectory(prefix="arbo-traffic-fixed-") as tmp:
            return float(
                np.mean(
                    [
                        self.episode_metric(fixed_time_tripinfo(self.network, int(s), Path(tmp) / f"{s}.xml"))
                        for s in seeds
                    ]
                )
            )


# seconds: wall time per standard candidate measured on the project's 2-core machine with a core to
# itself (benchmarks/traffic_table.py; docs/tasks-traffic.md). thresholds: about half-way from the
# fixed-time programmes' score to the reference reward's, and close to the reference's (same table).
def cologne1() -> TrafficTask:
    return TrafficTask(
        RESCO["cologne1"], standard_episodes=100, seconds={"standard": 138}, thresholds=(-30.0, -20.0)
    )


def cologne8() -> TrafficTask:
    return TrafficTask(
        RESCO["cologne8"], standard_episodes=100, seconds={"standard": 246}, thresholds=(-32.0, -22.0)
    )


def ingolstadt7() -> TrafficTask:
    return TrafficTask(
        RESCO["ingolstadt7"], standard_episodes=100, seconds={"standard": 270}, thresholds=(-70.0, -50.0)
    )


def grid4x4() -> TrafficTask:
    return TrafficTask(
        RESCO["grid4x4"], standard_episodes=100, seconds={"standard": 258}, thresholds=(-60.0, -35.0)
    )


def tiny() -> TrafficTask:
    return TrafficTask(TINY, standard_episodes=30)
