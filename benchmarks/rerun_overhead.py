"""Rerun's cost to the oracle on Reacher: training throughput with the recording on against off.

Run:  .venv/bin/python benchmarks/rerun_overhead.py [--timesteps 20000] [--repeats 2] [--profile standard]

Two sides, each a fresh subprocess calling oracle.evaluate() on tasks/reacher/reference_reward.py with
the same seed, one at a time, interleaved (on, off, on, off, ...):

  on   with a RecordingSpec: the learner buffers every rollout's term means, sends them as columns
       (every 2 s and at each checkpoint) and writes a segment file per checkpoint; the scorer logs
       the metric and one held-out rollout of the best checkpoint.
  off  no recording: exactly the oracle as it runs with --no-rerun.

What is measured:
  throughput     (timesteps at the last rollout end - those at the first) / the seconds between them,
                 from the progress events as they reach evaluate()'s caller (as oracle_overhead.py).
                 The window holds the checkpoints, so it holds the learner's segment writes.
  CPU seconds    user + system time of the candidate's processes (learner, reward worker, scorer:
                 RUSAGE_CHILDREN after evaluate() returns), per 1,000 timesteps. Less sensitive than
                 wall time to other jobs on a shared machine; it includes the scorer's rollout.
  scorer seconds CandidateResult.score_seconds: on the `on` side it includes the rollout episode.
  segment bytes  what the candidate's processes wrote for the host to fold.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import _sides  # benchmarks/_sides.py: this script's folder is first on sys.path

ROOT = Path(__file__).resolve().parent.parent
TARGET_RATIO = 0.95


def run_side(side: str, profile: str, timesteps: int, seed: int) -> dict:
    import tasks
    from oracle import CandidateJob, evaluate
    from oracle.recording import RecordingSpec

    task = tasks.make("reacher")
    code = tasks.reference_reward_file(task).read_text()
    with tempfile.TemporaryDirectory(prefix="arbo-bench-rerun-") as scratch:
        spec = RecordingSpec("bench", scratch, "candidates/1/reward1.py") if side == "on" else None
        stamps: list[tuple[float, int]] = []
        job = CandidateJob(
            task_id="reacher",
            code=code,
            file="reward.py",
            seed=seed,
            profile=profile,
            timesteps=timesteps,
            recording=spec,
        )
        result = evaluate(
            job,
            progress=lambda _file, done, _total: stamps.append((time.monotonic(), done)),
        )
        written = sum(f.stat().st_size for f in Path(scratch).glob("*.rrd"))
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    if not result.ok:
        return {"error": f"{result.error.kind}: {result.error.message}\n{result.error.traceback}"}
    (t0, s0), (t1, s1) = stamps[0], stamps[-1]
    return {
        "fps": (s1 - s0) / (t1 - t0),
        "train_s": t1 - t0,
        "scorer_s": result.score_seconds,
        "bytes": written,
        "cpu_per_k": (usage.ru_utime + usage.ru_stime) / result.timesteps * 1000,
        "score": result.score,
    }


def spawn(side: str, args: argparse.Namespace, env: dict[str, str]) -> dict:
    return _sides.spawn(__file__, side, args, env, ROOT)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="training steps per run")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each side, interleaved")
    parser.add_argument("--profile", default="standard", help="whose checkpoints and eval episodes to use")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--side", choices=["on", "off"], help=argparse.SUPPRESS)  # one run, in a child
    args = parser.parse_args()
    if args.side is not None:
        print(json.dumps(run_side(args.side, args.profile, args.timesteps, args.seed)))
        return

    from oracle.children import TRUSTED_ENV

    began = time.monotonic()
    env = {**os.environ, **TRUSTED_ENV}
    runs: dict[str, list[dict]] = {"on": [], "off": []}
    print(
        f"Reacher, reference reward, {args.timesteps} timesteps per run, profile {args.profile!r}, "
        f"{args.repeats} repeats per side, seed {args.seed}; runs one at a time, interleaved "
        f"({os.cpu_count()} cores, shared: compare ratios)."
    )
    for repeat in range(1, args.repeats + 1):
        for side in ("on", "off"):
            print(f"  [rerun {side:3} {repeat}/{args.repeats}] running ...", end="", flush=True)
            run = spawn(side, args, env)
            runs[side].append(run)
            print(
                f" {run['fps']:5.0f} steps/s over {run['train_s']:.1f} s, scorer {run['scorer_s']:.1f} s, "
                f"score {run['score']:.2f}, segments {run['bytes'] / 1024:.0f} KiB, "
                f"CPU {run['cpu_per_k']:.3f} s per 1k steps"
            )
    fps = {side: [r["fps"] for r in runs[side]] for side in runs}
    ratio = statistics.median(fps["on"]) / statistics.median(fps["off"])
    scorer = statistics.median(r["scorer_s"] for r in runs["on"]) - statistics.median(
        r["scorer_s"] for r in runs["off"]
    )
    print(f"\n{'':24}{''.join(f'repeat {k:<5}' for k in range(1, args.repeats + 1))}median")
    for side in ("on", "off"):
        cells = "".join(f"{v:<12.0f}" for v in fps[side])
        print(f"{'rerun ' + side + ' steps/s':24}{cells}{statistics.median(fps[side]):.0f}")
    cpu = {side: statistics.median(r["cpu_per_k"] for r in runs[side]) for side in runs}
    print(
        f"{'CPU s per 1k steps':24}on {cpu['on']:.3f}, off {cpu['off']:.3f}: ratio off/on {cpu['off'] / cpu['on']:.3f}"
    )
    same = [a["score"] == b["score"] for a, b in zip(runs["on"], runs["off"], strict=True)]
    print(f"\nscores equal on both sides: {all(same)} (the recording must not change the training)")
    print(f"scorer time added by the rollout (median): {scorer:+.2f} s")
    verdict = "PASS" if ratio >= TARGET_RATIO else "FAIL"
    print(f"throughput ratio on/off        {ratio:.3f}   target >= {TARGET_RATIO:.2f}  {verdict}")
    print(f"benchmark took {time.monotonic() - began:.0f} s")


if __name__ == "__main__":
    main()
