"""The locomotion rows of docs/tasks-locomotion.md: the reference reward trained on one profile against the untrained policy.

Run:  .venv/bin/python benchmarks/locomotion_table.py --task ant_flat [--profile standard] [--seed 0]

The reference reward trains through the oracle (learner, sandboxed reward worker, clean scorer), one
candidate at a time. The untrained policy is the network PPO starts from with the same seed (its
observation normalisation at its initial statistics), scored by the same metric on the same held-out
episodes. Prints the metric at every checkpoint and a Markdown row.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import oracle
import tasks
from oracle.untrained import untrained_score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    task = tasks.make(args.task)
    key = task.spec.metric.key
    total = task.spec.profile(args.profile).timesteps
    started = time.monotonic()
    untrained = untrained_score(args.task, args.profile, args.seed)
    print(f"untrained policy: {key} {untrained:.3f} ({time.monotonic() - started:.0f} s)", file=sys.stderr)

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    ) as bar:
        job = bar.add_task("reference_reward.py", total=total)
        job = oracle.CandidateJob(
            task_id=args.task,
            code=tasks.reference_reward_file(task).read_text(),
            file="reference_reward.py",
            seed=args.seed,
            profile=args.profile,
        )
        result = oracle.evaluate(
            job,
            progress=lambda _file, done, _total: bar.update(job, completed=done),
        )
    if result.error is not None:
        print(f"reference reward failed: {result.error.kind}: {result.error.message}", file=sys.stderr)
        sys.exit(1)
    curve = result.series[key]
    print(f"{key} per checkpoint:", file=sys.stderr)
    for t, v in zip(curve.timesteps, curve.values, strict=True):
        print(f"  {t:>9,}  {v:+.3f}", file=sys.stderr)
    terms = {name: s.values[-1] for name, s in result.series.items() if name.startswith("rew_")}
    print(
        "reward terms, last rollout: " + ", ".join(f"{k} {v:+.3f}" for k, v in terms.items()), file=sys.stderr
    )
    print(f"| task | reference {key} (best checkpoint) | at timestep | final | untrained | wall time |")
    print("|---|---|---|---|---|---|")
    print(
        f"| `{args.task}` | **{result.score:.3f}** | {result.best_checkpoint:,} | "
        f"{np.float64(result.metrics[f'{key}_final']):.3f} | **{untrained:.3f}** | "
        f"{result.seconds / 60:.1f} min ({result.train_seconds / 60:.1f} training, "
        f"{result.score_seconds:.0f} s scoring) |"
    )
    print(f"\n{args.task}, profile {args.profile} ({total:,} timesteps), seed {args.seed}", file=sys.stderr)


if __name__ == "__main__":
    main()
