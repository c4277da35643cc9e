"""What a process per traffic episode costs: episode wall time in this process against in a forked one.

Run:  taskset -c 0 .venv/bin/python benchmarks/traffic_episodes.py [--task traffic-cologne1] [--episodes 6]

Two sides in this one process, one episode at a time, interleaved (in-process, episode process, ...),
the same SUMO seeds and the same random actions on both:

  in-process       what the traffic env did before: `LiveEpisode` (libsumo) started, stepped and closed
                   in this process, episode after episode (a libsumo restart; its results depend on the
                   memory earlier simulations left, which is why it went).
  episode process  what it does now: `NetworkEnv`, each episode in a process forked from the clean host,
                   observations and states sent back each control step.

What is measured, per episode, from reset to the step that ends it: wall seconds, the ratio of the
medians (episode process over in-process; 1.0 is free) and the median of the per-episode ratios (the two
sides of a pair play the same seed and actions). A fixed-time episode (the network's own programmes, no
steps) is timed the same way, and the first one of each side apart: it pays libsumo's import on one side,
the host's start (its interpreter and imports, once per process that runs traffic episodes) on the other.
With --train, a DQN of the task's configuration (zero rewards, no reward worker) learns 3 episodes per
side, the baseline with the old env (`InProcessEnv`, below), timed from the model's build to its end.
CPU seconds per side (of the episodes, not the trainings): this process's, plus on the episode side the episode processes' (reaped by the
host, which is reaped at the end; the host's own CPU left out: its start, imports and forks). Wall time on a loaded machine also
pays for each wake-up of the other process (a control step is one round trip), CPU time does not.
Pin it to one core (taskset) so both sides share one, as a learner does.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import tasks


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


class Side:
    """One side's wall seconds per episode (controlled, fixed-time) and this process's CPU seconds."""

    def __init__(self) -> None:
        self.controlled: list[float] = []
        self.fixed: list[float] = []
        self.cpu = 0.0

    def time(self, into: list[float], fn, *args) -> None:
        wall, cpu = time.perf_counter(), _cpu()
        fn(*args)
        into.append(time.perf_counter() - wall)
        self.cpu += _cpu() - cpu


def _in_process(network, seed: int, tripinfo: Path, actions: np.ndarray) -> None:
    from tasks.traffic.live import LiveEpisode

    episode = LiveEpisode(network, seed, tripinfo)
    episode.observe(np.zeros(len(episode.intersections), dtype=np.int64))
    done, k = False, 0
    while not done:
        _, _, done = episode.step(actions[k])
        k += 1


def _episode_process(world, seed: int, actions: np.ndarray) -> None:
    world._seed, world._episode = 0, seed  # training episode `seed` of seed 0 has SUMO seed `seed`
    world.reset()
    done, k = False, 0
    while not done:
        *_, done, _ = world.step(actions[k])
        k += 1


class InProcessEnv:
    """The baseline learner env: NetworkEnv as it was, each episode's LiveEpisode in this process."""

    def __init__(self, network, folder: Path):
        self.network, self.folder = network, folder
        self._seed, self._episode, self._live = 0, 0, None

    def reset(self, *, seed: int | None = None):
        from tasks.traffic.live import LiveEpisode
        from tasks.traffic.simulation import training_episode_seed

        if seed is not None:
            self._seed, self._episode = int(seed), 0
        self.close()
        self.tripinfo = self.folder / f"in-process-{self._episode}.xml"
        self._live = LiveEpisode(
            self.network, training_episode_seed(self._seed, self._episode), self.tripinfo
        )
        self._episode += 1
        obs, _ = self._live.observe(np.zeros(len(self._live.intersections), dtype=np.int64))
        return obs, {}

    def step(self, action):
        from tasks.state import EPISODE_KEY, STATE_KEY

        obs, states, done = self._live.step(action)
        info = {STATE_KEY: states}
        if done:
            self._live = None
            info[EPISODE_KEY] = str(self.tripinfo)
        return obs, 0.0, False, done, info

    def close(self) -> None:
        if self._live is not None:
            self._live.close()
            self._live = None


def _train(task, network, folder: Path, in_process: bool, episodes: int) -> float:
    """Wall seconds of a DQN training of `episodes` episodes (the task's configuration, zero rewards)."""
    from oracle.algorithms import build_model
    from tasks.traffic.vec import IntersectionVecEnv

    venv = IntersectionVecEnv(task.network, folder)
    if in_process:
        venv.env.close()
        venv.env = InProcessEnv(network, folder)
    n = network.dims[0]
    steps = (network.end - network.begin) // 10
    start = time.perf_counter()
    model, env = build_model(task.spec.training, venv, seed=0)
    model.learn(total_timesteps=episodes * steps * n)
    seconds = time.perf_counter() - start
    env.close()
    return seconds


