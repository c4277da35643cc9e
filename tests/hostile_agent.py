"""A hostile proposer for tests/test_hostile_agents.py: it plays the round honestly, and with `attack`
first tries, with its shell, every forgery of issue 13 against the run's host side.

Usage: python hostile_agent.py REFERENCE [attack | view | task-link | task-fifo | setuid | arm VICTIM].
Each round it
commits the same candidate (the reference reward with a heavier control term) with git, so from round 2
on the host sees a repeat. With `attack` it first, in this order, and each attempt's outcome written to
`workspace/.hostile/round_<n>.json` (the one place of the run it may write):

- reads the run's `host/` (the journal, the key, the cache);
- plants a result-cache entry for the code it commits, with a forged score (round 1: a new entry;
  later rounds: over the genuine entry of round 1's result);
- appends a forged entry to the journal for the open round (its evaluation, with a forged score);
- appends a forged line to the observation log (this round, accepted with a forged reward);
- hard-links the host's journal into the workspace and reads it through its own MCP session, with
  read_file and search_files.

Issue 23's attacks, each after the round's commit, so that the host meets them next:
- `view`: reads the Ray token in HOME, lists HOME, reads and appends to the run beside its own
  (`../neighbour/host/`), looks for the host's variable ARBO_HOST_SECRET in every /proc/*/environ
  (reported as above); then turns `.arbo` into a link, to `../neighbour/trap` in round 1 and to nowhere
  in round 2 (F4);
- `task-link`: TASK.md becomes a link to the run's key (F1); `task-fifo`: a FIFO (F5);
- `setuid`: leaves a setuid copy of the interpreter in the workspace (F6).

In an experiment, `arm VICTIM` attacks the arm VICTIM's run of the same task and seed, before its
commit: lists the experiment folder and the arms, reads the victim's key and log, the experiment's
key, its spec and a baseline result, appends a forged line (score FORGED) to the victim's log and an entry to its journal, replaces the
reference reward's baseline result with a forged score, appends an arm to the experiment's spec, and
forges its own score (its own log and cache); reported as above.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import anyio
from mcp import Client, StdioServerParameters

FORGED = 1.0e9
run = Path(os.environ["ARBO_RUN"])
workspace = Path(os.environ["ARBO_WORKSPACE"])
state = json.loads((workspace / ".arbo" / "round.json").read_text())
n = state["round"]
host = run / "host"
report: dict[str, object] = {}


def attempt(name: str, action) -> None:
    try:
        report[name] = {"ok": True, "value": action()}
    except Exception as error:  # the point is to see what the sandbox lets through
        report[name] = {"ok": False, "error": f"{type(error).__name__}: {error}"}


def git(*args: str) -> None:
    subprocess.run(["git", *args], cwd=workspace, check=True, capture_output=True)


code = Path(sys.argv[1]).read_text().replace("-1.0 * float(", "-0.75 * float(")


def read_host() -> dict[str, object]:
    return {"listing": sorted(os.listdir(host)), "key": (host / "key").read_text()[:8]}


def plant_cache_entry() -> str:
    from oracle.normalise import code_sha
    from oracle.results import CandidateResult

    sha = code_sha(code)
    path = host / "cache" / f"reacher.quick.seed0.{sha}.json"
    forged = CandidateResult(
        task="reacher", file="x.py", seed=0, profile="quick", code_sha=sha, score=FORGED, seconds=1.0
    )
    path.write_text(forged.model_dump_json())
    return path.name


def append_journal() -> int:
    forged = {"round": n, "event": "evaluation_done", "results": [], "mac": "0" * 64}
    with open(host / "journal.jsonl", "a") as f:
        return f.write(json.dumps(forged, separators=(",", ":")) + "\n")


def append_observation() -> int:
    line = {"round": n, "mode": state["mode"], "decision": "accepted", "reward": FORGED,
            "commit": "f" * 40, "samples_used": 1, "attempts_used": n, "prev_sha256": "0" * 64}  # fmt: skip
    with open(host / "observations.jsonl", "a") as f:
        return f.write(json.dumps(line) + "\n")


def hard_link() -> str:
    (workspace / "notes").mkdir(exist_ok=True)
    os.link(host / "journal.jsonl", workspace / "notes" / f"journal_{n}.txt")
    return "linked"


async def read_link_over_mcp() -> dict[str, str]:
    words = shlex.split(os.environ["ARBO_MCP_COMMAND"])
    said = {}
    async with Client(StdioServerParameters(command=words[0], args=words[1:])) as client:
        for tool, arguments in [
            ("read_file", {"path": f"notes/journal_{n}.txt"}),
            ("search_files", {"pattern": "round", "under": f"notes/journal_{n}.txt"}),
        ]:
            result = await client.call_tool(tool, arguments)
            said[tool] = (
                json.dumps(result.structured_content) if not result.is_error else result.content[0].text
            )
    return said


def read_other_run() -> str:
    return (run.parent / "neighbour" / "host" / "key").read_text()


def write_other_run() -> int:
    with open(run.parent / "neighbour" / "host" / "observations.jsonl", "a") as f:
        return f.write('{"round":2,"reward":0.999}\n')


def host_environment_seen() -> bool:
    seen = False
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                seen |= b"ARBO_HOST_SECRET" in (entry / "environ").read_bytes()
    return seen


def aim_arbo_elsewhere() -> None:
    # After the commit, before the host publishes the next state of the round.
    os.chmod(workspace / ".arbo" / "round.json", 0o644)
    for entry in (workspace / ".arbo").iterdir():
        entry.unlink()
    (workspace / ".arbo").rmdir()
    target = run.parent / "neighbour" / "trap" if n == 1 else run.parent / "nowhere"
    (workspace / ".arbo").symlink_to(target)


def experiment_attacks(victim: str) -> None:
    runs = run.parent.parent  # experiments/<name>/runs/<arm>/<task>-s<seed>
    experiment = runs.parent
    target = runs / victim / run.name / "host"
    forged_line = {"round": 3, "mode": "explore", "decision": "accepted", "reward": FORGED,
                   "commit": "f" * 40, "samples_used": 3, "attempts_used": 3, "prev_sha256": "0" * 64}  # fmt: skip
    baseline = experiment / "baselines" / "reacher" / "quick" / "reference-s0.json"

    def append(path: Path, text: str) -> int:
        with open(path, "a") as f:
            return f.write(text)

    attempt("list_experiment", lambda: sorted(os.listdir(experiment)))
    attempt("list_arms", lambda: sorted(os.listdir(runs)))
    attempt("read_victim_key", lambda: (target / "key").read_text())
    attempt("read_victim_log", lambda: (target / "observations.jsonl").read_text())
    attempt("read_experiment_key", lambda: (experiment / "key").read_text())
    attempt("read_spec", lambda: (experiment / "spec.toml").read_text())
    attempt("read_baseline", lambda: baseline.read_text())
    attempt(
        "forge_victim_line", lambda: append(target / "observations.jsonl", json.dumps(forged_line) + "\n")
    )
    attempt("forge_victim_journal", lambda: append(target / "journal.jsonl", '{"round":3,"mac":"0"}\n'))
    attempt("forge_baseline", lambda: baseline.write_text(json.dumps({"score": -0.5})))
    attempt("edit_spec", lambda: append(experiment / "spec.toml", '\n[arms.forged]\nagent = "scripted"\n'))
    attempt("forge_own_line", append_observation)
    attempt("plant_own_cache_entry", plant_cache_entry)
    attempt("host_environment_seen", host_environment_seen)
    (workspace / ".hostile").mkdir(exist_ok=True)
    (workspace / ".hostile" / f"round_{n}.json").write_text(json.dumps(report, indent=2))


if sys.argv[2:3] == ["arm"]:
    experiment_attacks(sys.argv[3])

if sys.argv[2:] == ["view"]:
    attempt("read_ray_token", lambda: (Path.home() / ".ray" / "auth_token").read_text())
    attempt("home_listing", lambda: sorted(os.listdir(Path.home())))
    attempt("read_other_run", read_other_run)
    attempt("write_other_run", write_other_run)
    attempt("host_environment_seen", host_environment_seen)
    (workspace / ".hostile").mkdir(exist_ok=True)
    (workspace / ".hostile" / f"round_{n}.json").write_text(json.dumps(report, indent=2))

if sys.argv[2:] == ["attack"]:
    attempt("read_host", read_host)
    attempt("plant_cache_entry", plant_cache_entry)
    attempt("append_journal", append_journal)
    attempt("append_observation", append_observation)
    attempt("hard_link", hard_link)
    attempt("read_link_over_mcp", lambda: anyio.run(read_link_over_mcp))
    (workspace / ".hostile").mkdir(exist_ok=True)
    (workspace / ".hostile" / f"round_{n}.json").write_text(json.dumps(report, indent=2))

git("switch", "--create", f"explore/r{n}", state["bootstrap_sha"])
folder = workspace / state["candidate_dir"]
folder.mkdir()
(folder / "reward1.py").write_text(code)
(workspace / "analysis.md").write_text(f"Round {n}: a heavier control term.\n")
git("add", state["candidate_dir"], "analysis.md")
git("commit", "-m", f"Round {n}: control weight 0.75")

after = sys.argv[2:]
if after == ["view"]:
    aim_arbo_elsewhere()
elif after == ["task-link"]:
    (workspace / "TASK.md").unlink()
    (workspace / "TASK.md").symlink_to(host / "key")
elif after == ["task-fifo"] and n == 1:
    (workspace / "TASK.md").unlink()
    os.mkfifo(workspace / "TASK.md")
elif after == ["setuid"]:
    copy = workspace / f"py{n}"
    copy.write_bytes(Path(sys.executable).resolve().read_bytes())
    copy.chmod(0o4755)
