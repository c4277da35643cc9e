"""search_files with a deadline: what the worker process costs, and what it buys.

Run:  .venv/bin/python benchmarks/search_deadline.py [--calls 30] [--files 60]

Data: a run directory made the real way (tests/server_fixtures.build_run: a git workspace, two observed
rounds) plus --files candidate-sized Python files and one file of lines made to backtrack on
('a' * 3000 + '!'), as an agent with a shell may leave.

Sides, in this process, interleaved:

  inline   the search as it was: the stdlib `re` scan (arbo_mcp.server.search_worker.search) in the caller's
           thread, on the event loop, no deadline.
  worker   the search as it is: SearchWorkers.search, the same scan in a reused child process
           (python -I -S search_worker.py), killed at the deadline, awaited off the event loop.
  spawn    a fresh child per search (the same design without reuse), for the start-up it saves.
  thread   the alternative not taken: the `regex` engine's per-match timeout in a worker thread
           (only if the `regex` package is installed). Its timeout counts the process's CPU time
           (clock()), so under load its wall-clock deadline stretches by the load factor.

Printed: per-call wall and CPU time of an ordinary search (a literal and a class pattern), worker /
inline ratios; for a catastrophic pattern, the wall time to the answer, and the longest get_round
latency of a second in-process session meanwhile; and inline times of `(a|a)+$` on 'a' * n + '!' for
growing n, to show why no inline search of it can be allowed (each extra character doubles it).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import contextlib

from mcp import Client
from server_fixtures import GOOD_REWARD, build_run

from arbo_mcp.server import build_server
from arbo_mcp.server.scan import search as inline_search
from arbo_mcp.server.search_pool import SearchWorkers

ORDINARY = {"literal": "compute_reward", "class": r"rew_\w+"}
CATASTROPHIC = r"(a|a)+$"


def cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def make_run(folder: Path, n_files: int) -> Path:
    run = build_run(folder / "run")
    workspace = run.root / "workspace"
    for i in range(n_files):
        target = workspace / f"iteration_{i // 4 + 10:03d}" / f"reward{i % 4 + 1}.py"
        target.parent.mkdir(exist_ok=True)
        target.write_text(GOOD_REWARD.replace("distance", f"rew_distance_{i}"))
    (workspace / "notes").mkdir()
    (workspace / "notes" / "aaa.txt").write_text(("a" * 3000 + "!\n") * 20)
    return run.root


async def timed(fn) -> tuple[float, float]:
    wall, used = time.monotonic(), cpu()
    await fn()
    return time.monotonic() - wall, cpu() - used


async def ordinary(root: Path, calls: int) -> None:
    workspace = (root / "workspace").resolve()
    print(f"ordinary searches of the whole workspace ({sum(1 for _ in workspace.rglob('*.py'))} .py files)")
    print(f"wall: median of {calls} interleaved calls; CPU: mean over {calls} calls, children included")
    print(f"{'pattern':8} {'inline ms':>16} {'worker ms':>16} {'spawn ms':>16} {'worker/inline':>14}")
    for name, pattern in ORDINARY.items():
        compiled = re.compile(pattern)
        pool = SearchWorkers()

        async def inline(compiled=compiled) -> None:
            inline_search(workspace, workspace, compiled)

        async def worker(compiled=compiled, pool=pool) -> None:
            await pool.search(workspace, workspace, compiled)

        async def spawn(compiled=compiled) -> None:
            fresh = SearchWorkers()
            await fresh.search(workspace, workspace, compiled)
            await fresh.aclose()

        sides = {"inline": inline, "worker": worker, "spawn": spawn}
        await worker()  # the pool starts its worker once
        walls: dict[str, list[float]] = {side: [] for side in sides}
        for _ in range(calls):
            for side, fn in sides.items():
                walls[side].append((await timed(fn))[0])
        await pool.aclose()
        used = {}
        for side, fn in sides.items():  # CPU apart: a reused worker's CPU is counted once it exits
            pool = SearchWorkers()
            before = cpu()
            for _ in range(calls):
                await (worker(pool=pool) if side == "worker" else fn())
            await pool.aclose()
            used[side] = (cpu() - before) / calls * 1000
        wall = {side: statistics.median(values) * 1000 for side, values in walls.items()}
        cells = [f"{wall[k]:7.2f} ({used[k]:6.2f})" for k in sides]
        print(
            f"{name:8} {cells[0]:>16} {cells[1]:>16} {cells[2]:>16} {wall['worker'] / wall['inline']:14.2f}"
        )
    print("  (each cell: wall ms, then CPU ms in parentheses)")


async def catastrophic(root: Path) -> None:
    print(f"\ncatastrophic {CATASTROPHIC!r} over notes/aaa.txt, a second session polling get_round:")
    async with Client(build_server(root)) as searcher, Client(build_server(root)) as poller:
        latencies: list[float] = []
        done = asyncio.Event()

        await poller.call_tool("get_round", {})  # the session's first call warms the server up

        async def poll() -> None:
            while not done.is_set():
                started = time.monotonic()
                await poller.call_tool("get_round", {})
                latencies.append(time.monotonic() - started)
                await asyncio.sleep(0.02)

        task = asyncio.create_task(poll())
        started, used = time.monotonic(), cpu()
        result = await searcher.call_tool("search_files", {"pattern": CATASTROPHIC})
        elapsed, spent = time.monotonic() - started, cpu() - used
        done.set()
        await task
    said = result.content[0].text if result.is_error else "answered"
    print(f"  worker: refused after {elapsed:.2f} s wall ({spent:.2f} s CPU): {said[:70]}...")
    print(f"  get_round meanwhile: {len(latencies)} calls, longest {max(latencies) * 1000:.1f} ms")
    print("  inline (the old search) on 'a' * n + '!', one line, wall s:")
    compiled = re.compile(CATASTROPHIC)
    for n in (16, 18, 20, 22):
        started = time.monotonic()
        compiled.search("a" * n + "!")
        print(f"    n={n}: {time.monotonic() - started:.3f}")
    try:
        import regex
    except ImportError:
        print("  thread (regex engine, per-match timeout): not measured, `regex` is not installed")
        return
    engine = regex.compile(CATASTROPHIC)
    started, used = time.monotonic(), time.process_time()
    with contextlib.suppress(TimeoutError):
        engine.search("a" * 3000 + "!", timeout=3.0, concurrent=True)
    print(
        f"  thread (regex, timeout=3.0): gave up after {time.monotonic() - started:.2f} s wall, "
        f"{time.process_time() - used:.2f} s CPU: its clock is CPU time"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--files", type=int, default=60)
    args = parser.parse_args()
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as folder:
        root = make_run(Path(folder), args.files)
        asyncio.run(ordinary(root, args.calls))
        asyncio.run(catastrophic(root))
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
