"""`arbo validate`: a real finished search (scripted proposer, Reacher quick), retrained on two seeds."""

from __future__ import annotations

import json
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import pytest
from click.testing import CliRunner

import oracle
from arbo_mcp.cli.validate import validate
from arbo_mcp.host.loop import create_run
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.host.validate import (
    NoIncumbentError,
    SeedsSpecError,
    find_incumbent,
    parse_seeds,
)
from arbo_mcp.workspace import ObservationLog, RunLayout, WorkspaceRepo, read_round
from tests.conftest import ROOT

ARBO_VALIDATE = [sys.executable, "-m", "arbo_mcp.cli", "validate"]


def arbo(argv: list[str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*argv, *args], capture_output=True, text=True, timeout=240, cwd=ROOT)


@pytest.fixture
def empty_run(tmp_path: Path) -> Path:
    config = RunConfig(
        run_id="empty",
        task="reacher",
        profile="quick",
        budget=2,
        max_attempts=2,
        n_max=2,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    return create_run(tmp_path, config).root


@pytest.mark.e2e
@pytest.mark.mujoco
def test_validate_retrains_the_incumbent_from_its_commit_on_each_seed(finished_run: Path):
    done = arbo(ARBO_VALIDATE, str(finished_run), "--seeds", "1-2")
    assert done.returncode == 0, done.stderr
    report = json.loads((finished_run / "host" / "validation.json").read_text())

    published = read_round(RunLayout(finished_run)).incumbent
    assert published is not None
    incumbent = report["incumbent"]
    assert (incumbent["file"], incumbent["commit"], incumbent["search_score"]) == (
        published.file,
        published.commit,
        published.score,
    )
    assert incumbent["search_seed"] == 0
    with WorkspaceRepo(RunLayout(finished_run)) as repo:
        code = repo.read_file_at(incumbent["commit"], incumbent["file"])
    assert incumbent["code_sha"] == oracle.code_sha(code)

    assert [s["seed"] for s in report["seeds"]] == [1, 2]
    scores = [s["score"] for s in report["seeds"]]
    assert all(s["error"] is None for s in report["seeds"]), report["seeds"]
    assert all(isinstance(x, float) and 0.0 <= x <= 1.0 for x in scores)
    assert all(s["seconds"] > 0 for s in report["seeds"])
    assert report["scored"] == 2
    assert report["failed"] == []
    assert report["mean"] == pytest.approx(sum(scores) / 2)
    assert report["min"] == min(scores)
    assert report["max"] == max(scores)
    assert report["std"] == pytest.approx(abs(scores[0] - scores[1]) / 2**0.5)
    assert (report["task"], report["profile"], report["metric"]) == ("reacher", "quick", "success_rate")
    assert "seed" in done.stdout
    assert "mean" in done.stdout


@pytest.mark.e2e
@pytest.mark.mujoco
def test_validate_json_prints_the_result_it_writes(finished_run: Path):
    done = arbo(ARBO_VALIDATE, str(finished_run), "--seeds", "3", "--json")
    assert done.returncode == 0, done.stderr
    printed = json.loads(done.stdout)
    written = json.loads((finished_run / "host" / "validation.json").read_text())
    assert len(written.pop("mac")) == 64  # signed with the run's key, for `arbo report`
    assert printed == written
    assert [s["seed"] for s in printed["seeds"]] == [3]


@pytest.mark.parametrize(
    ("spec", "seeds"),
    [
        ("1-5", [1, 2, 3, 4, 5]),
        ("1,3,7", [1, 3, 7]),
        ("4", [4]),
        ("0-2, 9", [0, 1, 2, 9]),
        (" 3 - 3 ", [3]),
        ("7,2", [7, 2]),
    ],
)
def test_seeds_spec_accepts_ranges_and_lists(spec: str, seeds: list[int]):
    assert parse_seeds(spec) == seeds


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("", "no seeds"),
        ("5-1", "empty"),
        ("1,,2", "not a seed"),
        ("a-b", "not a seed"),
        ("-1", "not a seed"),
        ("1.5", "not a seed"),
        ("1-3,2", "twice"),
        ("0-100000", "more than"),
    ],
)
def test_a_bad_seeds_spec_is_refused_with_a_reason(spec: str, says: str):
    with pytest.raises(SeedsSpecError, match=says):
        parse_seeds(spec)


def test_the_command_refuses_a_bad_seeds_spec(empty_run: Path):
    result = CliRunner().invoke(validate, [str(empty_run), "--seeds", "2-1"])
    assert result.exit_code == 2
    assert "--seeds" in result.output
    assert "empty" in result.output


def test_the_command_refuses_a_folder_that_is_not_a_run(tmp_path: Path):
    result = CliRunner().invoke(validate, [str(tmp_path), "--runs-dir", str(tmp_path)])
    assert result.exit_code == 2
    assert "not a run directory" in result.output


def test_a_run_without_an_incumbent_says_to_run_arbo_run_first(empty_run: Path):
    assert len(ObservationLog(RunLayout(empty_run).observations)) == 0
    with pytest.raises(NoIncumbentError):
        find_incumbent(RunLayout(empty_run))
    result = CliRunner().invoke(validate, [str(empty_run), "--seeds", "1-2"])
    assert result.exit_code == 1
    assert "no incumbent yet" in result.output
    assert "arbo run" in result.output
    assert not (empty_run / "host" / "validation.json").exists()
