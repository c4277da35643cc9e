"""History queries through a real MCP client: list_candidates and get_curves against parsing the log whole.

Run:  .venv/bin/python benchmarks/server_latency.py [--rounds 1000] [--candidates 8] [--calls 200]
                                                     [--baseline-repeats 5] [--transport inproc|stdio|both]

Data: a generated history written once into a temporary run directory the real way: init_workspace
(the bootstrap commit), ObservationLog.append per round (hash-chained, fsynced) and mirror_to (the
read-only .arbo_history/observations.jsonl the server reads), and round.json. Each round holds
--candidates candidates; each trained candidate has gpt_reward and 2-3 rew_<term> curves of ~600
per-rollout points and a success_rate curve of 12 checkpoints, with the metrics the oracle derives
from them; about one in eight fails (exception with a traceback, nan_reward, timeout, syntax,
contract) with partial or no curves. Round commits are made-up hashes: no tool timed here reads git.

Two sides, timed in the same process, interleaved (a block of server calls, then one baseline run):

  server    client.call_tool through a real session: in-process (mcp.Client(build_server(run))) and,
            with --transport stdio or both, `python -m arbo_mcp.server.cli --run RUN` over stdio.
              list_candidates  failure="ok", min_score=0.5, sort="score", limit=20, five fields
              get_curves       one trained candidate, every curve, max_points=200
            One call of each first warms the index (the mirror parsed once); that first-call latency
            is reported on its own and left out of p50/p95, which are over --calls calls each.
  baseline  what a client without the server does for the same answer: open observations.jsonl,
            json.loads every line, then build the same top-20 rows / the same downsampled curves.
            Its answers are checked equal to the server's.

Targets: p95 <= 20 ms for each tool; baseline median / server median >= 10x.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcp import Client, StdioServerParameters

from arbo_mcp.server import build_server
from arbo_mcp.server.history import downsample
from arbo_mcp.workspace import (
    CandidateError,
    CandidateRecord,
    Observation,
    ObservationLog,
    Raw,
    RoundState,
    RunLayout,
    Series,
    init_workspace,
    write_round,
)
from arbo_mcp.workspace.prompts import steering_prompt

TARGET_P95_MS, TARGET_RATIO = 20.0, 10.0
MIN_SCORE, LIMIT, MAX_POINTS = 0.5, 20, 200
FIELDS = ["round", "file", "score", "decision", "branch"]
TERMS = ["rew_distance", "rew_control", "rew_velocity", "rew_success_bonus", "rew_orientation"]
ENV_PY = '''"""Reach the target. State: fingertip_pos (2,), target_pos (2,), in metres."""


def success(state):
    return float(abs(state["fingertip_pos"] - state["target_pos"]).sum() < 0.01)
'''
TRACEBACK = """Traceback (most recent call last):
  File "/sandbox/worker.py", line 88, in _step
    reward, terms = compute_reward(state, action)
  File "{file}", line {line}, in compute_reward
    bonus = state["{key}"] * weights["bonus"]
