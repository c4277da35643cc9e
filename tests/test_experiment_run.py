"""`arbo experiment run` end to end as a user runs it: 4 arms x 2 seeds on Reacher's quick profile, real
hosts, the real oracle and a real Chat Completions stand-in, each finished run's incumbent validated on
a seed no search used; SIGKILLed half-way (some runs finished, one mid-round), resumed, then reported,
and the report's numbers recomputed by hand from the logs and the validation records."""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arbo_mcp.experiments.launch import lock_is_held
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.validation import read_validation
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.workspace import ObservationLog, RunLayout
from tests.conftest import ROOT, processes_with
from tests.test_openai_agent import KEY, KEY_VAR, MODEL

pytestmark = [pytest.mark.mujoco, pytest.mark.e2e]

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]
ARMS = ("scripted", "openai", "no-observations", "iid")
SEEDS = (0, 1)
VALIDATE = (2,)
BUDGET = 1


def spec_text(url: str) -> str:
    # The third arm is `openai` with the history ablated to the bounded context; the fourth the IID
    # control, `openai` shown nothing of any earlier round.
    return f"""
name = "e2e"
task = "reacher"
seeds = [0, 1]
validate_seeds = [2]
profile = "quick"
budget = {BUDGET}
n_max = 1
no_rerun = true

[arms.scripted]
agent = "scripted"

[arms.openai]
agent = "openai"
model = "{MODEL}"
base_url = "{url}"
api_key_env = "{KEY_VAR}"

[arms.no-observations]
agent = "openai"
model = "{MODEL}"
base_url = "{url}"
api_key_env = "{KEY_VAR}"
history = "no-observations"

[arms.iid]
agent = "openai"
model = "{MODEL}"
base_url = "{url}"
api_key_env = "{KEY_VAR}"
history = "none"
"""


def lines(run: Path) -> list[dict]:
    path = run / "host" / "observations.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def wait_for(condition, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {seconds:g} s waiting for {what}"
        time.sleep(0.2)


def hosts_in(folder: Path) -> list[int]:
    """Pids of `arbo` hosts (not their agents) working on runs in `folder`."""
    found = []
    for pid in processes_with(str(folder)):
        try:
            if b"arbo_mcp.cli" in Path(f"/proc/{pid}/cmdline").read_bytes():
                found.append(pid)
        except OSError:
            pass
    return found


def md_table(report: str, title_start: str) -> dict[str, list[str]]:
    """The rows of the report.md table whose title starts with `title_start`, by first cell."""
    block = report.split(f"### {title_start}", 1)[1].split("\n### ", 1)[0]
    rows = [line for line in block.splitlines() if line.startswith("| ")][2:]
    cells = [[c.strip() for c in row.strip("|").split(" | ")] for row in rows]
    return {c[0]: c[1:] for c in cells}


