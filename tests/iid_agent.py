"""A shell agent that looks for earlier rounds before it proposes, for the `--history none` search test.

Usage: python iid_agent.py REFERENCE. Each round it searches its whole workspace, every file and every
git object and ref it can reach (`git cat-file --batch-all-objects`, `git for-each-ref`, reflogs),
for the marks earlier rounds' candidates carry, then writes one variant of the reference reward that
carries its own round's mark and, as a comment, what it found; and commits it with git itself on the
branch the round's mode asks for.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

MARK = re.compile(r"IID-ROUND-(\d+)-MARK")

workspace = Path(os.environ["ARBO_WORKSPACE"])
state = json.loads((workspace / ".arbo" / "round.json").read_text())
n = state["round"]


def git(*args: str) -> str:
    done = subprocess.run(["git", *args], cwd=workspace, check=True, capture_output=True)
    return done.stdout.decode(errors="replace")


seen = [git("cat-file", "--batch-all-objects", "--batch"), git("for-each-ref"), git("reflog", "--all")]
seen += [git("log", "--all", "--format=%H %s")]
for path in workspace.rglob("*"):
    if path.is_file() and not path.is_symlink():
        seen.append(path.read_bytes().decode(errors="replace"))
found = sorted({int(m) for text in seen for m in MARK.findall(text)})

if state["mode"] == "explore":
    git("switch", "--create", f"explore/r{n}", state["bootstrap_sha"])
else:
    git("switch", "main")
folder = workspace / state["candidate_dir"]
folder.mkdir()
reference = Path(sys.argv[1]).read_text()
code = reference.replace("-1.0 * float(", f"-{0.5 + 0.25 * n} * float(")
(folder / "reward1.py").write_text(f"# IID-ROUND-{n}-MARK\n# found earlier rounds: {found}\n{code}")
git("add", state["candidate_dir"])
git("commit", "-m", f"Round {n}: an independent draw")