KeyError: '{key}'
"""


def _curve(rng: np.random.Generator, n: int, start: float, gain: float, noise: float) -> list[float]:
    t = np.arange(n) / 600
    curve = start + gain * (1 - np.exp(-t * rng.uniform(2, 6))) + rng.normal(0, noise, n)
    return np.round(curve, 5).tolist()


def _stats(name: str, values: list[float]) -> dict[str, float]:
    return {
        f"{name}_mean": round(float(np.mean(values)), 6),
        f"{name}_min": min(values),
        f"{name}_max": max(values),
        f"{name}_final": values[-1],
    }


def make_candidate(rng: np.random.Generator, round_: int, index: int) -> CandidateRecord:
    file = f"iteration_{round_:03d}/reward{index}.py"
    code_sha = hashlib.sha256(f"{file}:{rng.integers(1 << 30)}".encode()).hexdigest()
    common = {"file": file, "code_sha": code_sha, "task": "reacher", "seed": 0, "profile": "standard"}
    common |= {"isolation": "namespaces"}
    roll = rng.random()
    if roll < 0.04:  # failed before training: no curves
        kind = "syntax" if roll < 0.02 else "contract"
        message = (
            "invalid syntax (reward.py, line 7)"
            if kind == "syntax"
            else "compute_reward must return (reward, {term: value})"
        )
        error = CandidateError(kind=kind, message=message)
        return CandidateRecord(score=None, error=error, seconds=0.3, **common)
    n = int(rng.integers(590, 611))
    steps = 2048
    terms = ["gpt_reward", *sorted(rng.choice(TERMS, size=int(rng.integers(2, 4)), replace=False))]
    if roll < 0.125:  # failed during training: partial curves, a traceback
        kind = ["exception", "nan_reward", "timeout"][int(rng.integers(3))]
        n = int(rng.integers(5, n))
        series = {
            name: Series(
                timesteps=[(i + 1) * steps for i in range(n)],
                values=_curve(rng, n, rng.uniform(-40, -5), rng.uniform(2, 30), 0.5),
            )
            for name in terms
        }
        key = ["tip_velocity", "goal", "contact_force"][int(rng.integers(3))]
        error = {
            "exception": CandidateError(
                kind="exception",
                message=f"KeyError: '{key}'",
                traceback=TRACEBACK.format(file=file, line=int(rng.integers(5, 40)), key=key),
            ),
            "nan_reward": CandidateError(
                kind="nan_reward", message=f"compute_reward returned NaN at timestep {n * steps}"
            ),
            "timeout": CandidateError(kind="timeout", message="training exceeded its 1800 s limit"),
        }[kind]
        return CandidateRecord(
            score=None,
            error=error,
            series=series,
            train_log=f"| rollout/ep_rew_mean | {series['gpt_reward'].values[-1]} |\n{error.message}\n",
            seconds=float(round(rng.uniform(30, 1800), 2)),
            timesteps=n * steps,
            **common,
        )
    quality = rng.beta(2, 2)
    series = {
        name: Series(
            timesteps=[(i + 1) * steps for i in range(n)],
            values=_curve(rng, n, rng.uniform(-40, -5), 40 * quality * rng.uniform(0.5, 1.5), 0.8),
        )
        for name in terms
    }
    checkpoints = [round(n * steps * (k + 1) / 12) for k in range(12)]
    success = np.clip(quality * (1 - np.exp(-np.arange(1, 13) / 4)) + rng.normal(0, 0.03, 12), 0, 1)
    success_values = np.round(success, 2).tolist()
    series["success_rate"] = Series(timesteps=checkpoints, values=success_values)
    metrics = _stats("success_rate", success_values)
    for name in terms:
        metrics |= _stats(name, series[name].values)
    best = int(np.argmax(success_values))
    train = float(round(rng.uniform(300, 900), 2))
    score = float(round(rng.uniform(20, 60), 2))
    return CandidateRecord(
        score=success_values[best],
        metrics=metrics,
        series=series,
        train_log=f"| rollout/ep_rew_mean | {series['gpt_reward'].values[-1]} |\n| time/fps | 2210 |\n",
        seconds=round(train + score, 2),
        duplicate=bool(rng.random() < 0.02),
        train_seconds=train,
        score_seconds=score,
        timesteps=n * steps,
        best_checkpoint=checkpoints[best],
        **common,
    )


def generate(root: Path, rounds: int, candidates: int, seed: int = 0) -> tuple[RunLayout, str]:
    """A run directory with `rounds` observed rounds of `candidates` each, written by the real log;
    and the file of the middle round's first trained candidate (whose curves get_curves asks for)."""
    layout = RunLayout(root)
    task = "# Task: reacher\n\nMove the fingertip onto the target.\n"
    bootstrap = init_workspace(layout, ENV_PY, task)
    layout.host.mkdir(parents=True, exist_ok=True)
    log = ObservationLog(layout.observations)
    rng = np.random.default_rng(seed)
    best, head, probe = -math.inf, bootstrap, ""
    for number in range(1, rounds + 1):
        records = [make_candidate(rng, number, k) for k in range(1, candidates + 1)]
        scored = [r.score for r in records if r.score is not None]
        reward = max(scored) if scored else None
        accepted = reward is not None and reward > best
        mode = "explore" if number % 4 == 1 else "exploit"
        commit = hashlib.sha1(f"round {number}".encode()).hexdigest()
        log.append(
            Observation(
                round=number,
                mode=mode,
                decision="accepted" if accepted else "rejected",
                reward=reward,
                commit=commit,
                branch="main" if mode == "exploit" else f"explore/probe{number}",
                parent=head if mode == "exploit" else bootstrap,
                samples_used=number * candidates,
                attempts_used=number,
                raw=Raw(candidates=records),
            )
        )
        if accepted:
            best, head = reward, commit
        if not probe and number >= (rounds + 1) // 2:
            probe = next((r.file for r in records if r.ok), "")
    log.mirror_to(layout.mirror)
    write_round(
        layout,
        RoundState(
            round=rounds + 1,
            mode="exploit",
            steering_prompt=steering_prompt("exploit", bootstrap_sha=bootstrap),
            state="proposing",
            candidate_dir=RunLayout.iteration_name(rounds + 1),
            n_max=candidates,
            samples_used=rounds * candidates,
            samples_max=rounds * candidates + candidates,
            attempts_used=rounds,
            attempts_max=rounds + 1,
            bootstrap_sha=bootstrap,
        ),
    )
    return layout, probe


