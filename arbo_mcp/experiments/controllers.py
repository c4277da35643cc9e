"""Reference points that are a fixed controller rather than a trained reward, measured as the suite row
measures them (benchmarks/suite_row.py):

    python -m arbo_mcp.experiments.controllers fixed_time --task traffic-cologne1 --profile standard --seed 0
    python -m arbo_mcp.experiments.controllers do_nothing --task grid_case14 --profile standard --seed 0

prints one result as JSON (a `CandidateRecord`, as `arbo evaluate --json` prints, its file the point's
name) that the runner keeps signed in the experiment's baselines/. No candidate code runs.

- `fixed_time`: a traffic network's own fixed-time signal programmes, played over the training episodes
  of a run with that seed (the same SUMO seeds, so the same demand draws: `training_episode_seed`),
  one episode per training episode of the profile. A traffic task is scored on its training episodes,
  its score the best one, so this point's score is the best of these episodes; the curve holds each.
- `do_nothing`: the power grid's do-nothing operator (action 0 at every step, the competition score's
  zero), played on the held-out windows the scorer plays (`seed_base + i`, one per `eval_episodes`);
  the same for every seed (nothing in it is drawn), kept per seed as every point is.
"""

from __future__ import annotations

import argparse
import sys
import time

import tasks
from arbo_mcp.workspace import CandidateRecord, Series

FIXED_TIME, DO_NOTHING = "fixed_time", "do_nothing"
CONTROLLERS = (FIXED_TIME, DO_NOTHING)


def controller_result(which: str, task_id: str, profile: str, seed: int) -> CandidateRecord:
    """The point `which` of the task at `profile` and `seed`; ValueError if the task has no such point."""
    started = time.monotonic()
    task = tasks.make(task_id)
    spec = task.spec
    budget = spec.profile(profile)
    key = spec.metric.key
    if which == FIXED_TIME and hasattr(task, "fixed_time_training_episodes") and budget.episodes:
        values = task.fixed_time_training_episodes(seed, budget.episodes)
        per_episode = budget.timesteps // budget.episodes
        timesteps = [per_episode * (k + 1) for k in range(len(values))]
    elif which == DO_NOTHING and hasattr(task, "do_nothing_score"):
        values = [task.do_nothing_score([spec.metric.seed_base + i for i in range(budget.eval_episodes)])]
        timesteps = [0]
    else:
        raise ValueError(f"{task_id} has no {which.replace('_', '-')} reference point")
    best = max(range(len(values)), key=values.__getitem__)  # the earliest of the best, as checkpoints
    summary = {"mean": sum(values) / len(values), "min": min(values), "max": max(values), "final": values[-1]}
    return CandidateRecord(
        file=which,
        score=float(values[best]),
        series={key: Series(timesteps=timesteps, values=[float(v) for v in values])},
        metrics={f"{key}_{name}": float(value) for name, value in summary.items()},
        code_sha=which,
        seconds=time.monotonic() - started,
        task=task_id,
        seed=seed,
        profile=profile,
        best_checkpoint=timesteps[best],
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arbo_mcp.experiments.controllers", description=__doc__.splitlines()[0]
    )
    parser.add_argument("which", choices=CONTROLLERS)
    parser.add_argument("--task", required=True)
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        record = controller_result(args.which, args.task, args.profile, args.seed)
    except (ValueError, KeyError, tasks.TaskError) as exc:
        print(f"{parser.prog}: {str(exc).strip(chr(39))}", file=sys.stderr)
        return 2
    sys.stdout.write(record.model_dump_json() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
