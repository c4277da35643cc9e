"""The per-task table of the task pages (docs/tasks-*.md): a task's reference and sparse rewards trained on one profile.

Run:  .venv/bin/python benchmarks/task_table.py [--task reacher] [--profile standard] [--seed 0]
                                               [--workers 2] [--timesteps N] [--only sparse]

Both rewards train at once, one per core (`evaluate_batch`), as a round's candidates do; the wall
time per candidate is therefore the time under a full machine. Prints a Markdown table, then the CPU
time the candidates' processes used (learner, reward worker, scorer), which does not depend on what
else the machine runs: on an otherwise idle core it is the wall time.
"""

from __future__ import annotations

import argparse
import resource
import sys
import threading

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import oracle
import tasks
from oracle.executors import LocalExecutor, evaluate_batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reacher")
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--timesteps", type=int, help="Override the profile's training timesteps.")
    parser.add_argument(
        "--only",
        choices=["reference", "sparse"],
        help="Train one of the two rewards (a core for something else).",
    )
    args = parser.parse_args()

    task = tasks.make(args.task)
    files = {"reference": tasks.reference_reward_file(task), "sparse": tasks.sparse_reward_file(task)}
    candidates = [
        (f"{label}_reward.py", path.read_text())
        for label, path in files.items()
        if path is not None and args.only in (None, label)
    ]
    total = args.timesteps or task.spec.profile(args.profile).timesteps
    lock = threading.Lock()
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=True,
    ) as bar:
        jobs = {file: bar.add_task(file, total=total) for file, _ in candidates}

        def progress(file: str, done: int, _total: int) -> None:
            with lock:
                bar.update(jobs[file], completed=done)

        jobs = [
            oracle.CandidateJob(
                task_id=args.task,
                code=code,
                file=file,
                seed=args.seed,
                profile=args.profile,
                timesteps=args.timesteps,
            )
            for file, code in candidates
        ]
        results = evaluate_batch(jobs, progress=progress, executor=LocalExecutor(args.workers))
    key = task.spec.metric.key
    print(f"| reward | {key} (best checkpoint) | at timestep | {key} final | wall time per candidate |")
    print("|---|---|---|---|---|")
    for result in results:
        if result.error is not None:
            print(f"| {result.file} | failed: {result.error.kind} | | | {result.seconds / 60:.1f} min |")
            continue
        print(
            f"| `{result.file}` | {result.score:.2f} | {result.best_checkpoint:,} | "
            f"{result.metrics[f'{key}_final']:.2f} | {result.seconds / 60:.1f} min "
            f"({result.train_seconds / 60:.1f} training, {result.score_seconds:.0f} s scoring) |"
        )
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (used.ru_utime + used.ru_stime) / len(candidates)
    print(f"\nCPU time per candidate: {cpu / 60:.1f} min ({cpu:.0f} s)")
    print(
        f"\n{args.task}, profile {args.profile} ({total:,} timesteps), seed {args.seed}, "
        f"{args.workers} candidates at once",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
