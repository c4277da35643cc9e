"""The Ray executor against the local one: its per-candidate overhead, and its scaling over two nodes.

Run:  /work/team/bin/measure-slot -n 2 .venv/bin/python benchmarks/ray_overhead.py
          [--task reacher] [--profile quick] [--timesteps 30000] [--seed 0]

Needs root (the cluster runs in a network namespace with only loopback: tests/ray_cluster.py) and
the ray extra. Every side is a fresh interpreter calling `oracle.executors.evaluate_batch` on Reacher's
reference reward (and a reweighted copy of it, so that the pair is not deduplicated):

  local         the local executor, 1 candidate.
  ray 1 node    the Ray executor on a one-node cluster (1 CPU), 1 candidate; then 2 candidates,
                which that node trains one after the other.
  ray 2 nodes   a second node (1 CPU) joins: 2 candidates, one per node.

overhead      (wall - the candidate's own evaluate() seconds): what the executor adds around one
              candidate (driver start, connect, a fresh worker, results by value, segments written
              by the host), ray minus local; printed against the task's standard candidate time
              (its spec's measured seconds) and against this run's own candidate.
scaling       wall(2 candidates on 1 node) / wall(2 candidates on 2 nodes): the target is >= 1.8x.
              Then where the rest goes: each round's fixed cost (wall minus the training, serial:
              the sum of the candidates' seconds, parallel: the longer one), the contention of two
              trainers (a candidate's seconds beside another one against alone), the CPU seconds of
              the side's own process and its Ray driver child, and of the cluster's daemons (GCS,
              raylets, their helpers), and the scaling those parts predict for a standard candidate.

The overhead is fixed per round, not per timestep, so a short budget measures it; the two nodes
share this machine's two cores, each candidate pinned to a core of its own by the CPU slots.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def side(args: argparse.Namespace) -> None:
    import oracle
    import tasks
    from oracle.executors import evaluate_batch, make_executor

    task = tasks.make(args.task)
    reference = tasks.reference_reward_file(task).read_text()
    pair = [("reward1.py", reference), ("reward2.py", reference.replace("-1.0 * float(", "-0.5 * float("))]
    executor = make_executor(args.side)
    started = time.monotonic()
    jobs = [
        oracle.CandidateJob(
            task_id=args.task,
            code=code,
            file=file,
            seed=args.seed,
            profile=args.profile,
            timesteps=args.timesteps,
        )
        for file, code in pair[: args.count]
    ]
    results = evaluate_batch(jobs, executor=executor)
    wall = time.monotonic() - started
    own = resource.getrusage(resource.RUSAGE_SELF)
    child = resource.getrusage(resource.RUSAGE_CHILDREN)  # the Ray driver, or the local oracle's children
    for r in results:
        if not r.ok:
            sys.exit(f"{r.file} failed: {r.error}")
    print(
        json.dumps(
            {
                "wall": wall,
                "seconds": [r.seconds for r in results],
                "executors": [r.executor for r in results],
                "cpu": own.ru_utime + own.ru_stime + child.ru_utime + child.ru_stime,
            }
        )
    )


def run_side(command: list[str], env: dict[str, str]) -> dict:
    proc = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True, check=False)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        sys.exit(f"{' '.join(command[-6:])} failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1])


def daemon_ticks(cluster) -> dict[int, int]:
    """CPU ticks (user + system) so far of each of the cluster's daemons: every process of its nodes but
    the Ray workers and what they started (the candidates' own training)."""
    from tests.ray_cluster import children, cmdline

    ticks = {}
    for node in cluster.nodes:
        workers = set(node.workers())
        trainers = workers | {c for w in workers for c in children(w)}
        for pid in node.processes():
            if pid in trainers or "default_worker" in cmdline(pid):
                continue
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
            except OSError:
                continue
            ticks[pid] = int(fields[11]) + int(fields[12])
    return ticks


def measured(cluster, command: list[str], env: dict[str, str]) -> dict:
    """A side run on the cluster, with the CPU seconds its daemons spent meanwhile."""
    before = daemon_ticks(cluster)
    result = run_side(command, env)
    after = daemon_ticks(cluster)
    spent = sum(after[p] - before[p] for p in after.keys() & before.keys())
    return {**result, "daemons": spent / os.sysconf("SC_CLK_TCK")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reacher")
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--timesteps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--side", choices=["local", "ray"], help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.side:
        side(args)
        return

    sys.path.insert(0, str(ROOT))
    import tasks
    from tests.ray_cluster import ADDRESS, LoopbackCluster, available

    if (reason := available()) is not None:
        sys.exit(f"ray_overhead: {reason}")
    standard = tasks.make(args.task).spec.profile("standard").seconds
    me = [sys.executable, __file__, "--task", args.task, "--profile", args.profile]
    me += ["--timesteps", str(args.timesteps), "--seed", str(args.seed)]
    print("load before: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()), file=sys.stderr)

    local = run_side([*me, "--side", "local"], dict(os.environ))
    with LoopbackCluster() as cluster:
        env = cluster.env(RAY_ADDRESS=ADDRESS)
        cluster.start(cpus=1)
        one = measured(cluster, cluster.enter(*me, "--side", "ray"), env)
        serial = measured(cluster, cluster.enter(*me, "--side", "ray", "--count", "2"), env)
        cluster.add_node(cpus=1)
        parallel = measured(cluster, cluster.enter(*me, "--side", "ray", "--count", "2"), env)

    local_overhead = local["wall"] - local["seconds"][0]
    ray_overhead = one["wall"] - one["seconds"][0]
    overhead = ray_overhead - local_overhead
    candidate = local["seconds"][0]
    budget = args.timesteps or "profile"
    print(f"{args.task}, profile {args.profile}, {budget} timesteps, seed {args.seed}")
    print(f"  local        wall {local['wall']:7.1f} s   candidate {candidate:7.1f} s")
    print(f"  ray, 1 node  wall {one['wall']:7.1f} s   candidate {one['seconds'][0]:7.1f} s")
    print(
        f"  overhead per candidate: ray {ray_overhead:.2f} s - local {local_overhead:.2f} s = {overhead:.2f} s"
    )
    if standard:
        print(
            f"    = {100 * overhead / standard:.2f}% of a standard {args.task} candidate ({standard:.0f} s)  [target <= 3%]"
        )
    print(f"    = {100 * overhead / candidate:.2f}% of this run's candidate ({candidate:.1f} s)")
    print(f"  wall ray / local (1 candidate): {one['wall'] / local['wall']:.3f}x")
    nodes = len(set(parallel["executors"]))
    print(f"  2 candidates on 1 node: wall {serial['wall']:7.1f} s")
    print(f"  2 candidates on {nodes} nodes: wall {parallel['wall']:7.1f} s")
    print(f"  scaling: {serial['wall'] / parallel['wall']:.2f}x  [target >= 1.8x]")
    print("  where the time goes:")
    for name, side_run, training in (
        ("1 node ", serial, sum(serial["seconds"])),
        ("2 nodes", parallel, max(parallel["seconds"])),
    ):
        each = " + ".join(f"{s:.1f}" for s in side_run["seconds"])
        print(
            f"    {name}: candidates {each} s, fixed per round {side_run['wall'] - training:5.1f} s, "
            f"CPU: host + driver {side_run['cpu']:5.1f} s, cluster daemons {side_run['daemons']:5.1f} s"
        )
    alone = sum(serial["seconds"]) / 2
    beside = sum(parallel["seconds"]) / 2
    contention = beside / alone
    longer = max(parallel["seconds"]) / alone
    fixed_serial = serial["wall"] - sum(serial["seconds"])
    fixed_parallel = parallel["wall"] - max(parallel["seconds"])
    print(f"    contention: a candidate beside another takes {contention:.3f}x its time alone")
    print(f"    training alone scales {sum(serial['seconds']) / max(parallel['seconds']):.2f}x")
    if standard:
        # The fixed costs do not grow with the timesteps (the docstring): scale the training alone.
        c = standard
        predicted = (2 * c + fixed_serial) / (longer * c + fixed_parallel)
        print(f"    predicted for a standard candidate ({standard:.0f} s) from these parts: {predicted:.2f}x")
    print("load after: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()), file=sys.stderr)


if __name__ == "__main__":
    main()
