"""Scoring beside training: the scorer's CPU against training's, and what scoring beside costs in wall time.

Run:  .venv/bin/python benchmarks/scoring_share.py [--task reacher] [--profile standard]
          [--timesteps 20480] [--seed 0] [--repeats 1] [--pair beside,after | --pair gated,beside]

Two sides, each a fresh interpreter pinned to a core of its own, run at the same time (the cores swap
on the next repeat, so a faster core favours neither), on the task's reference reward; of these:

  beside  oracle.evaluate(job): the scorer starts with the learner and scores each checkpoint (or
          training-episode record) as it is saved, on the candidate's CPU, while training goes on.
  after   the protocol before it: the same learner to the end (oracle.training.train), then the same
          scorer fed every artefact in the order the learner reported them (training before scoring).
  gated   beside, with a gate that never stops (what `--prune` costs a candidate it does not stop): the
          learner waits at each checkpoint until the scorer has scored it.

What is measured, per side:
  wall          evaluate()'s wall seconds (beside) / training's plus scoring's (after).
  train CPU     user + system CPU of the learner and its reward worker (os.wait4 on the learner, plus
                the sandboxed worker's CPU read from /proc before it is killed: CandidateResult.cpu_seconds
                minus score_cpu_seconds).
  score CPU     the scorer process's CPU (os.wait4): CandidateResult.score_cpu_seconds.
  share         score CPU / train CPU; target below 5%.
  at profile    the share with training scaled to the profile's whole budget: scoring costs checkpoints x
                held-out episodes whatever the timesteps, training grows with them, so a short run
                overstates the share; this scales the measured train CPU per timestep to the profile's
                timesteps (stated, not measured).
The scores of both sides agree where training reproduces (Reacher: checked); the script says when not.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_SHARE = 0.05
SIDES = ("beside", "after", "gated")


def run_side(side: str, task_id: str, profile: str, timesteps: int | None, seed: int, cpu: int) -> dict:
    import oracle
    import tasks

    os.sched_setaffinity(0, {cpu})
    task = tasks.make(task_id)
    code = tasks.reference_reward_file(task).read_text()
    job = oracle.CandidateJob(
        task_id=task_id,
        code=code,
        file="reference_reward.py",
        seed=seed,
        profile=profile,
        timesteps=timesteps,
        cpu=cpu,
    )
    started = time.monotonic()
    if side == "after":
        result = _after(task, job)
    else:
        result = oracle.evaluate(job, gate=_GoOn() if side == "gated" else None)
    wall = time.monotonic() - started
    if not result.ok:
        return {"error": f"{result.error.kind}: {result.error.message}\n{result.error.traceback}"}
    return {
        "wall": wall,
        "train_cpu": result.cpu_seconds - result.score_cpu_seconds,
        "score_cpu": result.score_cpu_seconds,
        "timesteps": result.timesteps,
        "curve": result.series[task.spec.metric.key].values,
    }


class _GoOn:
    def decide(self, point):
        from oracle.gates import Decision
        from oracle.stopping import Verdict

        return Decision(Verdict.go_on(), "halving")


def _after(task, job):
    from oracle.scoring import ScorerSession, score
    from oracle.training import train

    reported = []
    with tempfile.TemporaryDirectory(prefix="arbo-bench-score-") as folder:
        workdir = Path(folder)
        training = train(task, job, workdir, on_artefact=reported.append)
        over = time.monotonic()
        scorer = ScorerSession(task, job, workdir)
        for event in reported:
            scorer.request(event)
        return score(task, training, job, scorer.finish(over))


def spawn(side: str, args: argparse.Namespace, cpu: int) -> subprocess.Popen:
    from oracle.children import child_env

    command = [sys.executable, __file__, "--side", side, "--cpu", str(cpu), "--task", args.task]
    command += ["--profile", args.profile, "--seed", str(args.seed)]
    command += ["--timesteps", str(args.timesteps)] if args.timesteps else []
    return subprocess.Popen(
        command, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def collect(side: str, proc: subprocess.Popen) -> dict:
    out, err = proc.communicate()
    lines = out.strip().splitlines()
    outcome = json.loads(lines[-1]) if proc.returncode == 0 and lines else {"error": err[-3000:]}
    if "error" in outcome:
        sys.exit(f"the {side} side failed:\n{outcome['error']}")
    return outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reacher")
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--timesteps", type=int, default=20_480, help="0: the profile's own budget")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--pair", default="beside,after", help="the two sides, of beside, after and gated")
    parser.add_argument("--side", choices=SIDES, help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.timesteps = args.timesteps or None
    if args.side:
        print(json.dumps(run_side(args.side, args.task, args.profile, args.timesteps, args.seed, args.cpu)))
        return
    import tasks

    budget = tasks.make(args.task).spec.profile(args.profile)
    cores = sorted(os.sched_getaffinity(0))
    print(
        f"{args.task}, profile {args.profile!r} at {args.timesteps or budget.timesteps:,} timesteps "
        f"({budget.checkpoints} checkpoints x {budget.eval_episodes} held-out episodes), seed {args.seed}, "
        f"load {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    first, second = args.pair.split(",")
    if {first, second} - set(SIDES) or first == second:
        sys.exit(f"--pair: two of {', '.join(SIDES)}, e.g. beside,after")
    runs: dict[str, list[dict]] = {first: [], second: []}
    for repeat in range(args.repeats):
        a, b = (cores[0], cores[-1]) if repeat % 2 == 0 else (cores[-1], cores[0])
        procs = {first: spawn(first, args, a), second: spawn(second, args, b)}
        for side, proc in procs.items():
            runs[side].append(collect(side, proc))
        if runs[first][-1]["curve"] != runs[second][-1]["curve"]:
            # Reacher reproduces bit for bit; traffic's DQN training does not beyond its first episodes
            # (two runs of the same seed differ on main too), so there it is said, not fatal.
            print(
                f"  note: the sides' curves differ (training not reproducible here): {runs[first][-1]['curve']} "
                f"against {runs[second][-1]['curve']}"
            )
    print(f"\n{'side':8}{'wall s':>9}{'train CPU s':>13}{'score CPU s':>13}{'share':>8}{'at profile':>12}")
    for side, done in runs.items():
        wall = statistics.median(r["wall"] for r in done)
        train = statistics.median(r["train_cpu"] for r in done)
        scoring = statistics.median(r["score_cpu"] for r in done)
        full = train / done[0]["timesteps"] * budget.timesteps
        print(f"{side:8}{wall:9.1f}{train:13.1f}{scoring:13.1f}{scoring / train:8.1%}{scoring / full:12.1%}")
    ratio = statistics.median(x["wall"] / y["wall"] for x, y in zip(runs[first], runs[second], strict=True))
    ours = runs[first]
    share = statistics.median(
        r["score_cpu"] / (r["train_cpu"] / r["timesteps"] * budget.timesteps) for r in ours
    )
    print(f"\nwall {first} / {second}: {ratio:.3f} (below 1: {first} finishes sooner)")
    print(
        f"{first}: scoring CPU share at the profile's {budget.timesteps:,} timesteps: {share:.1%}, target "
        f"below {TARGET_SHARE:.0%}: {'PASS' if share < TARGET_SHARE else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