def baseline_list(path: Path) -> list[dict]:
    """The top LIMIT trained candidates scoring >= MIN_SCORE, parsing every line of the log."""
    rows = []
    with open(path, "rb") as f:
        for line in f:
            o = json.loads(line)
            for index, c in enumerate(o["raw"]["candidates"]):
                if c["error"] is None and c["score"] is not None and c["score"] >= MIN_SCORE:
                    rows.append((-c["score"], o["round"], index, c["file"], o["decision"], o["branch"]))
    rows.sort()
    return [
        {"round": r, "file": file, "score": -s, "decision": d, "branch": b}
        for s, r, _, file, d, b in rows[:LIMIT]
    ]


def baseline_curves(path: Path, file: str) -> dict:
    """Every curve of `file`, downsampled to MAX_POINTS, parsing every line of the log."""
    found = None
    with open(path, "rb") as f:
        for line in f:
            for c in json.loads(line)["raw"]["candidates"]:
                if c["file"] == file:
                    found = c
    return {
        name: downsample(Series(**s), MAX_POINTS).model_dump(mode="json")
        for name, s in sorted(found["series"].items())
    }


def _ms(seconds: list[float]) -> tuple[float, float]:
    ms = [s * 1000 for s in seconds]
    return statistics.median(ms), statistics.quantiles(ms, n=100, method="inclusive")[94]


