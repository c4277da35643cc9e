"""`arbo run --prune` end to end: real `arbo run` subprocesses, real git, the real oracle on Reacher's
quick profile, whose two checkpoints (1,024 and 2,048 timesteps) give one scoring point to stop at.

The plan (seed 1, N_max 3, budget 5): round 1 trains three copies of the reference reward that differ
only in a dead assignment, so they train alike: the evidence of round 2 is three fully trained
candidates whose curves improved the same, a margin of 0. Round 2 trains a fourth copy and the sparse
reward, which scores 0.0 at the first checkpoint where the reference scores 0.2 (tests/data/recorded,
tests/test_oracle_stopping.py). Both rules must stop the sparse reward there, and nothing else.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from arbo_mcp.experiments.status import read_status
from arbo_mcp.workspace import RunLayout, read_round
from tests.conftest import REFERENCE, ROOT, SPARSE, needs_namespaces, processes_with
from tests.test_host_loop import (
    ARBO_RUN,
    GIT_AGENT,
    SEARCH,
    arbo_run,
    assert_records_agree,
    comparable,
    observations,
    parent_of,
)
from tests.test_oracle_stopping import FAKER

pytestmark = pytest.mark.mujoco

RECORDED = ROOT / "tests" / "data" / "recorded" / "search-reacher-quick-s0.jsonl"
"""`SEARCH` with `GIT_AGENT 3` (tests/test_host_loop.py) as `arbo run` recorded it before --prune existed,
on this machine's pinned stack (another CPU may round differently: record it again there with that
command and copy its host/observations.jsonl here)."""
AGENT = ROOT / "tests" / "prune_agent.py"
PRUNED = ["--task", "reacher", "--profile", "quick", "--seed", "1", "--budget", "5", "--n-max", "3"]
KEY = "success_rate"
STOPPED = "iteration_002/reward2.py"


def copy_of_reference(i: int) -> str:
    """The reference reward with a dead assignment: other code (not a repeat), the same reward."""
    return REFERENCE.replace("    return distance_term", f"    copy = {i}\n    return distance_term")


def plan(second: str) -> dict[int, dict[str, str]]:
    return {
        1: {f"reward{i}.py": copy_of_reference(i) for i in (1, 2, 3)},
        2: {"reward1.py": copy_of_reference(4), "reward2.py": second},
    }


def write_plan(folder: Path, rounds: dict[int, dict[str, str]]) -> Path:
    path = folder / "plan.py"
    path.write_text(f"ROUNDS = {rounds!r}\n")
    return path


def pruned_args(rule: str, runs: Path, run_id: str, plan_file: Path) -> list[str]:
    agent = f"command:{sys.executable} {AGENT} {plan_file}"
    return [*PRUNED, "--prune", rule, "--agent", agent, "--runs-dir", str(runs), "--run-id", run_id]


@pytest.fixture(scope="module")
def searches(tmp_path_factory):
    """A pruned search per (rule, plan), run once for the module."""
    made: dict[tuple[str, str], Path] = {}
    plans = {"honest": plan(SPARSE), "faker": plan(FAKER)}

    def search(rule: str, which: str = "honest") -> Path:
        if (rule, which) not in made:
            runs = tmp_path_factory.mktemp(f"{rule}-{which}")
            done = arbo_run(*pruned_args(rule, runs, "whole", write_plan(runs, plans[which])))
            assert done.returncode == 0, done.stderr
            made[(rule, which)] = runs / "whole"
        return made[(rule, which)]

    return search


def records(run: Path) -> dict[str, dict]:
    return {c["file"]: c for line in observations(run) for c in line["raw"]["candidates"]}


def test_a_search_under_prune_none_is_the_recorded_search_bit_for_bit(tmp_path: Path):
    # The recording was made before the option existed; times, commit hashes and speeds left out.
    done = arbo_run(*SEARCH, "--agent", f"{GIT_AGENT} 3", "--prune", "none", "--runs-dir", str(tmp_path), "--run-id", "none")  # fmt: skip
    assert done.returncode == 0, done.stderr
    recorded = [json.loads(line) for line in RECORDED.read_text().splitlines()]
    assert comparable(observations(tmp_path / "none")) == comparable(recorded)
    assert 'prune = "none"' in (tmp_path / "none" / "run.toml").read_text()


@pytest.mark.parametrize(
    ("rule", "reason"),
    [
        ("median", "best 0 at 50% of training is below the median 0.2 of 3 fully trained candidates by more than the margin 0"),
        ("halving", "best 0 at 50% of training is below the halving cut 0.2 (the 1 best of 2 go on) by more than the margin 0"),
    ],
)  # fmt: skip
def test_a_pruned_search_stops_the_clearly_worse_candidate_which_never_becomes_the_incumbent(
    searches, rule: str, reason: str
):
    run = searches(rule)
    found = records(run)
    stopped = found.pop(STOPPED)
    assert (stopped["stopped_at"], stopped["stop_rule"], stopped["stop_reason"]) == (1024, rule, reason)
    assert stopped["trained"] == stopped["timesteps"] == 1024
    assert stopped["series"][KEY] == {"timesteps": [1024], "values": [0.0]}
    assert stopped["score"] == 0.0
    assert stopped["cpu_seconds"] > 0
    for record in found.values():  # the copies of the reference: not stopped, trained to the end
        assert (record["stopped_at"], record["stop_rule"], record["trained"]) == (None, None, 2048)
        assert record["series"][KEY]["timesteps"] == [1024, 2048]
        assert record["series"][KEY]["values"][0] == 0.2
    first, second = observations(run)
    assert first["decision"] == "accepted"
    assert second["reward"] == found["iteration_002/reward1.py"]["score"]  # the fully trained one's
    assert second["decision"] == "rejected"
    incumbent = read_round(RunLayout(run)).incumbent
    assert incumbent.file.startswith("iteration_001/")
    assert_records_agree(run)


def test_the_search_says_what_it_trained_and_how_many_stopped(searches):
    run = searches("median")
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "summary", str(run), "--json"],
        capture_output=True, text=True, cwd=ROOT, check=True,
    )  # fmt: skip
    summary = json.loads(done.stdout)
    assert (summary["prune"], summary["stopped"], summary["train_unit"]) == ("median", 1, "timesteps")
    assert summary["trained"] == 4 * 2048 + 1024
    assert summary["cpu_seconds"] == pytest.approx(sum(c["cpu_seconds"] for c in records(run).values()))
    table = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "summary", str(run)], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout  # fmt: skip
    assert "trained 9,216 timesteps (1 stopped early)" in table


@needs_namespaces  # without them a same-user reward can spoil any checkpoint (an internal failure then)
def test_a_candidate_printing_fake_scores_and_writing_files_is_stopped_as_its_oracle_scores_say(searches):
    # The faker is the sparse reward plus fake score, checkpoint and gate-answer lines on its stdout and
    # stderr and in every file it can reach: it stops exactly where its honest twin stops, for the same
    # reason, and nothing else in the search changes.
    honest, faker = records(searches("halving")), records(searches("halving", "faker"))
    twin, fake = honest.pop(STOPPED), faker.pop(STOPPED)
    assert '"event": "scored", "timesteps": 1024, "value": 1.0' in fake["train_log"]  # it did print them
    for field in ("series", "score", "stopped_at", "stop_rule", "stop_reason", "trained", "best_checkpoint"):
        assert fake[field] == twin[field], field
    assert comparable(list(faker.values())) == comparable(list(honest.values()))


@pytest.mark.e2e
def test_a_pruned_search_killed_mid_round_resumes_to_the_uninterrupted_runs_result(tmp_path: Path, searches):
    whole = searches("halving")
    plan_file = write_plan(tmp_path, plan(SPARSE))
    # The oracle's work folders land here (evaluate's mkdtemp), so the test can watch the checkpoints;
    # outside tmp_path, whose folders the reward worker's unprivileged user cannot enter.
    scratch = Path(tempfile.mkdtemp(prefix="arbo-test-prune-"))
    scratch.chmod(0o711)
    host = subprocess.Popen(
        [*ARBO_RUN, *pruned_args("halving", tmp_path, "crash", plan_file)],
        cwd=ROOT,
        env={**os.environ, "TMPDIR": str(scratch)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    run = tmp_path / "crash"

    def checkpoints() -> list[Path]:
        return list(scratch.glob("arbo-eval-*/checkpoints/step_*.pt"))

    deadline = time.monotonic() + 300
    try:
        # Round 2 (the one that stops a candidate) has its commit checked and a learner has saved its
        # first checkpoint: the rung is reached or about to be, and the round's evaluation is not done.
        while not (("commit_validated", 2) in events(run) and checkpoints()):
            assert time.monotonic() < deadline, "round 2 wrote no checkpoint within 300 s"
            assert host.poll() is None
            time.sleep(0.002)
        learners = [pid for pid in processes_with("oracle.learner") if parent_of(pid) == host.pid]
        for pid in learners:
            os.kill(pid, signal.SIGSTOP)  # this host's learners only, never another run's
        assert ("evaluation_done", 2) not in events(run)
    finally:
        os.killpg(host.pid, signal.SIGKILL)  # the host and its learners, stopped ones included
        host.wait()
        shutil.rmtree(scratch, ignore_errors=True)
    assert ("evaluation_done", 2) not in events(run)
    done = arbo_run("--resume", str(run))
    assert done.returncode == 0, done.stderr
    assert comparable(observations(run)) == comparable(observations(whole))
    assert records(run)[STOPPED]["stopped_at"] == 1024
    assert [e for e in events(run) if e[0] == "evaluation_done"] == [
        ("evaluation_done", 1),
        ("evaluation_done", 2),
    ]
    assert_records_agree(run)


def events(run: Path) -> list[tuple[str, int]]:
    """(event, round) of each whole line of the run's journal (the host may be writing the last one)."""
    path = run / "host" / "journal.jsonl"
    if not path.exists():
        return []
    found = []
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            continue
        found.append((entry["event"], entry["round"]))
    return found