def _host_own_cpu(pid: int) -> float:
    """The host's own user + system CPU (not its children's), from /proc."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    utime, stime = stat[stat.rindex(")") + 2 :].split()[11:13]
    return (int(utime) + int(stime)) / os.sysconf("SC_CLK_TCK")


def _row(label: str, a: list[float], b: list[float]) -> str:
    paired = statistics.median(y / x for x, y in zip(a, b, strict=True))
    return (
        f"| {label} | {statistics.median(a):.3f} ({min(a):.3f}-{max(a):.3f}) | "
        f"{statistics.median(b):.3f} ({min(b):.3f}-{max(b):.3f}) | "
        f"{statistics.median(b) / statistics.median(a):.3f} | {paired:.3f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="traffic-cologne1")
    parser.add_argument("--episodes", type=int, default=6, help="episodes per side")
    parser.add_argument(
        "--train",
        type=int,
        default=0,
        metavar="ROUNDS",
        help="also time ROUNDS DQN trainings of 3 episodes per side, interleaved (the learner's loop)",
    )
    args = parser.parse_args()
    task = tasks.make(args.task)
    network = task.network
    from tasks.traffic import episodes, live, simulation

    steps = (network.end - network.begin) // 10
    rng = np.random.default_rng(1)
    n, _, _, phases = network.dims
    here, there = Side(), Side()
    first: dict[str, list[float]] = {"here": [], "there": []}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        resolved = simulation._request(network, 0, folder / "x.xml", True).network
        # The first fixed-time episode of each side pays its start: libsumo's import here, the host's
        # start (its interpreter and imports) there. Timed apart, and in neither side's CPU.
        Side().time(first["here"], live.run_fixed_time, resolved, 10**6, folder / "first-a.xml")
        Side().time(first["there"], simulation.fixed_time_tripinfo, network, 10**6, folder / "first-b.xml")
        # A fresh host for the timed episodes, ready before the first: the episode processes' CPU is then
        # its children's, all of them timed, and its own (start, imports, forks) is left out below.
        episodes.close_host()
        children_before = _children_cpu()
        host = episodes.host()
        host.wait_ready()
        world = simulation.NetworkEnv(network)
        for k in range(args.episodes):
            actions = rng.integers(0, phases, size=(steps, n))
            here.time(here.controlled, _in_process, resolved, k, folder / f"a{k}.xml", actions)
            there.time(there.controlled, _episode_process, world, k, actions)
            here.time(here.fixed, live.run_fixed_time, resolved, k, folder / f"c{k}.xml")
            there.time(there.fixed, simulation.fixed_time_tripinfo, network, k, folder / f"d{k}.xml")
        world.close()
        host_own = _host_own_cpu(host.proc.pid)
        episodes.close_host()  # the host reaps its episode processes and is reaped: their CPU is ours
        there.cpu += _children_cpu() - children_before - host_own
        trainings: dict[str, list[float]] = {"here": [], "there": []}
        if args.train:
            episodes.host().wait_ready()
        for r in range(args.train):
            for side in ("here", "there") if r % 2 == 0 else ("there", "here"):  # each goes first in turn
                trainings[side].append(_train(task, resolved, folder, side == "here", 3))
    print(f"{args.task}, {args.episodes} episodes per side, interleaved")
    print(
        "| episode (wall s) | in-process: median (min-max) | episode process: median (min-max) | "
        "ratio of medians | median of paired ratios |"
    )
    print("|---|---|---|---|---|")
    print(_row("under control (random phases)", here.controlled, there.controlled))
    print(_row("fixed-time programmes", here.fixed, there.fixed))
    a, b = first["here"][0], first["there"][0]
    print(
        f"| first fixed-time episode of the process (its start included) | {a:.3f} | {b:.3f} | {b / a:.3f} | |"
    )
    if args.train:
        print(_row("DQN training, 3 episodes (wall s)", trainings["here"], trainings["there"]))
    episodes_run = 2 * args.episodes
    print(
        f"CPU seconds per episode (controlled and fixed-time together): in-process {here.cpu / episodes_run:.3f}, "
        f"episode process {there.cpu / episodes_run:.3f} (this process's and the episode processes'), "
        f"ratio {there.cpu / here.cpu:.3f}"
    )


if __name__ == "__main__":
    main()
