"""What the agent sandbox costs an agent run: bwrap against the same command run plainly.

Run:  .venv/bin/python benchmarks/agent_sandbox.py [--runs 10]

Each command is run --runs times in each of two ways, interleaved (plain, sandboxed, plain, ...), with
the view a round's agent gets (arbo_mcp.host.agents.agent_sandbox.wrap: the allow-list of agent_view.py,
the system and the code read-only, a fresh HOME, the run's workspace):

  true          /bin/true: the sandbox's own start-up
  python        this interpreter, `-c pass`: what every Python proposer pays first
  mcp session   a real MCP client session over stdio (`python -m arbo_mcp.server.cli`), initialize and
                one get_round, the way the scripted proposer starts its round

Printed: median and minimum wall ms per way, and sandboxed / plain of each. (CPU time is not compared:
the sandboxed processes run in a PID namespace of their own, and their CPU never reaches this
process's rusage of its children.) An agent run lasts seconds to minutes (a model's turns), so the
sandbox's share of it is the difference over that.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from server_fixtures import build_run

from arbo_mcp.host.agents import AgentView, agent_sandbox

SESSION = """
import sys, anyio
from mcp import Client, StdioServerParameters
async def main():
    server = StdioServerParameters(command=sys.executable, args=["-m", "arbo_mcp.server.cli", "--run", sys.argv[1]])
    async with Client(server) as client:
        await client.call_tool("get_round", {})
anyio.run(main)
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args()
    probe = agent_sandbox.probe()
    if probe.isolation != "bwrap":
        sys.exit(f"no sandbox to measure: {probe.reason}")
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as folder:
        run = build_run(Path(folder) / "runs" / "r1").root
        workspace = run / "workspace"
        view = AgentView(run_root=run, workspace=workspace, home=Path.home())
        commands = {
            "true": ["/bin/true"],
            "python": [sys.executable, "-c", "pass"],
            "mcp session": [sys.executable, "-c", SESSION, str(run)],
        }
        print(f"{args.runs} runs each, wall ms")
        print(
            f"{'command':12} {'plain med':>10} {'bwrap med':>10} {'ratio':>6} {'plain min':>10} {'bwrap min':>10} {'ratio':>6}"
        )
        for name, argv in commands.items():
            ways = {"plain": argv, "bwrap": agent_sandbox.wrap(argv, view, workspace)}
            walls: dict[str, list[float]] = {way: [] for way in ways}
            for _ in range(args.runs):
                for way, command in ways.items():
                    started = time.monotonic()
                    subprocess.run(command, cwd=workspace, check=True, capture_output=True, timeout=120)
                    walls[way].append((time.monotonic() - started) * 1000)
            med = {way: statistics.median(v) for way, v in walls.items()}
            low = {way: min(v) for way, v in walls.items()}
            print(
                f"{name:12} {med['plain']:10.1f} {med['bwrap']:10.1f} {med['bwrap'] / med['plain']:6.2f} "
                f"{low['plain']:10.1f} {low['bwrap']:10.1f} {low['bwrap'] / low['plain']:6.2f}"
            )
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
