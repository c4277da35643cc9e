"""Oracle overhead: training throughput of the oracle against plain SB3, side by side, a core each.

Run:  /work/team/bin/measure-slot -n 2 .venv/bin/python benchmarks/oracle_overhead.py
          [--task reacher --task pusher] [--timesteps N] [--repeats 3] [--profile standard] [--per-step]

Per task, each repeat runs two sides at once, each a fresh subprocess pinned to a core of its own, and
swaps the cores on the next repeat (so a faster core favours neither side):

  oracle  oracle.evaluate() with the task's reference reward: learner + sandboxed reward worker (one
          batch of states per rollout, at its end) + checkpoints + scorer.
  plain   SB3 PPO on the task's gymnasium env (Reacher-v5, Pusher-v5) with its native reward and the
          task's own configuration: the same hyper-parameters, DummyVecEnv of the task's n_envs (1 and
          16), VecNormalize (obs and reward, the same gamma), one torch thread, the same seed and
          episode length. No checkpoints, no scoring.
  --per-step adds a pair per repeat with the learner asking for rewards once per vectorised step (the
          oracle before rewards per rollout; run_learner, training only) against another plain run.

What is measured, per side:
  steps/s        (timesteps at the last rollout end - those at the first) / the wall seconds between
                 them (the oracle: its progress events, as they reach evaluate()'s caller; plain SB3: a
                 callback's _on_rollout_end). Start-up (imports, sandbox, first rollout) is outside the
                 window on both sides; the oracle's checkpoints during training are inside it.
  steps/CPU-s    the same timesteps over the CPU time (user + system) its processes used in that window
                 (the oracle: the side's process, the learner and the reward worker, read from /proc).
                 Other jobs on a shared machine inflate wall time, hardly CPU time.
  ratio          oracle / plain of the pair that ran at the same time; the median over repeats.
  reward wait    the learner's wall time waiting for the reward worker (CandidateResult.reward_seconds)
                 per environment step: the batch's trip to the sandbox and back, with the candidate's
                 own compute_reward calls in it.
  worker CPU     the reward worker's CPU time in the window per environment step: compute_reward, the
                 state dicts it builds, the checks of what it returns and its side of the protocol.
  compute_reward the reference reward's own cost per state, called in this process on states of the
                 real env (no sandbox, no protocol): the floor no design of the oracle can go under.
  scoring share  (from the oracle's last progress event to evaluate()'s return) / its training window:
                 the last update, the final checkpoint, the learner's exit and the scorer process.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_RATIO, TARGET_SHARE = 0.95, 0.10
PLAIN_ENVS = {"reacher": "Reacher-v5", "pusher": "Pusher-v5"}
"""The gymnasium env each task removes the reward from; the plain side trains on it as it is."""
OFF_POLICY = ("traffic-cologne1", "traffic-grid4x4", "traffic-tiny")
DEFAULT_TIMESTEPS = {"reacher": 20_480, "pusher": 40_960}
"""40 rollouts of Reacher's 512 steps; 20 of the wide layout's 16 x 128."""


def _cpu_seconds(root: int) -> tuple[float, float]:
    """User + system CPU seconds of `root` and every live process below it, and of those of them that
    run the reward worker."""
    tick = os.sysconf("SC_CLK_TCK")
    parents, times = {}, {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        parents[int(entry)] = int(fields[1])
        times[int(entry)] = (int(fields[11]) + int(fields[12])) / tick
    total = worker = 0.0
    for pid, seconds in times.items():
        p = pid
        while p not in (0, 1, root) and p in parents:
            p = parents[p]
        if p != root:
            continue
        total += seconds
        try:
            if b"reward_worker.py" in Path(f"/proc/{pid}/cmdline").read_bytes():
                worker += seconds
        except OSError:
            pass
    return total, worker


def _stamp(stamps: list, done: int, total: int) -> tuple[float, float, float, int]:
    """(wall, CPU seconds of this process and its children, of the reward worker, timesteps) at a
    rollout's end. CPU is read at the first and the last only: reading /proc costs the learner's core."""
    wall = time.monotonic()
    cpu, worker = _cpu_seconds(os.getpid()) if not stamps or done >= total else (float("nan"),) * 2
    return wall, cpu, worker, done


def _window(stamps: list[tuple[float, float, float, int]]) -> dict:
    """Throughput over the first..last (wall, cpu, worker cpu, timesteps) stamp."""
    (w0, c0, r0, s0), (w1, c1, r1, s1) = stamps[0], stamps[-1]
    return {
        "fps": (s1 - s0) / (w1 - w0),
        "cpu_fps": (s1 - s0) / max(c1 - c0, 1e-9),
        "worker_cpu_us": 1e6 * (r1 - r0) / (s1 - s0),
        "train_s": w1 - w0,
    }


def run_oracle(task_id: str, profile: str, timesteps: int, seed: int, cpu: int) -> dict:
    import tasks
    from oracle import CandidateJob, evaluate

    os.sched_setaffinity(0, {cpu})
    task = tasks.make(task_id)
    code = tasks.reference_reward_file(task).read_text()
    stamps: list[tuple[float, float, float, int]] = []
    job = CandidateJob(
        task_id=task_id, code=code, file="reward.py", seed=seed, profile=profile, timesteps=timesteps, cpu=cpu
    )
    result = evaluate(
        job,
        progress=lambda _file, done, total: stamps.append(_stamp(stamps, done, total)),
    )
    returned = time.monotonic()
    if not result.ok:
        return {"error": f"{result.error.kind}: {result.error.message}\n{result.error.traceback}"}
    return {
        **_window(stamps),
        "after_s": returned - stamps[-1][0],
        "scorer_s": result.score_seconds,
        "reward_us": 1e6 * result.reward_seconds / result.timesteps,
        "isolation": result.isolation,
    }


def run_per_step(task_id: str, profile: str, timesteps: int, seed: int, cpu: int) -> dict:
    import tasks
    from oracle import SandboxLimits
    from oracle.messages import DoneEvent, LearnerJob, ProgressEvent
    from oracle.training import run_learner

    os.sched_setaffinity(0, {cpu})
    code = tasks.reference_reward_file(tasks.make(task_id)).read_text()
    stamps: list[tuple[float, float, float, int]] = []
    done: list[DoneEvent] = []

    def on_event(event) -> None:
        if isinstance(event, ProgressEvent):
            stamps.append(_stamp(stamps, event.timesteps, event.total))
        elif isinstance(event, DoneEvent):
            done.append(event)

    with tempfile.TemporaryDirectory(prefix="arbo-bench-") as workdir:
        job = LearnerJob(
            task=task_id,
            code=code,
            filename="reference_reward.py",
            seed=seed,
            profile=profile,
            timesteps=timesteps,
            workdir=workdir,
            limits=SandboxLimits(),
            cpu=cpu,
            reward_batch="step",
        )
        run_learner(job, Path(workdir) / "learner.log", on_event)
    if not done:
        return {"error": "the per-step learner failed"}
    return {**_window(stamps), "reward_us": 1e6 * done[0].reward_seconds / done[0].timesteps}


def run_plain(task_id: str, timesteps: int, seed: int, cpu: int) -> dict:
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv

    import tasks
    from oracle.algorithms import build_model

    os.sched_setaffinity(0, {cpu})
    task = tasks.make(task_id)
    training = task.spec.training
    episode_steps = importlib.import_module(f"tasks.{task_id}.env").EPISODE_STEPS
    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    set_random_seed(seed)
    env_id = PLAIN_ENVS[task_id]
    venv = DummyVecEnv([lambda: gym.make(env_id, max_episode_steps=episode_steps)] * training.n_envs)
    model, _ = build_model(training, venv, seed)
    stamps: list[tuple[float, float, float, int]] = []

    class Stamps(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            stamps.append((time.monotonic(), time.process_time(), 0.0, self.num_timesteps))

    model.learn(total_timesteps=timesteps, callback=Stamps(), progress_bar=False)
    return _window(stamps)


def reward_cost(task_id: str, states: int = 2000) -> float:
    """CPU microseconds per state of the reference reward, called here on states of the real env."""
    import numpy as np

    import tasks
    from tasks.state import STATE_KEY, unpack

    task = tasks.make(task_id)
    spec = task.spec
    namespace: dict = {}
    exec(compile(tasks.reference_reward_file(task).read_text(), "reference_reward.py", "exec"), namespace)
    env = task.make_env()
    env.reset(seed=0)
    rows: list = []
    while len(rows) < states:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        # One row per agent (a traffic network's intersections); read-only, as the worker hands them over.
        rows += [np.frombuffer(row.tobytes()) for row in np.atleast_2d(info[STATE_KEY])]
        if terminated or truncated:
            env.reset()
    env.close()
    unpacked = [unpack(spec.state, spec.action_shape, row) for row in rows[:states]]
    fn = namespace["compute_reward"]
    started = time.process_time()  # CPU time: other jobs on the machine do not count
    for state, action in unpacked:
        fn(state, action)
    return 1e6 * (time.process_time() - started) / states


def bench_off_policy(task_id: str, args: argparse.Namespace, cores: list[int]) -> dict:
    """An off-policy task (DQN learns from each reward as it acts): what share of a training step the
    per-step reward exchange takes, which bounds what deferring or a cheaper handshake could save."""
    import tasks

    spec = tasks.make(task_id).spec
    n_envs, per_episode = spec.training.n_envs, spec.training.record_every
    timesteps = args.timesteps or 3 * per_episode  # three episodes: a window of two
    cost = reward_cost(task_id)
    print(f"\n## {task_id}: DQN, {n_envs} agents (states per step), {timesteps} timesteps per run")
    runs: list[dict] = []
    for repeat in range(args.repeats):
        print(f"  [oracle x {len(cores)} {repeat + 1}/{args.repeats}, cores {cores}] ...", end="", flush=True)
        started = time.monotonic()
        procs = [spawn("oracle", args, task_id, timesteps, core) for core in cores]
        got = [collect("oracle", proc) for proc in procs]
        runs += got
        speeds = ", ".join(f"{r['fps']:.0f}" for r in got)
        print(f" {speeds} steps/s; {time.monotonic() - started:.0f} s")
    step_us = [1e6 * n_envs / r["fps"] for r in runs]
    wait_us = [r["reward_us"] * n_envs for r in runs]
    shares = [w / s for w, s in zip(wait_us, step_us, strict=True)]
    step_cpu = [1e6 * n_envs / r["cpu_fps"] for r in runs]
    worker_cpu = [r["worker_cpu_us"] * n_envs for r in runs]

    def row(label: str, values: list[float], spec: str) -> None:
        print(f"  {label:48}{''.join(f'{v:<10{spec}}' for v in values)}median {median(values):{spec}}")

    row("wall us per vectorised step (SUMO + DQN + reward)", step_us, ".0f")
    row("  of which waiting for the reward worker", wait_us, ".0f")
    row("  share", shares, ".2%")
    row("CPU us per vectorised step (all its processes)", step_cpu, ".0f")
    row("  of which the reward worker's", worker_cpu, ".0f")
    row("  share", [w / s for w, s in zip(worker_cpu, step_cpu, strict=True)], ".2%")
    protocol = median(worker_cpu) - n_envs * cost
    print(
        f"  compute_reward itself: {cost:.1f} CPU-us per state in-process, {n_envs * cost:.0f} us per step; the "
        f"worker's CPU around it: ~{protocol:.0f} us per step = {protocol / median(step_cpu):.2%} of a step's "
        "CPU (with the learner's few syscalls, the most a cheaper handshake could save)"
    )
    return {"share": median(shares), "protocol_share": protocol / median(step_cpu)}


def spawn(side: str, args: argparse.Namespace, task_id: str, timesteps: int, cpu: int) -> subprocess.Popen:
    from oracle.children import TRUSTED_ENV

    env = {**os.environ, **TRUSTED_ENV}  # what the oracle gives its learner, so every side gets it
    command = [sys.executable, __file__, "--side", side, "--task", task_id, "--timesteps", str(timesteps)]
    command += ["--seed", str(args.seed), "--profile", args.profile, "--cpu", str(cpu)]
    return subprocess.Popen(
        command, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def collect(side: str, proc: subprocess.Popen) -> dict:
    out, err = proc.communicate()
    lines = out.strip().splitlines()
    outcome = json.loads(lines[-1]) if proc.returncode == 0 and lines else {"error": err[-3000:]}
    if "error" in outcome:
        sys.exit(f"the {side} run failed:\n{outcome['error']}")
    return outcome


def pair(sides: tuple[str, str], cores: tuple[int, int], args, task_id: str, timesteps: int) -> dict:
    """Both sides at once, each on its core (one after the other if the machine has one CPU)."""
    if cores[0] == cores[1]:
        return {side: collect(side, spawn(side, args, task_id, timesteps, cores[0])) for side in sides}
    procs = {
        side: spawn(side, args, task_id, timesteps, core) for side, core in zip(sides, cores, strict=True)
    }
    return {side: collect(side, proc) for side, proc in procs.items()}


def median(values: list[float]) -> float:
    return statistics.median(values)


def bench_task(task_id: str, args: argparse.Namespace, cores: list[int]) -> dict:
    import tasks

    task = tasks.make(task_id)
    budget = task.spec.profile(args.profile)
    n_envs = task.spec.training.n_envs
    timesteps = args.timesteps or DEFAULT_TIMESTEPS[task_id]
    cost = reward_cost(task_id)
    print(
        f"\n## {task_id}: {n_envs} env{'s' * (n_envs > 1)}, {timesteps} timesteps per run, {args.repeats} "
        f"repeats; profile {args.profile!r} ({budget.checkpoints} checkpoints x {budget.eval_episodes} "
        "eval episodes)"
    )
    runs: dict[str, list[dict]] = {"oracle": [], "plain": [], "per-step": [], "plain'": []}
    pairs = [("oracle", "plain")] + ([("per-step", "plain")] if args.per_step else [])
    for repeat in range(args.repeats):
        # Swap the cores every repeat: a core that is faster, or busier, favours neither side.
        a, b = (cores[0], cores[-1]) if repeat % 2 == 0 else (cores[-1], cores[0])
        for sides in pairs:
            print(
                f"  [{' + '.join(sides)} {repeat + 1}/{args.repeats}, cores {a} + {b}] ...",
                end="",
                flush=True,
            )
            started = time.monotonic()
            got = pair(sides, (a, b), args, task_id, timesteps)
            runs[sides[0]].append(got[sides[0]])
            runs["plain" if sides[0] == "oracle" else "plain'"].append(got["plain"])
            ratio = got[sides[0]]["fps"] / got["plain"]["fps"]
            print(
                f" {sides[0]} {got[sides[0]]['fps']:.0f} vs plain {got['plain']['fps']:.0f} steps/s "
                f"({ratio:.3f}); {time.monotonic() - started:.0f} s"
            )

    def ratios(side: str, plain: str, key: str) -> list[float]:
        return [o[key] / p[key] for o, p in zip(runs[side], runs[plain], strict=True)]

    def row(label: str, values: list[float], spec: str) -> None:
        cells = "".join(f"{v:<11{spec}}" for v in values)
        print(f"  {label:34}{cells}{median(values):{spec}}")

    print(f"\n  {'':34}{''.join(f'repeat {k:<4}' for k in range(1, args.repeats + 1))}median")
    row("oracle steps/s", [r["fps"] for r in runs["oracle"]], ".0f")
    row("plain steps/s", [r["fps"] for r in runs["plain"]], ".0f")
    row("ratio oracle/plain (wall)", ratios("oracle", "plain", "fps"), ".3f")
    row("oracle steps/CPU-s", [r["cpu_fps"] for r in runs["oracle"]], ".0f")
    row("plain steps/CPU-s", [r["cpu_fps"] for r in runs["plain"]], ".0f")
    row("ratio oracle/plain (CPU)", ratios("oracle", "plain", "cpu_fps"), ".3f")
    row("reward wait, us per env step", [r["reward_us"] for r in runs["oracle"]], ".1f")
    row("reward worker CPU, us per env step", [r["worker_cpu_us"] for r in runs["oracle"]], ".1f")
    row("scoring share of training", [r["after_s"] / r["train_s"] for r in runs["oracle"]], ".1%")
    if args.per_step:
        row("per-step oracle steps/s", [r["fps"] for r in runs["per-step"]], ".0f")
        row("ratio per-step/plain (wall)", ratios("per-step", "plain'", "fps"), ".3f")
        row("ratio per-step/plain (CPU)", ratios("per-step", "plain'", "cpu_fps"), ".3f")
        row("per-step reward wait, us/env step", [r["reward_us"] for r in runs["per-step"]], ".1f")
        row("per-step worker CPU, us/env step", [r["worker_cpu_us"] for r in runs["per-step"]], ".1f")
    plain_us = 1e6 / median([r["cpu_fps"] for r in runs["plain"]])
    print(
        f"  compute_reward itself: {cost:.1f} us per state in-process = {cost / plain_us:.1%} of plain SB3's "
        f"{plain_us:.0f} CPU-us per env step (the candidate's cost, in the ratio above)"
    )
    wall, cpu = median(ratios("oracle", "plain", "fps")), median(ratios("oracle", "plain", "cpu_fps"))
    share = median([r["after_s"] / r["train_s"] for r in runs["oracle"]])
    for label, value, target, ok in [
        ("throughput ratio (wall)", f"{wall:.3f}", f">= {TARGET_RATIO:.2f}", wall >= TARGET_RATIO),
        ("throughput ratio (CPU)", f"{cpu:.3f}", f">= {TARGET_RATIO:.2f}", cpu >= TARGET_RATIO),
        ("scoring share of training", f"{share:.1%}", f"<= {TARGET_SHARE:.0%}", share <= TARGET_SHARE),
    ]:
        print(f"  {label:34}{value:>7}   target {target:9}{'PASS' if ok else 'FAIL'}")
    if timesteps < budget.timesteps:
        print(
            f"  note: scoring grows with checkpoints x episodes, not timesteps: at {timesteps} of the "
            f"profile's {budget.timesteps} its share is larger than at full budget."
        )
    return {"wall": wall, "cpu": cpu}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task",
        action="append",
        choices=[*sorted(PLAIN_ENVS), *OFF_POLICY],
        help="repeatable; default reacher and pusher. A traffic task measures the share of each step that "
        "the per-step reward exchange takes (DQN has no plain side here: its env has no native reward)",
    )
    parser.add_argument(
        "--timesteps", type=int, help="training steps per run (default: 40 rollouts of Reacher, 20 of pusher)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="pairs per task, cores swapped each time")
    parser.add_argument("--profile", default="standard", help="whose checkpoints and eval episodes to use")
    parser.add_argument("--per-step", action="store_true", help="also run the learner with rewards per step")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--side", choices=["oracle", "plain", "per-step"], help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.side is not None:
        (task_id,) = args.task
        if args.side == "oracle":
            outcome = run_oracle(task_id, args.profile, args.timesteps, args.seed, args.cpu)
        elif args.side == "per-step":
            outcome = run_per_step(task_id, args.profile, args.timesteps, args.seed, args.cpu)
        else:
            outcome = run_plain(task_id, args.timesteps, args.seed, args.cpu)
        print(json.dumps(outcome))
        return

    began = time.monotonic()
    cores = sorted(os.sched_getaffinity(0))
    print(
        f"Oracle vs plain SB3, seed {args.seed}; {len(cores)} CPUs allowed ({cores}): "
        + ("each pair runs at once, a core per side." if len(cores) > 1 else "one CPU: sides run in turn.")
    )
    print(f"load average at start: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    chosen = args.task or ["reacher", "pusher"]
    for task_id in chosen:
        if task_id in OFF_POLICY:
            bench_off_policy(task_id, args, cores)
    summary = {task_id: bench_task(task_id, args, cores) for task_id in chosen if task_id not in OFF_POLICY}
    if not summary:
        return
    print("\n| task | envs | oracle / plain SB3 (wall) | (CPU time) |")
    print("|---|---|---|---|")
    import tasks

    for task_id, ratio in summary.items():
        n_envs = tasks.make(task_id).spec.training.n_envs
        print(f"| {task_id} | {n_envs} | {ratio['wall']:.2f}x | {ratio['cpu']:.2f}x |")
    print(f"load average at end: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    print(f"benchmark took {time.monotonic() - began:.0f} s")


if __name__ == "__main__":
    main()
