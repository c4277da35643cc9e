"""A shell-style proposer for the pruned-search tests: it commits the files a plan gives for each round.

Usage: python prune_agent.py PLAN.py, where PLAN.py defines ROUNDS = {round: {file name: code}} (a .py
file, so the agent sandbox shows it as the script it is). Each round it writes its plan's files into the
round's folder (explore: a new explore/r<round> branch from bootstrap; exploit: main), analysis.md, and
commits once; a round the plan does not list commits nothing.
"""

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

workspace = Path(os.environ["ARBO_WORKSPACE"])
state = json.loads((workspace / ".arbo" / "round.json").read_text())
n = state["round"]
files = runpy.run_path(sys.argv[1])["ROUNDS"].get(n, {})


def git(*args: str) -> None:
    subprocess.run(["git", *args], cwd=workspace, check=True, capture_output=True)


if files:
    if state["mode"] == "explore":
        git("switch", "--create", f"explore/r{n}", state["bootstrap_sha"])
    else:
        git("switch", "main")
    folder = workspace / state["candidate_dir"]
    folder.mkdir()
    for name, code in files.items():
        (folder / name).write_text(code)
    (workspace / "analysis.md").write_text(f"Round {n}: {', '.join(files)}.\n")
    git("add", state["candidate_dir"], "analysis.md")
    git("commit", "-m", f"Round {n}: {len(files)} candidates")
