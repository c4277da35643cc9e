"""A traffic network as a gymnasium env, each episode's SUMO in a process of its own.

SUMO's outcome depends on where its objects lie in memory, so a simulation started after another one
closed in the same process can go differently from the same simulation in a fresh process, and the same
seed stops giving the same episode (tasks/traffic/host.py has the evidence). Here every episode runs in a
process forked from a clean host (tasks/traffic/episodes.py) that has never started SUMO, so episode k
of a seed is the same in every run, whatever ran before it, and a resumed run replays the uninterrupted
one. The env keeps only what crosses the process boundary: observations, states, phases, trip records.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np

from tasks.errors import TaskError
from tasks.state import EPISODE_KEY, STATE_KEY, vector_size
from tasks.traffic import env as doc
from tasks.traffic import protocol as p
from tasks.traffic.episodes import Episode, host
from tasks.traffic.networks import Network, folder_of


def training_episode_seed(seed: int, episode: int) -> int:
    """The SUMO seed of training episode `episode` (0, 1, ...) of a run trained with `seed`."""
    return (seed * 100_003 + episode) % 2**31


def row_spaces(network: Network) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    """One intersection's observation row and action: the spaces of the shared policy."""
    n, lanes, _, phases = network.dims
    return gym.spaces.Box(-np.inf, np.inf, (4 * lanes + phases + n,), np.float32), gym.spaces.Discrete(phases)


def _request(network: Network, seed: int, tripinfo: Path, control: bool) -> p.EpisodeRequest:
    # The episode process makes no files: the tiny network is generated (once) here.
    resolved = dataclasses.replace(network, folder=folder_of(network))
    return p.EpisodeRequest(network=resolved, seed=seed, tripinfo=str(tripinfo), control=control)


class NetworkEnv(gym.Env):
    """The whole network as one rewardless env: one row per intersection.

    observation: (N, 4L + P + N) float32; action: MultiDiscrete, one green-phase index per intersection;
    info[STATE_KEY]: (N, state size) float64, row i = tasks.state.pack of intersection i's state and action.
    The step that ends an episode ends its simulation (SUMO then writes its trip records) and puts the
    tripinfo path in info[EPISODE_KEY]. SUMO starts at reset, not at construction.
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, network: Network, record_dir: Path | None = None):
        self.network = network
        n, lanes, out_lanes, phases = network.dims
        self.fields = doc.state_fields(lanes, out_lanes, phases)
        row, _ = row_spaces(network)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n, *row.shape), np.float32)
        self.action_space = gym.spaces.MultiDiscrete([phases] * n)
        self._states_shape = (n, vector_size(self.fields, ()))
        self._record_dir = record_dir
        self._scratch: tempfile.TemporaryDirectory | None = None
        self._episode = 0
        self._seed = 0
        self._running: Episode | None = None
        self._intersections: list[p.IntersectionFacts] = []
        self.phases: list[int] = []
        """The green phase each intersection shows now (after reset: each one's first)."""
        self.frames: list[p.Frame] = []
        """The frames sampled during the last step, once `draw` has been called this episode."""
        self.tripinfo: Path | None = None

    @property
    def intersections(self) -> list[p.IntersectionFacts]:
        """The episode's signalised intersections, in observation-row order."""
        return list(self._intersections)

    def _records(self) -> Path:
        if self._record_dir is None:
            self._scratch = self._scratch or tempfile.TemporaryDirectory(prefix="arbo-traffic-")
            return Path(self._scratch.name)
        self._record_dir.mkdir(parents=True, exist_ok=True)
        return self._record_dir

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._seed, self._episode = int(seed), 0
        self._stop()
        self.tripinfo = self._records() / f"tripinfo_{self._episode:05d}.xml"
        sumo_seed = training_episode_seed(self._seed, self._episode)
        self._running = host().open(_request(self.network, sumo_seed, self.tripinfo, control=True))
        self._episode += 1
        started, payload = self._running.ask()
        obs, _ = self._arrays(payload)
        self._intersections = list(started.intersections)
        self.phases, self.frames = [0] * len(self._intersections), []
        return obs, {}

    def _arrays(self, payload: bytes) -> list[np.ndarray]:
        return p.arrays(payload, (np.float32, self.observation_space.shape), (np.float64, self._states_shape))

    def step(self, action):
        if self._running is None:
            raise TaskError("step() before reset(): the simulation is not running")
        actions = [int(a) for a in np.asarray(action).reshape(len(self._intersections))]
        stepped, payload = self._running.ask(p.Step(actions=actions))
        obs, states = self._arrays(payload)
        self.phases, self.frames = list(stepped.phases), list(stepped.frames)
        info = {STATE_KEY: states}
        if stepped.done:
            self._stop()
            info[EPISODE_KEY] = str(self.tripinfo)
        return obs, 0.0, False, stepped.done, info

    def draw(self, every: int) -> tuple[p.Scene, p.Frame]:
        """The network's lanes and signal links and the frame now; from now on each step's `frames` holds
        a frame every `every` simulated seconds (a rollout logger's hook)."""
        if self._running is None:
            raise TaskError("the simulation is not running: reset() first")
        drawn, _ = self._running.ask(p.Draw(every=every))
        return drawn.scene, drawn.frame

    def _stop(self) -> None:
        if self._running is not None:
            self._running.close()  # an unfinished episode's process closes SUMO and exits
            self._running = None

    def close(self) -> None:
        self._stop()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None


def fixed_time_tripinfo(network: Network, seed: int, tripinfo: Path) -> Path:
    """Run one episode under the network's own fixed-time signal programmes (no controller)."""
    episode = host().open(_request(network, seed, tripinfo, control=False))
    try:
        episode.ask()
    finally:
        episode.close()
    return tripinfo
