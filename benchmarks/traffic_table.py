"""The traffic table of docs/tasks-traffic.md: a traffic task's reference reward trained on one profile, against the
network's own fixed-time signal programmes over the same number of episodes.

Run:  nice -n 10 .venv/bin/python benchmarks/traffic_table.py --task traffic-cologne1 [--profile standard]
                                                                [--seed 0]

One training at a time (the machine is shared). The fixed-time controller runs the same number of
episodes with the same SUMO seeds as the training episodes, and its score is likewise the best
episode's, so both columns are "-(lowest average delay over the episodes)". Prints a Markdown row.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import oracle
import tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="traffic-cologne1")
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    task = tasks.make(args.task)
    if not hasattr(task, "fixed_time_score"):
        parser.error(f"{args.task} is not a traffic task; choose one of the traffic-* tasks")
    from tasks.traffic.simulation import fixed_time_tripinfo, training_episode_seed

    budget = task.spec.profile(args.profile)
    code = tasks.reference_reward_file(task).read_text()
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
    ) as bar:
        fixed = bar.add_task("fixed-time episodes", total=budget.episodes)
        values = []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(budget.episodes):
                sumo_seed = training_episode_seed(args.seed, k)  # the same demand as training episode k
                record = fixed_time_tripinfo(task.network, sumo_seed, Path(tmp) / f"{k}.xml")
                values.append(task.episode_metric(record))
                bar.update(fixed, advance=1)
        job = bar.add_task("reference_reward.py", total=budget.timesteps)
        result = oracle.evaluate(
            oracle.CandidateJob(
                task_id=args.task, code=code, file="reference_reward.py", seed=args.seed, profile=args.profile
            ),
            progress=lambda _f, done, _t: bar.update(job, completed=done),
        )
    print(
        "| task | profile | reference score (best episode) | at episode | reference final episode | "
        "fixed-time score (best of as many episodes) | fixed-time mean | wall time per candidate |"
    )
    print("|---|---|---|---|---|---|---|---|")
    if result.error is not None:
        print(
            f"| {args.task} | {args.profile} | failed: {result.error.kind}: {result.error.message} | "
            f"| | {max(values):.1f} | {sum(values) / len(values):.1f} | {result.seconds / 60:.1f} min |"
        )
        return
    curve = result.series[task.spec.metric.key]
    per_episode = task.spec.profile(args.profile).timesteps // budget.episodes
    print(
        f"| {args.task} | {args.profile} ({budget.episodes} episodes) | **{result.score:.1f}** | "
        f"{result.best_checkpoint // per_episode} | {curve.values[-1]:.1f} | **{max(values):.1f}** | "
        f"{sum(values) / len(values):.1f} | {result.seconds / 60:.1f} min "
        f"({result.train_seconds / 60:.1f} training, {result.score_seconds:.0f} s scoring) |"
    )
    print("reference per episode:", ", ".join(f"{v:.1f}" for v in curve.values))


if __name__ == "__main__":
    main()
