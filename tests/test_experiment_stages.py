"""An experiment's stages besides its searches, as a user runs them: the reference points that are a
fixed controller (a traffic network's fixed-time programmes, the grid's do-nothing operator), and the
validation of each finished run's incumbent on seeds no search used. Real `arbo experiment run` on the
tiny traffic network's quick profile (seconds per training), real SUMO, real training."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from rich.console import Console

import tasks
from arbo_mcp.experiments.controllers import controller_result
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.reference_points import Baseline
from arbo_mcp.experiments.runner import measure
from arbo_mcp.experiments.signing import read_reference_point
from arbo_mcp.experiments.validation import read_validation
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.host.validate import validation_path
from arbo_mcp.workspace import RunLayout, read_observations
from tests.conftest import ROOT

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]
TASK = "traffic-tiny"
SPEC = f"""
name = "stages"
task = "{TASK}"
seeds = [0]
validate_seeds = [3, 4]
profile = "quick"
budget = 1
n_max = 1
no_rerun = true

[arms.scripted]
agent = "scripted"
"""


def arbo(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([*ARBO, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def fixed_time_by_hand(seed: int, episodes: int) -> list[float]:
    """The fixed-time programmes on the SUMO seeds of the training episodes, computed here from the
    simulator's tripinfo files (tasks/traffic/simulation.py draws episode k's seed this way)."""
    from tasks.traffic.simulation import fixed_time_tripinfo

    task = tasks.make(TASK)
    with tempfile.TemporaryDirectory() as tmp:
        return [
            task.episode_metric(
                fixed_time_tripinfo(task.network, (seed * 100_003 + k) % 2**31, Path(tmp) / f"{k}.xml")
            )
            for k in range(episodes)
        ]


@pytest.mark.sumo
@pytest.mark.timeout(1800)  # about 20 s on a quiet 2-core machine; the bound is for a saturated one
def test_a_traffic_experiment_measures_its_fixed_time_point_and_validates_its_incumbent(tmp_path: Path):
    spec = tmp_path / "stages.toml"
    spec.write_text(SPEC)
    experiments = tmp_path / "experiments"
    layout = ExperimentLayout(experiments / "stages")
    run = layout.run_root(f"scripted/{TASK}-s0")

    done = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), "--parallel", "1")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "all 1 runs finished and validated" in done.stderr
    # Off a terminal the live table never draws: a timestamped line says each change instead, once.
    progress = re.findall(r"^\d\d:\d\d:\d\d (experiment stages: .*)$", done.stderr, re.M)
    assert any(
        line.startswith("experiment stages: 0/1 runs finished, 0/1 validated, 1 running") for line in progress
    ), done.stderr[-3000:]
    assert any(
        line.startswith("experiment stages: 1/1 runs finished, 1/1 validated, 0 running") for line in progress
    )
    assert len(progress) == len(set(progress))
    assert re.search(
        r"^\d\d:\d\d:\d\d baselines: .*fixed_time traffic-tiny-s0 \(quick\): finished", done.stderr, re.M
    )

    # The fixed-time point: kept signed like the others, its score the best of the training episodes'.
    point = Baseline(TASK, "quick", "fixed_time", 0)
    record = read_reference_point(layout, point)
    assert record is not None
    assert record.ok
    episodes = tasks.make(TASK).spec.profile("quick").episodes
    by_hand = fixed_time_by_hand(0, episodes)
    assert record.series["negative_delay"].values == pytest.approx(by_hand)
    assert record.score == pytest.approx(max(by_hand))
    assert layout.baseline(TASK, "quick", "fixed_time", 0).name == "fixed_time-s0.json"

    # The validation: the run's incumbent, retrained on the validation seeds, signed with the run's key.
    config = read_run_toml(RunLayout(run).run_toml)
    validation = read_validation(RunLayout(run), config)
    assert validation is not None
    assert [s.seed for s in validation.seeds] == [3, 4]
    best = max(
        (c for o in read_observations(RunLayout(run).observations) for c in o.raw.candidates if c.ok),
        key=lambda c: c.score,
    )
    assert (validation.incumbent.code_sha, validation.incumbent.search_score) == (best.code_sha, best.score)
    assert validation.scored == 2
    assert not any(s.cached for s in validation.seeds)

    status = json.loads(arbo("experiment", "status", "--json", str(layout.root)).stdout)
    [row] = status["runs"]
    assert row["validation"]["state"] == "validated"
    assert row["validation"]["mean"] == pytest.approx(validation.mean)
    shown = {b["reward"]: b for b in status["baselines"]}
    assert set(shown) == {"reference", "fixed_time"}
    assert shown["fixed_time"]["score"] == pytest.approx(record.score)

    # The report reads both: the fixed-time programme is the second point, the validated score the headline.
    reported = arbo("report", str(layout.root), "--no-measure-baselines", timeout=300)
    assert reported.returncode == 0, reported.stderr
    tables = json.loads((layout.report / "tables.json").read_text())[TASK]
    assert {row[0]: row[-1] for row in tables["baselines"]["rows"]}["fixed_time"] == f"{record.score:.3f}"
    assert "fixed-time programme" in tables["ablation"]["title"]
    assert tables["scores"]["title"].endswith("headline score: validated")

    # A stopped validation resumes seed by seed: with its record gone (as a validation killed before it
    # wrote one leaves it), running the experiment again retrains nothing: both seeds come from the cache.
    path = validation_path(RunLayout(run))
    path.unlink()
    again = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    resumed = read_validation(RunLayout(run), config)
    assert [s.cached for s in resumed.seeds] == [True, True]
    assert [s.score for s in resumed.seeds] == [s.score for s in validation.seeds]

    # A record that does not verify is never overwritten: the runner stops naming it.
    forged = path.read_text().replace(f'"mean":{resumed.mean!r}', '"mean":0.0')
    assert forged != path.read_text()
    path.write_text(forged)
    refused = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), timeout=600)
    assert refused.returncode == 1
    assert f"validation scripted/{TASK}-s0 failed" in refused.stderr
    assert "does not verify under its key" in refused.stderr
    assert path.read_text() == forged


@pytest.mark.grid
def test_the_grids_do_nothing_point_is_measured_by_the_runners_launcher_and_kept_signed(tmp_path: Path):
    layout = ExperimentLayout(tmp_path)
    point = Baseline("grid_case14", "quick", "do_nothing", 0)
    assert measure(layout, [(point, None)], Console(file=io.StringIO())) == []
    record = read_reference_point(layout, point)
    spec = tasks.make("grid_case14").spec
    assert record is not None
    assert record.ok
    # The competition score's zero is the do-nothing operator, on the scorer's held-out windows.
    seeds = [spec.metric.seed_base + i for i in range(spec.profile("quick").eval_episodes)]
    assert record.score == tasks.make("grid_case14").do_nothing_score(seeds)
    assert record.series[spec.metric.key].values == [record.score]


def test_a_task_without_the_controller_is_refused_with_a_sentence():
    with pytest.raises(ValueError, match="reacher has no fixed-time reference point"):
        controller_result("fixed_time", "reacher", "quick", 0)
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.experiments.controllers", "do_nothing", "--task", "reacher"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stderr.strip().endswith("reacher has no do-nothing reference point")
