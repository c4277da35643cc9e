"""The suite row of grid_case14: the reference reward trained on one profile against do-nothing and the
untrained policy, scored by the L2RPN 2020 score on the held-out windows.

Run:  .venv/bin/python benchmarks/grid_table.py [--profile standard] [--seed 0] [--timesteps N]

The reference trains through the oracle (learner, sandboxed reward worker, clean scorer), alone. Do-nothing
is action 0 on every step (score 0 by construction: it is the 0-point anchor); the untrained policy is
the network PPO starts from with the same seed (benchmarks/locomotion_table.py builds it). The best
checkpoint is kept and replayed per window, to show where its score comes from. Prints the CPU time of
the candidate's processes, which does not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import oracle
import tasks

sys.path.insert(0, str(Path(__file__).parent))
from locomotion_table import untrained_score

TASK = "grid_case14"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, help="Override the profile's training timesteps.")
    parser.add_argument("--reward", type=Path, help="Train this reward file instead of the reference.")
    args = parser.parse_args()

    import torch

    from oracle.scorer import load_policy

    task = tasks.make(TASK)
    spec = task.spec
    budget = spec.profile(args.profile)
    seeds = [spec.metric.seed_base + i for i in range(budget.eval_episodes)]
    started = time.monotonic()
    do_nothing = task.evaluate_policy(lambda obs: np.zeros(len(obs), dtype=np.int64), seeds)
    untrained = untrained_score(TASK, args.profile, args.seed)
    print(
        f"do-nothing {do_nothing:.2f}, untrained {untrained:.2f} ({time.monotonic() - started:.0f} s)",
        file=sys.stderr,
    )

    reward = args.reward or tasks.reference_reward_file(task)
    total = args.timesteps or budget.timesteps
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with (
        tempfile.TemporaryDirectory() as tmp,
        Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            transient=True,
        ) as bar,
    ):
        job = bar.add_task(reward.name, total=total)
        kept = Path(tmp) / "best.pt"
        job = oracle.CandidateJob(
            task_id=TASK,
            code=reward.read_text(),
            file=reward.name,
            seed=args.seed,
            profile=args.profile,
            timesteps=args.timesteps,
            keep_policy=str(kept),
        )
        result = oracle.evaluate(
            job,
            progress=lambda _f, done, _t: bar.update(job, completed=done),
        )
        if result.error is not None:
            print(
                f"{reward.name} failed: {result.error.kind}: {result.error.message}\n{result.error.traceback}"
            )
            sys.exit(1)
        checkpoint = torch.load(kept, weights_only=True)
        per_window = task.scenario_scores(load_policy(task, checkpoint), seeds)
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = used.ru_utime + used.ru_stime - before.ru_utime - before.ru_stime

    key = spec.metric.key
    curve = result.series[key]
    print(
        "checkpoint curve:",
        ", ".join(f"{t:,}: {v:.2f}" for t, v in zip(curve.timesteps, curve.values, strict=True)),
    )
    print("best checkpoint per window:", ", ".join(f"{name} {s:.1f}" for name, s in per_window))
    print(
        f"| reward | {key} (best checkpoint) | at timestep | final | do-nothing | untrained | time per candidate |"
    )
    print("|---|---|---|---|---|---|---|")
    print(
        f"| `{reward.name}` | {result.score:.2f} | {result.best_checkpoint:,} | {result.metrics[f'{key}_final']:.2f} "
        f"| {do_nothing:.2f} | {untrained:.2f} | {result.seconds / 60:.1f} min wall ({result.train_seconds / 60:.1f} "
        f"training, {result.score_seconds:.0f} s scoring), {cpu / 60:.1f} min CPU |"
    )
    print(f"\n{TASK}, profile {args.profile} ({total:,} timesteps), seed {args.seed}", file=sys.stderr)


if __name__ == "__main__":
    main()
