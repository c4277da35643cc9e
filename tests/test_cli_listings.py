"""The CLI's listings read whole through a pipe and in a narrow terminal, and each has --json."""

from __future__ import annotations

import io
import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console
from rich.text import Text

import tasks
from arbo_mcp.host.tables import listing, print_table
from arbo_mcp.workspace import ObservationLog, RunLayout, WorkspaceRepo
from tests.conftest import ROOT

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]


def arbo(*args: str) -> subprocess.CompletedProcess:
    # stdout is a pipe here, as in `arbo tasks | cat`.
    return subprocess.run([*ARBO, *args], capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_arbo_tasks_through_a_pipe_prints_every_task_id_whole_and_no_padding():
    done = arbo("tasks")
    assert done.returncode == 0, done.stderr
    first_words = [line.split()[0] for line in done.stdout.splitlines()[2:] if line.strip()]
    assert first_words == tasks.registered()
    assert "…" not in done.stdout
    assert all(line == line.rstrip() for line in done.stdout.splitlines())


def test_arbo_tasks_json_lists_every_task_with_its_metric_and_profiles():
    done = arbo("tasks", "--json")
    assert done.returncode == 0, done.stderr
    listed = json.loads(done.stdout)
    assert [t["id"] for t in listed] == tasks.registered()
    reacher = next(t for t in listed if t["id"] == "reacher")
    assert reacher["metric"]["key"] == "success_rate"
    assert (
        reacher["profiles"]["standard"]["timesteps"]
        == tasks.make("reacher").spec.profile("standard").timesteps
    )
    assert {t["budget_unit"] for t in listed} == {"timesteps", "episodes"}


def test_a_terminal_narrower_than_the_table_gets_one_block_per_row_with_every_cell_whole():
    rows = [
        ["traffic-ingolstadt7", "negative_delay", "quick 1, standard 100"],
        ["reacher", "success_rate", "-"],
    ]
    screen = io.StringIO()
    print_table(
        listing("task", "metric", "profiles", rows=rows), Console(file=screen, force_terminal=True, width=40)
    )
    lines = Text.from_ansi(screen.getvalue()).plain.splitlines()
    assert lines[0] == "traffic-ingolstadt7"
    assert "  metric: negative_delay" in lines
    assert "  profiles: quick 1, standard 100" in lines
    assert "reacher" in lines
    assert max(map(len, lines)) <= 40


def test_a_terminal_wide_enough_gets_the_table():
    rows = [["traffic-ingolstadt7", "negative_delay"]]
    screen = io.StringIO()
    print_table(listing("task", "metric", rows=rows), Console(file=screen, force_terminal=True, width=120))
    assert "traffic-ingolstadt7   negative_delay" in screen.getvalue()


@pytest.mark.mujoco
def test_arbo_summary_lists_the_rounds_and_prints_the_command_that_takes_the_incumbent_out(
    finished_run: Path,
):
    done = arbo("summary", str(finished_run))
    assert done.returncode == 0, done.stderr
    observations = ObservationLog(RunLayout(finished_run).observations).read()
    body = done.stdout.splitlines()
    assert [line.split()[0] for line in body[2 : 2 + len(observations)]] == [
        str(o.round) for o in observations
    ]
    assert "incumbent: iteration_" in done.stdout
    command = next(line for line in body if line.startswith("take it out: ")).removeprefix("take it out: ")
    extracted = subprocess.run(shlex.split(command), capture_output=True, text=True, check=True).stdout

    summary = json.loads(arbo("summary", str(finished_run), "--json").stdout)
    incumbent = summary["incumbent"]
    with WorkspaceRepo(RunLayout(finished_run)) as repo:
        assert extracted == repo.read_file_at(incumbent["commit"], incumbent["file"])
    assert incumbent["extract"] == command
    assert [r["round"] for r in summary["rounds"]] == [o.round for o in observations]
    assert [r["reward"] for r in summary["rounds"]] == [o.reward for o in observations]
    candidate = summary["rounds"][0]["candidates"][0]
    assert {"file", "score", "error", "code_sha"} <= set(candidate)
    assert "series" not in candidate
    assert summary["samples_used"] == observations[-1].samples_used


def test_arbo_summary_of_a_folder_that_is_not_a_run_says_what_to_give(tmp_path: Path):
    done = arbo("summary", str(tmp_path), "--runs-dir", str(tmp_path))
    assert done.returncode == 2
    assert "is not a run directory" in done.stderr
    assert "give the run's folder" in done.stderr
