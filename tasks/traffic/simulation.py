"""One SUMO simulation of a network, stepped through libsumo: signals, detectors and trip records.

libsumo holds one simulation per process and a second start silently replaces the first, so this module
owns the process's simulation: starting a second while one runs raises instead. The oracle runs each
candidate's learner in a process of its own, so candidates never share a simulation.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from tasks.errors import TaskError
from tasks.state import EPISODE_KEY, STATE_KEY, pack
from tasks.traffic import env as doc
from tasks.traffic.networks import Network, folder_of, sumo_home

_owner: object | None = None


def _libsumo():
    sumo_home()  # SUMO_HOME must be set before libsumo loads its data
    import libsumo

    return libsumo


def training_episode_seed(seed: int, episode: int) -> int:
    """The SUMO seed of training episode `episode` (0, 1, ...) of a run trained with `seed`."""
    return (seed * 100_003 + episode) % 2**31


def sumo_command(network: Network, seed: int, tripinfo: Path) -> list[str]:
    folder = folder_of(network)
    return [
        "sumo",
        "-n",
        str(folder / network.net),
        "-r",
        str(folder / network.routes),
        "--begin",
        str(network.begin),
        "--end",
        str(network.end),
        "--seed",
        str(seed),
        # Unserved vehicles stay queued: no teleporting them away.
        "--time-to-teleport",
        "-1",
        # SUMO forgets waits older than this; longer than an episode, nothing is forgotten.
        "--waiting-time-memory",
        str(network.end - network.begin + 10 * doc.CONTROL_STEP),
        "--tripinfo-output",
        str(tripinfo),
        "--tripinfo-output.write-unfinished",
        "--tripinfo-output.write-undeparted",
        "--no-step-log",
        "--no-warnings",
    ]


def _claim(owner: object) -> None:
    global _owner
    if _owner is not None and _owner is not owner:
        raise TaskError(
            "libsumo runs one simulation per process and one is running: close the other traffic env first"
        )
    _owner = owner


def _release(owner: object) -> None:
    global _owner
    if _owner is owner:
        _owner = None


class Intersection:
    """One controlled signal: its lanes, its green phases and the waits of the vehicles it holds."""

    def __init__(self, sumo, tls: str, index: int):
        self.tls, self.index = tls, index
        lanes, out_lanes = [], []
        for link in sumo.trafficlight.getControlledLinks(tls):
            for incoming, outgoing, _ in link:
                if incoming not in lanes:
                    lanes.append(incoming)
                if outgoing not in out_lanes:
                    out_lanes.append(outgoing)
        program = sumo.trafficlight.getAllProgramLogics(tls)[0]
        greens = []
        for phase in program.phases:
            if "y" not in phase.state and any(c in "Gg" for c in phase.state) and phase.state not in greens:
                greens.append(phase.state)
        self.lanes, self.out_lanes, self.greens = lanes, out_lanes, greens
        self.full_length = [sumo.lane.getLength(lane) for lane in lanes]
        self.length = [min(n, doc.DETECTION_RANGE) for n in self.full_length]
        self.speed_limit = [sumo.lane.getMaxSpeed(lane) for lane in lanes]
        self.current, self.target, self.changed, self.since_change = 0, 0, False, 0.0
        self.baseline: dict[str, float] = {}
        self.detected: set[str] = set()
        sumo.trafficlight.setRedYellowGreenState(tls, greens[0])

    def request(self, sumo, action: int) -> None:
        self.target = int(action) % len(self.greens)
        self.changed = self.target != self.current
        if self.changed:
            now, nxt = self.greens[self.current], self.greens[self.target]
            yellow = "".join("y" if c in "Gg" and n in "rs" else c for c, n in zip(now, nxt, strict=True))
            sumo.trafficlight.setRedYellowGreenState(self.tls, yellow)

    def switch(self, sumo) -> None:
        if self.changed:
            sumo.trafficlight.setRedYellowGreenState(self.tls, self.greens[self.target])
            self.current = self.target

    def observe(self, sumo, fields: dict[str, np.ndarray]) -> np.ndarray:
        """Fill this intersection's state fields; returns the per-lane speed sums (for the observation)."""
        lane_vehicles, queue = fields["lane_vehicles"], fields["lane_queue"]
        wait, max_wait, mean_speed = fields["lane_wait"], fields["lane_max_wait"], fields["lane_mean_speed"]
        speed_sum = np.zeros_like(mean_speed)
        vehicle = sumo.vehicle
        detected: set[str] = set()
        for k, lane in enumerate(self.lanes):
            full = self.full_length[k]
            for vid in sumo.lane.getLastStepVehicleIDs(lane):
                if full - vehicle.getLanePosition(vid) > doc.DETECTION_RANGE:
                    continue
                detected.add(vid)
                speed = vehicle.getSpeed(vid)
                accumulated = vehicle.getAccumulatedWaitingTime(vid)
                if vid not in self.baseline:
                    # A vehicle first seen halted began this halt here: count it from its start.
                    self.baseline[vid] = accumulated - vehicle.getWaitingTime(vid)
                own_wait = accumulated - self.baseline[vid]
                lane_vehicles[k] += 1
                queue[k] += speed < doc.HALTING_SPEED
                wait[k] += own_wait
                max_wait[k] = max(max_wait[k], own_wait)
                speed_sum[k] += speed
        np.divide(speed_sum, np.maximum(lane_vehicles, 1), out=mean_speed)
        for vid in self.baseline.keys() - detected:
            del self.baseline[vid]
        fields["throughput"][...] = len(self.detected - detected)
        self.detected = detected
        for k, lane in enumerate(self.out_lanes):
            fields["out_lane_vehicles"][k] = sumo.lane.getLastStepVehicleNumber(lane)
            fields["out_lane_queue"][k] = sumo.lane.getLastStepHaltingNumber(lane)
        n, no, p = len(self.lanes), len(self.out_lanes), len(self.greens)
        fields["lane_mask"][:n] = 1
        fields["lane_length"][:n] = self.length
        fields["lane_speed_limit"][:n] = self.speed_limit
        fields["out_lane_mask"][:no] = 1
        fields["phase"][self.current] = 1
        fields["phase_mask"][:p] = 1
        fields["phase_changed"][...] = float(self.changed)
        fields["time_since_change"][...] = self.since_change
        return speed_sum