async def measure(client: Client, mirror: Path, file: str, calls: int, repeats: int) -> dict:
    list_args = {"failure": "ok", "min_score": MIN_SCORE, "sort": "score", "limit": LIMIT, "fields": FIELDS}
    curve_args = {"file": file, "max_points": MAX_POINTS}

    async def call(name: str, args: dict) -> tuple[float, dict]:
        started = time.perf_counter()
        result = await client.call_tool(name, args)
        elapsed = time.perf_counter() - started
        if result.is_error:
            sys.exit(f"{name} failed: {result.content}")
        return elapsed, result.structured_content

    cold_list, listed = await call("list_candidates", list_args)
    cold_curves, curves = await call("get_curves", curve_args)
    times: dict[str, list[float]] = {"list": [], "curves": [], "base_list": [], "base_curves": []}
    per_block = max(1, calls // repeats)
    for block in range(repeats):
        todo = per_block if block < repeats - 1 else calls - per_block * (repeats - 1)
        for _ in range(todo):
            times["list"].append((await call("list_candidates", list_args))[0])
            times["curves"].append((await call("get_curves", curve_args))[0])
        started = time.perf_counter()
        expected_list = baseline_list(mirror)
        times["base_list"].append(time.perf_counter() - started)
        started = time.perf_counter()
        expected_curves = baseline_curves(mirror, file)
        times["base_curves"].append(time.perf_counter() - started)
        if expected_list != listed["candidates"] or expected_curves != curves["curves"]:
            sys.exit("the baseline's answer differs from the server's")
    return {"cold_list": cold_list, "cold_curves": cold_curves, **times}


async def run_side(transport: str, layout: RunLayout, file: str, args: argparse.Namespace) -> dict:
    if transport == "inproc":
        target = build_server(layout.root)
    else:
        cli = ["-m", "arbo_mcp.server.cli", "--run", str(layout.root)]
        target = StdioServerParameters(command=sys.executable, args=cli)
    async with Client(target) as client:
        return await measure(client, layout.mirror, file, args.calls, args.baseline_repeats)


def report(transport: str, t: dict) -> list[tuple[str, str, str, bool]]:
    print(
        f"\n{transport}: first call (cold index: the mirror parsed)  list_candidates "
        f"{t['cold_list'] * 1000:.0f} ms, get_curves {t['cold_curves'] * 1000:.1f} ms"
    )
    print(f"  {'':18}{'p50 ms':>9}{'p95 ms':>9}{'baseline median ms':>21}{'ratio':>9}")
    verdicts = []
    for tool, key in (("list_candidates", "list"), ("get_curves", "curves")):
        p50, p95 = _ms(t[key])
        base = statistics.median(t[f"base_{key}"]) * 1000
        ratio = base / p50
        print(f"  {tool:18}{p50:9.2f}{p95:9.2f}{base:21.0f}{ratio:8.0f}x")
        verdicts.append(
            (f"{transport} {tool} p95", f"{p95:.2f} ms", f"<= {TARGET_P95_MS:.0f} ms", p95 <= TARGET_P95_MS)
        )
        verdicts.append(
            (
                f"{transport} {tool} baseline/server",
                f"{ratio:.0f}x",
                f">= {TARGET_RATIO:.0f}x",
                ratio >= TARGET_RATIO,
            )
        )
    return verdicts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1000, help="rounds in the generated history")
    parser.add_argument("--candidates", type=int, default=8, help="candidates per round")
    parser.add_argument("--calls", type=int, default=200, help="timed calls of each tool, after a warm-up")
    parser.add_argument("--baseline-repeats", type=int, default=5, help="baseline runs, interleaved")
    parser.add_argument("--transport", choices=["inproc", "stdio", "both"], default="inproc")
    args = parser.parse_args()
    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="arbo-bench-") as tmp:
        started = time.monotonic()
        layout, file = generate(Path(tmp) / "run", args.rounds, args.candidates)
        size = layout.mirror.stat().st_size
        print(
            f"History: {args.rounds} rounds x {args.candidates} candidates, observations.jsonl "
            f"{size / 1e6:.0f} MB, generated in {time.monotonic() - started:.0f} s (this machine has "
            f"{os.cpu_count()} cores; other jobs on it add noise, so compare ratios)."
        )
        print(
            f"{args.calls} calls per tool after one warm-up call; baseline {args.baseline_repeats}x per "
            f"answer, interleaved; get_curves on {file}."
        )
        transports = ["inproc", "stdio"] if args.transport == "both" else [args.transport]
        verdicts = []
        for transport in transports:
            timings = asyncio.run(run_side(transport, layout, file, args))
            verdicts += report(transport, timings)
    print()
    for label, value, target, ok in verdicts:
        print(f"{label:40}{value:>10}   target {target:9}{'PASS' if ok else 'FAIL'}")
    print(f"benchmark took {time.monotonic() - began:.0f} s")


if __name__ == "__main__":
    main()