@pytest.mark.timeout(3600)  # minutes on a quiet 2-core machine; the bound is for a saturated one
def test_an_experiment_killed_half_way_resumes_to_the_end_and_its_report_matches_the_logs(
    tmp_path: Path, chat_server
):
    server = chat_server()
    spec = tmp_path / "e2e.toml"
    spec.write_text(spec_text(server.url))
    experiments = tmp_path / "experiments"
    layout = ExperimentLayout(experiments / "e2e")
    runs = {(arm, seed): layout.run_root(f"{arm}/reacher-s{seed}") for arm in ARMS for seed in SEEDS}
    command = [
        *ARBO,
        "experiment",
        "run",
        str(spec),
        "--experiments-dir",
        str(experiments),
        "--parallel",
        "2",
    ]
    env = {**os.environ, KEY_VAR: KEY}

    output = open(tmp_path / "first-runner.log", "wb")  # noqa: SIM115 (closed below, after the kill)
    first = subprocess.Popen(command, cwd=ROOT, env=env, stdout=output, stderr=subprocess.STDOUT)
    try:
        wait_for(layout.lock.exists, 60, "the runner to take its lock")
        second = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert second.returncode == 1
        assert "another `arbo experiment run`" in second.stderr

        # Half-way: a run has finished and another is in the middle of its round (or yet to start).
        def half_way() -> bool:
            done = [r for r in runs.values() if len(lines(r)) == BUDGET]
            return bool(done) and len(done) < len(runs)

        wait_for(half_way, 1500, "a run to finish")  # wide: the shared machine runs at a load of 15-20
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
        output.close()

    # No host outlives the runner: each died with it (PR_SET_PDEATHSIG), and every lock is free.
    wait_for(lambda: not hosts_in(layout.runs), 30, "the killed runner's hosts to die")
    # (A killed process's files close a moment after it leaves the process table: wait on the locks too.)
    wait_for(lambda: not any(lock_is_held(lock) for lock in layout.locks.glob("*.lock")), 30, "the locks")
    # What the killed runner left, once nothing of it runs any more.
    before = {key: (r / "host" / "observations.jsonl").read_bytes() for key, r in runs.items() if lines(r)}
    logs = {key: layout.run_log(f"{key[0]}/reacher-s{key[1]}").read_bytes() for key in before}
    mid_round = [key for key, r in runs.items() if (r / "host" / "journal.jsonl").exists() and not lines(r)]
    unfinished = [key for key, r in runs.items() if len(lines(r)) < BUDGET]
    assert unfinished, "the kill came after every run had finished"

    again = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"all {len(runs)} runs finished and validated" in again.stderr

    for key, root in runs.items():
        observed = lines(root)
        assert [o["samples_used"] for o in observed] == [1], key
        # The arm's switch reached its runs: frozen in run.toml, and no observation mirror in the workspace.
        history = {"no-observations": "no-observations", "iid": "none"}.get(key[0], "full")
        assert f'history = "{history}"' in (root / "run.toml").read_text(), key
        mirrored = (root / "workspace" / ".arbo_history" / "observations.jsonl").exists()
        assert mirrored == (history == "full"), key
        # The IID control's rounds are kept by the host, outside the workspace the agent sees.
        assert (root / "host" / "rounds.git" / "refs" / "rounds").is_dir() == (key[0] == "iid"), key
        ObservationLog(root / "host" / "observations.jsonl").verify()
        log = (root / "host" / "observations.jsonl").read_bytes()
        if key in before:  # resumed, never replayed: what was there is still there, unchanged
            assert log.startswith(before[key]), key
    # A run killed mid-round was resumed, not started again: its journal opened round 1 once.
    for key in mid_round:
        journal = (runs[key] / "host" / "journal.jsonl").read_text().splitlines()
        assert sum(json.loads(e)["event"] == "round_opened" for e in journal) == 1, key
    # A run that had finished was skipped: its host was not started again (its log has nothing new).
    for key, raw in before.items():
        if raw.count(b"\n") == BUDGET:
            assert layout.run_log(f"{key[0]}/reacher-s{key[1]}").read_bytes() == logs[key]

    status = subprocess.run(
        [*ARBO, "experiment", "status", str(layout.root)], cwd=ROOT, capture_output=True, text=True
    )
    assert status.returncode == 0, status.stderr
    assert f"{len(runs)}/{len(runs)} runs finished" in status.stdout
    assert status.stdout.count("finished") >= len(runs)
    listed = subprocess.run(
        [*ARBO, "experiment", "status", "--json", str(layout.root)], cwd=ROOT, capture_output=True, text=True
    )
    assert listed.returncode == 0, listed.stderr
    listing = json.loads(listed.stdout)
    assert listing["finished"] == len(runs)
    assert not listing["runner_alive"]
    assert {(r["arm"], r["seed"]) for r in listing["runs"]} == set(runs)
    for row in listing["runs"]:
        assert row["finished"], row
        assert row["samples"] == row["budget"] == BUDGET, row
        observed = lines(runs[(row["arm"], row["seed"])])
        scores = [c["score"] for o in observed for c in o["raw"]["candidates"] if c["error"] is None]
        assert row["best"] == (max(scores) if scores else None), row
    # Each run's validation: its incumbent as it stands, on the validation seed, signed with the run's key.
    validated = {}
    for row in listing["runs"]:
        root = runs[(row["arm"], row["seed"])]
        record = read_validation(RunLayout(root), read_run_toml(root / "run.toml"))
        assert record is not None, root
        assert [s.seed for s in record.seeds] == list(VALIDATE)
        scored = [c for o in lines(root) for c in o["raw"]["candidates"] if c["error"] is None]
        best = max(scored, key=lambda c: c["score"])
        assert (record.incumbent.code_sha, record.incumbent.search_score) == (best["code_sha"], best["score"])
        assert row["validation"]["state"] == "validated", row
        assert row["validation"]["mean"] == record.mean
        validated[(row["arm"], row["seed"])] = record.mean
    for baseline in listing["baselines"]:
        assert baseline["state"] in {"measured", "failed", "measuring", "not_measured_yet"}, baseline
        assert ("score" in baseline) == (baseline["state"] == "measured"), baseline

    done = subprocess.run(
        [*ARBO, "report", str(layout.root)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    report = (layout.report / "report.md").read_text()
    html = (layout.report / "report.html").read_text()
    pngs = sorted(layout.report.glob("*.png"))
    assert [p.name for p in pngs] == [
        "best-by-training-reacher.png",
        "best-so-far-reacher.png",
        "final-best-reacher.png",
        "interval-estimates-reacher.png",
        "performance-profile-reacher.png",
        "training-curves-reacher.png",
    ]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert html.count("data:image/png;base64,") == 6
    assert 'src="best-so-far' not in html

    # The per-arm table: one row per arm, by its name, the mean over seeds of the final best to 3 decimals,
    # recomputed here from the raw log lines.
    final = md_table(report, "Final best score")
    assert list(final) == list(ARMS)
    for arm in ARMS:
        bests = [
            max(
                c["score"]
                for o in lines(runs[(arm, s)])
                for c in o["raw"]["candidates"]
                if c["error"] is None
            )
            for s in SEEDS
        ]
        assert final[arm][2] == f"{statistics.mean(bests):.3f}", arm
        assert final[arm][3] == f"{statistics.stdev(bests):.3f}", arm

    # The headline is the validated score: every run that scored has a validation, recomputed here per arm.
    scores = md_table(report, "IQM per arm")
    assert "headline score: validated" in report
    for arm in ARMS:
        assert scores[arm][3] == f"{len(SEEDS)}/{len(SEEDS)}", arm
        assert scores[arm][4] == f"{statistics.mean(validated[(arm, s)] for s in SEEDS):.3f}", arm

    # The reference line is the shipped reference reward's `arbo evaluate` result at the same seeds.
    reference = [
        json.loads(layout.baseline("reacher", "quick", "reference", s).read_text())["score"] for s in SEEDS
    ]
    assert (
        md_table(report, "The task's shipped rewards")["reference"][-1] == f"{statistics.mean(reference):.3f}"
    )

    # Tokens per attempted candidate of the openai arm: what the stand-in served, over its candidates.
    tokens = md_table(report, "Tokens")
    attempted = sum(len(o["raw"]["candidates"]) for s in SEEDS for o in lines(runs[("openai", s)]))
    spent = sum(
        o["tokens"]["prompt_tokens"] + o["tokens"]["completion_tokens"]
        for s in SEEDS
        for o in lines(runs[("openai", s)])
    )
    assert tokens["openai"][-1] == f"{spent / attempted:,.0f}"
    assert tokens["scripted"][-1] == "n/a"

    # Run directories given one by one: runs of one configuration over seeds form one arm.
    alone = subprocess.run(
        [
            *ARBO,
            "report",
            str(runs["scripted", 0]),
            str(runs["scripted", 1]),
            "--out",
            str(tmp_path / "r"),
            "--no-measure-baselines",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert alone.returncode == 0, alone.stderr
    grouped = md_table((tmp_path / "r" / "report.md").read_text(), "Final best score")
    assert list(grouped) == ["scripted"]
    assert grouped["scripted"][2] == final["scripted"][2]