def row_spaces(network: Network) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    """One intersection's observation row and action: the spaces of the shared policy."""
    n, lanes, _, phases = network.dims
    return gym.spaces.Box(-np.inf, np.inf, (4 * lanes + phases + n,), np.float32), gym.spaces.Discrete(phases)


class NetworkEnv(gym.Env):
    """The whole network as one rewardless env: one row per intersection.

    observation: (N, 4L + P + N) float32; action: MultiDiscrete, one green-phase index per intersection;
    info[STATE_KEY]: (N, state size) float64, row i = tasks.state.pack of intersection i's state and action.
    The step that ends an episode closes the simulation (SUMO then writes its trip records) and puts the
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
        self._record_dir = record_dir
        self._scratch: tempfile.TemporaryDirectory | None = None
        self._episode = 0
        self._seed = 0
        self._running = False
        self._intersections: list[Intersection] = []
        self._watchers: list[Callable[[Any], None]] = []
        self.tripinfo: Path | None = None

    @property
    def sumo(self) -> Any:
        """The libsumo module driving this env's simulation (only while an episode runs)."""
        if not self._running:
            raise TaskError("the simulation is not running: reset() first")
        return _libsumo()

    @property
    def intersections(self) -> list[Intersection]:
        """The episode's signalised intersections, in observation-row order."""
        return list(self._intersections)

    def watch(self, callback: Callable[[Any], None]) -> None:
        """Call `callback(libsumo)` after every simulated second of this episode (a rollout logger's hook)."""
        self._watchers.append(callback)

    def _advance(self, sumo, seconds: int) -> None:
        for _ in range(seconds):
            sumo.simulationStep()
            for watcher in self._watchers:
                watcher(sumo)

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
        self._watchers = []
        _claim(self)
        sumo = _libsumo()
        self.tripinfo = self._records() / f"tripinfo_{self._episode:05d}.xml"
        sumo.start(
            sumo_command(self.network, training_episode_seed(self._seed, self._episode), self.tripinfo)
        )
        self._running = True
        self._episode += 1
        lights = self.network.lights or sumo.trafficlight.getIDList()
        self._intersections = [Intersection(sumo, tls, i) for i, tls in enumerate(lights)]
        self._check_dims()
        obs, _ = self._observe(sumo, np.zeros(len(self._intersections)))
        return obs, {}

    def _check_dims(self) -> None:
        found = (
            len(self._intersections),
            max(len(x.lanes) for x in self._intersections),
            max(len(x.out_lanes) for x in self._intersections),
            max(len(x.greens) for x in self._intersections),
        )
        if found != self.network.dims:
            raise TaskError(
                f"network {self.network.name}: dims are {found}, the table says {self.network.dims}"
            )

    def step(self, action):
        if not self._running:
            raise TaskError("step() before reset(): the simulation is not running")
        sumo = _libsumo()
        action = np.asarray(action).reshape(len(self._intersections))
        for x, a in zip(self._intersections, action, strict=True):
            x.request(sumo, a)
        self._advance(sumo, doc.YELLOW)
        for x in self._intersections:
            x.switch(sumo)
        self._advance(sumo, doc.CONTROL_STEP - doc.YELLOW)
        for x in self._intersections:
            x.since_change = doc.CONTROL_STEP - doc.YELLOW if x.changed else x.since_change + doc.CONTROL_STEP
        obs, states = self._observe(sumo, action)
        info = {STATE_KEY: states}
        done = sumo.simulation.getTime() >= self.network.end
        if done:
            self._stop()
            info[EPISODE_KEY] = str(self.tripinfo)
        return obs, 0.0, False, done, info

    def _observe(self, sumo, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, lanes, _, phases = self.network.dims
        obs = np.zeros(self.observation_space.shape, np.float32)
        rows = []
        time = sumo.simulation.getTime() - self.network.begin
        for i, x in enumerate(self._intersections):
            fields = {f.name: np.zeros(f.shape) for f in self.fields}
            speed_sum = x.observe(sumo, fields)
            fields["time"][...] = time
            rows.append(pack(self.fields, fields, action[i]))
            queue, vehicles = fields["lane_queue"], fields["lane_vehicles"]
            obs[i, :lanes] = queue / 28
            obs[i, lanes : 2 * lanes] = (vehicles - queue) / 28
            obs[i, 2 * lanes : 3 * lanes] = fields["lane_wait"] / 28
            obs[i, 3 * lanes : 4 * lanes] = speed_sum / 560
            obs[i, 4 * lanes : 4 * lanes + phases] = fields["phase"]
            obs[i, 4 * lanes + phases + i] = 1
        return obs, np.stack(rows)

    def _stop(self) -> None:
        if self._running:
            _libsumo().close()
            self._running = False
        _release(self)

    def close(self) -> None:
        self._stop()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None


def fixed_time_tripinfo(network: Network, seed: int, tripinfo: Path) -> Path:
    """Run one episode under the network's own fixed-time signal programmes (no controller)."""
    owner = object()
    _claim(owner)
    sumo = _libsumo()
    try:
        sumo.start(sumo_command(network, seed, tripinfo))
        while sumo.simulation.getTime() < network.end:
            sumo.simulationStep()
        sumo.close()
    finally:
        _release(owner)
    return tripinfo
