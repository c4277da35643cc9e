"""One SUMO simulation of a network running in this process through libsumo: signals, detectors, trips.

This is the episode process's half of a traffic env (tasks/traffic/host.py forks one process per
episode and runs one `LiveEpisode` in it); nothing else should start SUMO in a process that will start
it again, because SUMO's results depend on where its objects lie in memory (docs/tasks-traffic.md).
libsumo holds one simulation per process and a second start silently replaces the first, so this module
owns the process's simulation: starting a second while one runs raises instead.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tasks.errors import TaskError
from tasks.state import pack
from tasks.traffic import env as doc
from tasks.traffic.networks import Network, folder_of, sumo_home
from tasks.traffic.protocol import Frame, IntersectionFacts, Scene

_owner: object | None = None


def _libsumo():
    sumo_home()  # SUMO_HOME must be set before libsumo loads its data
    import libsumo

    return libsumo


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


class LiveEpisode:
    """One episode of the network under control, in this process: SUMO starts at construction, and the
    step that ends the episode closes it (SUMO then writes its trip records).

    observe/step give the observation (N, 4L + P + N) float32 and the states (N, state size) float64,
    row i = tasks.state.pack of intersection i's state and action.
    """

    def __init__(self, network: Network, seed: int, tripinfo: Path):
        self.network = network
        _, lanes, out_lanes, phases = network.dims
        self.fields = doc.state_fields(lanes, out_lanes, phases)
        self._watchers: list[Callable[[Any], None]] = []
        self._frames: list[Frame] = []
        _claim(self)
        sumo = _libsumo()
        try:
            sumo.start(sumo_command(network, seed, tripinfo))
        except Exception:
            _release(self)
            raise
        self._running = True
        lights = network.lights or sumo.trafficlight.getIDList()
        self.intersections = [Intersection(sumo, tls, i) for i, tls in enumerate(lights)]
        self._check_dims()

    def _check_dims(self) -> None:
        found = (
            len(self.intersections),
            max(len(x.lanes) for x in self.intersections),
            max(len(x.out_lanes) for x in self.intersections),
            max(len(x.greens) for x in self.intersections),
        )
        if found != self.network.dims:
            self.close()
            raise TaskError(
                f"network {self.network.name}: dims are {found}, the table says {self.network.dims}"
            )

    def facts(self) -> list[IntersectionFacts]:
        return [
            IntersectionFacts(
                index=x.index,
                tls=x.tls,
                lanes=x.lanes,
                out_lanes=x.out_lanes,
                greens=x.greens,
                full_length=x.full_length,
                speed_limit=x.speed_limit,
            )
            for x in self.intersections
        ]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """One control step: (observation, states, done)."""
        sumo = _libsumo()
        action = np.asarray(action).reshape(len(self.intersections))
        for x, a in zip(self.intersections, action, strict=True):
            x.request(sumo, a)
        self._advance(sumo, doc.YELLOW)
        for x in self.intersections:
            x.switch(sumo)
        self._advance(sumo, doc.CONTROL_STEP - doc.YELLOW)
        for x in self.intersections:
            x.since_change = doc.CONTROL_STEP - doc.YELLOW if x.changed else x.since_change + doc.CONTROL_STEP
        obs, states = self.observe(action)
        done = sumo.simulation.getTime() >= self.network.end
        if done:
            self.close()
        return obs, states, done

    def _advance(self, sumo, seconds: int) -> None:
        for _ in range(seconds):
            sumo.simulationStep()
            for watcher in self._watchers:
                watcher(sumo)

    def observe(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sumo = _libsumo()
        n, lanes, _, phases = self.network.dims
        obs = np.zeros((n, 4 * lanes + phases + n), np.float32)
        rows = []
        time = sumo.simulation.getTime() - self.network.begin
        for i, x in enumerate(self.intersections):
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

    def draw(self, every: int) -> tuple[Scene, Frame]:
        """The network's lanes and links, and the frame now; from now on a frame every `every` seconds of
        simulated time (counted from the episode's begin), collected for `take_frames`."""
        sumo = _libsumo()
        lanes = {lane: [tuple(p) for p in sumo.lane.getShape(lane)] for lane in sumo.lane.getIDList()}
        links = {
            x.tls: [
                [incoming for incoming, _, _ in link] for link in sumo.trafficlight.getControlledLinks(x.tls)
            ]
            for x in self.intersections
        }

        def sample(sumo) -> None:
            if int(sumo.simulation.getTime() - self.network.begin) % every == 0:
                self._frames.append(self._frame(sumo))

        self._watchers.append(sample)
        return Scene(lanes=lanes, links=links), self._frame(sumo)

    def _frame(self, sumo) -> Frame:
        vehicle = sumo.vehicle
        ids = vehicle.getIDList()
        return Frame(
            time=sumo.simulation.getTime(),
            positions=[vehicle.getPosition(v) for v in ids],
            speeds=[vehicle.getSpeed(v) for v in ids],
            lights={x.tls: sumo.trafficlight.getRedYellowGreenState(x.tls) for x in self.intersections},
        )

    def take_frames(self) -> list[Frame]:
        frames, self._frames = self._frames, []
        return frames

    def close(self) -> None:
        if self._running:
            _libsumo().close()
            self._running = False
        _release(self)


def run_fixed_time(network: Network, seed: int, tripinfo: Path) -> Path:
    """Run one episode under the network's own fixed-time signal programmes (no controller), here."""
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
