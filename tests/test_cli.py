"""`arbo evaluate` as a user runs it: a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.mujoco
ARBO = [sys.executable, "-m", "arbo_mcp.cli"]


def arbo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*ARBO, *args], capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_evaluate_json_prints_one_candidate_result():
    done = arbo(
        "evaluate", "--task", "reacher", "tasks/reacher/reference_reward.py", "--profile", "quick", "--json"
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["file"] == "reference_reward.py"
    assert result["error"] is None
    assert 0.0 <= result["score"] <= 1.0
    assert {"gpt_reward", "rew_distance", "rew_control", "success_rate"} <= set(result["series"])


def test_a_failed_candidate_exits_zero_and_names_its_failure(tmp_path: Path):
    bad = tmp_path / "bad.py"
    bad.write_text("def compute_reward(state, action):\n    return state['no_such_field'], {}\n")
    done = arbo("evaluate", "--task", "reacher", str(bad), "--profile", "quick")
    assert done.returncode == 0, done.stderr
    assert "failed (exception)" in done.stdout
    assert "KeyError" in done.stdout
    assert 'bad.py", line 2, in compute_reward' in done.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--task", "nope", "tasks/reacher/reference_reward.py"],
            "unknown task 'nope'; registered tasks: ",
        ),
        (["--task", "reacher", "missing.py"], "'missing.py' does not exist"),
        (
            ["--task", "reacher", "tasks/reacher/reference_reward.py", "--profile", "huge"],
            "has profiles quick",
        ),
    ],
)
def test_a_bad_invocation_exits_non_zero_with_a_clear_message(args, message):
    done = arbo("evaluate", *args)
    assert done.returncode == 2
    assert message in done.stderr
