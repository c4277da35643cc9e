"""A shell-style proposer for the host tests: it commits with git itself, as an agent with a shell may.

Usage: python host_agent.py REFERENCE COUNT [extra]. Writes COUNT variants of the reference reward into
the round's folder (explore: a new explore/r<round> branch from bootstrap; exploit: main), analysis.md,
and commits once. `extra` also touches a file outside the round's folder, which the host must refuse.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

workspace = Path(os.environ["ARBO_WORKSPACE"])
state = json.loads((workspace / ".arbo" / "round.json").read_text())
n = state["round"]


def git(*args: str) -> None:
    subprocess.run(["git", *args], cwd=workspace, check=True, capture_output=True)


if state["mode"] == "explore":
    git("switch", "--create", f"explore/r{n}", state["bootstrap_sha"])
else:
    git("switch", "main")
folder = workspace / state["candidate_dir"]
folder.mkdir()
reference = Path(sys.argv[1]).read_text()
for i in range(1, int(sys.argv[2]) + 1):
    weight = 0.5 * n + 0.25 * i
    (folder / f"reward{i}.py").write_text(reference.replace("-1.0 * float(", f"-{weight} * float("))
(workspace / "analysis.md").write_text(f"Round {n}: the control weight trades reach speed for smoothness.\n")
paths = [state["candidate_dir"], "analysis.md"]
if sys.argv[3:] == ["extra"]:
    (workspace / "notes.txt").write_text("outside the round's folder\n")
    paths.append("notes.txt")
git("add", *paths)
git("commit", "-m", f"Round {n}: control weight probe")