def test_resume_refuses_another_stopping_rule_and_changes_nothing(searches):
    run = searches("median")
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    done = arbo_run("--resume", str(run), "--prune", "halving", timeout=120)
    assert done.returncode == 2, done.stderr
    message = " ".join(done.stderr.split())
    assert "--prune halving differs from this run's --prune median" in message
    assert "Resume without --prune, or start a new run with --prune halving" in message
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_a_training_budget_ends_the_search_before_the_round_that_would_open_past_it(tmp_path: Path):
    # 2,048 timesteps a candidate, one candidate a round: round 1 leaves 2,048 < 3,000 spent, so round 2
    # opens; after it 4,096 >= 3,000, and no third round opens although 3 of the 5 samples are left.
    done = arbo_run(
        *SEARCH[:4], "--budget", "5", "--n-max", "1", "--train-budget", "3000",
        "--agent", f"{GIT_AGENT} 1", "--runs-dir", str(tmp_path), "--run-id", "trained",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = tmp_path / "trained"
    assert [o["samples_used"] for o in observations(run)] == [1, 2]
    assert "trained 4,096/3,000 timesteps" in done.stdout
    final = read_round(RunLayout(run))
    assert (final.state, final.trained_used, final.train_max) == ("done", 4096, 3000)
    assert read_status("a/reacher-s0", run, "a", "reacher", 0).finished
    assert_records_agree(run)
