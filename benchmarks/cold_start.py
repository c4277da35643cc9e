"""Cold start over stdio: spawning `arbo-mcp --run RUN` until its `initialize` result, against mcp-server-git.

Run:  .venv/bin/python benchmarks/cold_start.py [--repeats 10]

Two sides, each a fresh child process, one at a time, interleaved (arbo, git, arbo, git, ...):

  arbo  python -m arbo_mcp.server.cli --run RUN, on the small real run of tests/server_fixtures.build_run
        (a workspace repo, two observed rounds, round 3 proposing).
  git   the reference server from PyPI, python -m mcp_server_git --repository <the same run's workspace
        repo> (`pip install mcp-server-git` into the venv). If it is not installed, the baseline is a
        minimal MCPServer with one tool instead, and the output says so.

What is measured: from just before the spawn to the moment the child's `initialize` result has been read
from its stdout. The handshake is raw JSON-RPC: one `initialize` request line (the protocol version the
SDK client's handshake sends, mcp_types.version.LATEST_HANDSHAKE_VERSION) written to the child's stdin,
then its stdout read until the response with that id; no client library starts up inside the window.
Each child is then killed by its pid. One untimed spawn of each side comes first (the page cache, .pyc
files). `python -c pass` is timed alongside as the interpreter's own floor.

Target: median(arbo) / median(git) <= 1.0.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import importlib.util
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from mcp_types.version import LATEST_HANDSHAKE_VERSION

ROOT = Path(__file__).resolve().parent.parent
TARGET_RATIO = 1.0
TIMEOUT_S = 60.0
MINIMAL_SERVER = """
from mcp.server.mcpserver import MCPServer

server = MCPServer("minimal")


@server.tool()
def ping() -> str:
    return "pong"


server.run()
"""
REQUEST = (
    json.dumps(
        {
            "jsonrpc": "2.0",
            "id": 1,
            "method": "initialize",
            "params": {
                "protocolVersion": LATEST_HANDSHAKE_VERSION,
                "capabilities": {},
                "clientInfo": {"name": "cold-start-benchmark", "version": "0"},
            },
        }
    ).encode()
    + b"\n"
)


def kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def time_initialize(command: list[str]) -> tuple[float, dict]:
    """Seconds from spawning `command` to reading its initialize result, and that result."""
    started = time.perf_counter()
    proc = subprocess.Popen(
        command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT
    )
    guard = threading.Timer(TIMEOUT_S, kill, args=(proc.pid,))
    guard.start()
    try:
        proc.stdin.write(REQUEST)
        proc.stdin.flush()
        while True:
            line = proc.stdout.readline()
            if not line:
                sys.exit(f"{command} closed stdout before answering initialize (or took > {TIMEOUT_S:.0f} s)")
            message = json.loads(line)
            if message.get("id") == 1:
                break
        elapsed = time.perf_counter() - started
    finally:
        guard.cancel()
        kill(proc.pid)
        proc.wait(timeout=10)
        proc.stdin.close()
        proc.stdout.close()
    if "result" not in message:
        sys.exit(f"{command} refused initialize: {message}")
    return elapsed, message["result"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10, help="timed spawns of each side, interleaved")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "tests"))
    from server_fixtures import build_run

    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="arbo-cold-") as tmp:
        run = build_run(Path(tmp) / "run")
        arbo = [sys.executable, "-m", "arbo_mcp.server.cli", "--run", str(run.root)]
        if importlib.util.find_spec("mcp_server_git") is not None:
            version = importlib.metadata.version("mcp-server-git")
            baseline = f"mcp-server-git {version}"
            other = [sys.executable, "-m", "mcp_server_git", "--repository", str(run.layout.workspace)]
        else:
            baseline = "minimal MCPServer, one tool (BASELINE SUBSTITUTE: mcp-server-git is not installed)"
            other = [sys.executable, "-c", MINIMAL_SERVER]
        sides = {"arbo": arbo, "git": other, "python": [sys.executable, "-c", "pass"]}
        print(
            f"arbo-mcp against {baseline}; raw initialize with protocol {LATEST_HANDSHAKE_VERSION}; "
            f"{args.repeats} repeats per side, interleaved, after one untimed spawn each."
        )
        print(
            f"Python {sys.version.split()[0]}; this machine has {os.cpu_count()} cores "
            "(other jobs on it add noise, so compare ratios)."
        )
        for side in ("arbo", "git"):
            _, result = time_initialize(sides[side])
            info = result["serverInfo"]
            print(
                f"  {side}: {info['name']} {info.get('version') or ''}".rstrip()
                + f", protocol {result['protocolVersion']}"
            )
        times: dict[str, list[float]] = {side: [] for side in sides}
        for _ in range(args.repeats):
            for side in ("arbo", "git"):
                times[side].append(time_initialize(sides[side])[0])
            started = time.perf_counter()
            subprocess.run(sides["python"], check=True, cwd=ROOT)
            times["python"].append(time.perf_counter() - started)

    labels = {"arbo": "arbo-mcp ms", "git": "baseline ms", "python": "python -c pass ms"}
    print(f"\n{'':20}{'min':>9}{'median':>9}{'max':>9}   each run (ms)")
    for side, label in labels.items():
        ms = [t * 1000 for t in times[side]]
        each = " ".join(f"{v:.0f}" for v in ms)
        print(f"{label:20}{min(ms):9.0f}{statistics.median(ms):9.0f}{max(ms):9.0f}   {each}")
    ratio = statistics.median(times["arbo"]) / statistics.median(times["git"])
    print()
    verdict = "PASS" if ratio <= TARGET_RATIO else "FAIL"
    print(f"{'cold start ratio arbo/baseline':32}{ratio:>7.3f}   target <= {TARGET_RATIO:.2f}    {verdict}")
    print(f"benchmark took {time.monotonic() - began:.0f} s")


if __name__ == "__main__":
    main()
