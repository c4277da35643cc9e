"""The suite table over seeds: each task's reference reward against its second reference point, per seed.

Measure (appends one line per job to benchmarks/results/suite.jsonl):

    .venv/bin/python benchmarks/suite_row.py --task pusher --seeds 0-2 [--profile standard] [--workers 2]

Print the table from everything recorded (mean and range over the seeds of each task):

    .venv/bin/python benchmarks/suite_row.py --table

The second reference point is the task's sparse reward where it ships one (trained like the reference),
else, for a traffic task, the network's fixed-time signal programmes over as many episodes with the same
SUMO seeds, for the grid the do-nothing operator (the competition score's zero, played on the held-out
windows the scorer plays), else the untrained policy (the network PPO starts from with that seed). A row is done when the
reference's mean over at least three seeds beats the second point's mean. Every job (one reward or one baseline for one
seed) runs in a fresh child process pinned to one CPU, `--workers` at a time; each reports the CPU time
of its own process tree, which does not depend on what else the machine runs, beside its wall time and
the load average when it ended.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import resource
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "benchmarks" / "results" / "suite.jsonl"
SEEDS_FOR_DONE = 3
"""A row is judged on the mean over at least this many seeds."""


def second_point(task) -> str:
    import tasks

    if tasks.sparse_reward_file(task) is not None:
        return "sparse"
    if hasattr(task, "fixed_time_training_episodes"):
        return "fixed_time"
    if hasattr(task, "do_nothing_score"):
        return "do_nothing"
    return "untrained"


def run_job(task_id: str, which: str, seed: int, profile: str, cpu: int) -> dict:
    """One measurement in this process (the child): a reward trained through the oracle, or a baseline."""
    import oracle
    import tasks

    os.sched_setaffinity(0, {cpu})
    task = tasks.make(task_id)
    spec = task.spec
    started = time.monotonic()
    line: dict = {"task": task_id, "profile": profile, "seed": seed, "which": which}
    if which in ("reference", "sparse"):
        path = tasks.reference_reward_file(task) if which == "reference" else tasks.sparse_reward_file(task)
        job = oracle.CandidateJob(
            task_id=task_id, code=path.read_text(), file=path.name, seed=seed, profile=profile, cpu=cpu
        )
        result = oracle.evaluate(job)
        if result.error is not None:
            line["failure"] = f"{result.error.kind}: {result.error.message}"
        else:
            line |= {
                "score": result.score,
                "final": result.metrics[f"{spec.metric.key}_final"],
                "best_at": result.best_checkpoint,
            }
    elif which == "fixed_time":
        # The SUMO seeds of the training episodes of this seed; scored as training is: the best episode.
        values = task.fixed_time_training_episodes(seed, spec.profile(profile).episodes)
        from tasks.traffic.episodes import close_host

        close_host()  # reap the host of the episode processes, so that their CPU counts below
        line |= {"score": max(values), "mean_episode": statistics.fmean(values)}
    elif which == "do_nothing":
        # The windows are the scorer's held-out ones.
        episodes = spec.profile(profile).eval_episodes
        line["score"] = task.do_nothing_score([spec.metric.seed_base + i for i in range(episodes)])
    else:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from locomotion_table import untrained_score

        line["score"] = untrained_score(task_id, profile, seed)
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    line["cpu_seconds"] = own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
    line["wall_seconds"] = time.monotonic() - started
    return line


def measure(args: argparse.Namespace) -> None:
    import tasks

    task = tasks.make(args.task)
    task.spec.profile(args.profile)
    jobs = [(which, seed) for seed in args.seeds for which in ("reference", second_point(task))]
    cpus = sorted(os.sched_getaffinity(0))
    commit = subprocess.run(
        ["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()

    free: queue.SimpleQueue[int] = queue.SimpleQueue()
    for k in range(args.workers):
        free.put(cpus[k % len(cpus)])

    def child(index: int) -> dict:
        which, seed = jobs[index]
        cpu = free.get()  # a CPU no other job of this run holds
        command = [sys.executable, __file__, "--job", which, "--task", args.task, "--profile", args.profile]
        command += ["--seed", str(seed), "--cpu", str(cpu)]
        try:
            done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
        finally:
            free.put(cpu)
        if done.returncode != 0:
            return {"task": args.task, "seed": seed, "which": which, "failure": done.stderr.strip()[-2000:]}
        return json.loads(done.stdout.strip().splitlines()[-1])

    print(f"{args.task}: {len(jobs)} jobs ({', '.join(f'{w} s{s}' for w, s in jobs)}), {args.workers} at once",
          file=sys.stderr)  # fmt: skip
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with (
        ThreadPoolExecutor(max_workers=args.workers) as pool,
        Progress(
            TextColumn(f"{args.task} jobs"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
        ) as bar,
    ):
        progress = bar.add_task("jobs", total=len(jobs))
        for line in pool.map(child, range(len(jobs))):
            bar.advance(progress)
            line |= {
                "measured": datetime.now(UTC).isoformat(timespec="seconds"),
                "commit": commit,
                "load_average": round(os.getloadavg()[0], 1),
                "source": "benchmarks/suite_row.py",
            }
            args.record.parent.mkdir(parents=True, exist_ok=True)
            with args.record.open("a") as out:
                out.write(json.dumps(line) + "\n")
            shown = line.get("score", line.get("failure"))
            bar.console.print(f"  {line['which']} seed {line['seed']}: {shown} "
                              f"({line.get('cpu_seconds', 0) / 60:.1f} CPU-min, load {line['load_average']})")  # fmt: skip
    table(args)


def _spread(values: list[float], digits: int) -> str:
    mean = statistics.fmean(values)
    if len(values) == 1:
        return f"{mean:.{digits}f} (1 seed)"
    return f"{mean:.{digits}f} [{min(values):.{digits}f}, {max(values):.{digits}f}]"


def table(args: argparse.Namespace) -> None:
    """The suite table from every recorded line: the latest line per (task, seed, which) counts."""
    import tasks

    latest: dict[tuple[str, int, str], dict] = {}
    for text in args.record.read_text().splitlines() if args.record.exists() else []:
        line = json.loads(text)
        if line.get("profile", "standard") == args.profile:
            latest[(line["task"], line["seed"], line["which"])] = line
    print("| task | metric | reference reward: mean [range] | second reference point: mean [range] | seeds | "
          "CPU per candidate | done |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for task_id in tasks.registered():
        lines = [line for (t, _, _), line in latest.items() if t == task_id]
        if not lines:
            continue
        task = tasks.make(task_id)
        kind = second_point(task)
        digits = {"success_rate": 2, "negative_delay": 1}.get(task.spec.metric.kind, 3)
        by_seed = {}
        for line in lines:
            by_seed.setdefault(line["seed"], {})[line["which"]] = line
        both = {
            s: v
            for s, v in by_seed.items()
            if "score" in v.get("reference", {}) and "score" in v.get(kind, {})
        }
        if not both:
            continue
        seeds = sorted(both)
        reference = [both[s]["reference"]["score"] for s in seeds]
        second = [both[s][kind]["score"] for s in seeds]
        cpu = [
            both[s]["reference"]["cpu_seconds"] / 60 for s in seeds if "cpu_seconds" in both[s]["reference"]
        ]
        label = {
            "sparse": "sparse",
            "fixed_time": "fixed-time",
            "do_nothing": "do-nothing",
            "untrained": "untrained",
        }[kind]
        ahead = statistics.fmean(reference) > statistics.fmean(second)
        if len(seeds) >= SEEDS_FOR_DONE:
            done = "yes" if ahead else "no"
        else:
            done = f"pending: {len(seeds)} of {SEEDS_FOR_DONE} seeds ({'ahead' if ahead else 'behind'} on the mean)"
        print(
            f"| `{task_id}` | {task.spec.metric.key} | **{_spread(reference, digits)}** | {label} "
            f"{_spread(second, digits)} | {', '.join(map(str, seeds))} | "
            f"{f'{statistics.fmean(cpu):.1f} min' if cpu else 'n/a'} | {done} |"
        )


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.strip().partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    return seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task")
    parser.add_argument("--seeds", type=parse_seeds, default=[0, 1, 2], help="e.g. 1,2 or 0-2")
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--workers", type=int, default=2, help="Jobs at once, one CPU each.")
    parser.add_argument("--record", type=Path, default=RECORD, help="The JSON-lines file of measurements.")
    parser.add_argument("--table", action="store_true", help="Only print the table from the record.")
    parser.add_argument("--job", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.job:
        print(json.dumps(run_job(args.task, args.job, args.seed, args.profile, args.cpu)))
    elif args.table:
        table(args)
    elif args.task:
        measure(args)
    else:
        parser.error("give --task TASK (to measure) or --table (to print what is recorded)")


if __name__ == "__main__":
    main()
