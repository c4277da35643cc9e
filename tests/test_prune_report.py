"""What pruned searches cost, as the report and `arbo experiment status` read it from the logs alone
(no training): training spent and CPU-hours per run and per arm, best so far against training."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from arbo_mcp.cli import main as arbo
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.report import write_report
from arbo_mcp.experiments.report.data import load
from tests.test_experiment_report import candidate, make_run, tables

FULL = 2048  # Reacher's quick profile


def spent(file: str, score: float, cpu: float, stopped_at: int | None = None) -> dict:
    """A candidate that cost `cpu` seconds and trained its profile, or up to `stopped_at`."""
    record = candidate(file, score) | {
        "trained": FULL if stopped_at is None else stopped_at,
        "cpu_seconds": cpu,
    }
    if stopped_at is not None:
        record |= {"stopped_at": stopped_at, "stop_rule": "median", "stop_reason": "below the median"}
    return record


@pytest.fixture
def experiment(tmp_path: Path) -> ExperimentLayout:
    layout = ExperimentLayout(tmp_path / "exp")
    layout.root.mkdir()
    layout.spec.write_text(
        'name = "exp"\ntask = "reacher"\nseeds = [0, 1]\nprofile = "quick"\nbudget = 4\n'
        '[arms.none]\n[arms.median]\nprune = "median"\n'
    )
    layout.plan.write_text("{}")
    s = spent
    for seed in (0, 1):
        make_run(layout.run_root(f"none/reacher-s{seed}"), seed, [[s("r1", 0.3, 3600), s("r2", 0.5, 3600)], [s("r3", 0.6, 3600), s("r4", 0.2, 3600)]])  # fmt: skip
    # The median arm: seed 0 stopped its best-looking candidate (0.9 on a partial curve), which is no best.
    make_run(layout.run_root("median/reacher-s0"), 0, [[s("r1", 0.3, 3600), s("r2", 0.5, 3600)], [s("r3", 0.4, 3600), s("r4", 0.9, 1800, 1024)]])  # fmt: skip
    make_run(layout.run_root("median/reacher-s1"), 1, [[s("r1", 0.7, 3600), s("r2", 0.1, 900, 512)], [s("r3", 0.2, 1800, 1024), s("r4", 0.6, 3600)]])  # fmt: skip
    return layout


def test_the_cost_table_sums_each_arms_training_and_cpu_hours_from_the_records(experiment):
    write_report([experiment.root], measure_baselines=False)
    cost = tables(experiment)["cost"]
    assert cost["none"] == ["2", f"{8 * FULL:,}", "0 of 8", f"{4 * FULL:,}", "1.00", "8.00", "4.00"]
    trained = 5 * FULL + 1024 + 512 + 1024
    assert cost["median"] == [
        "2", f"{trained:,}", "3 of 8", f"{trained / 2:,.0f}", f"{trained / (8 * FULL):.2f}",
        f"{(5 * 3600 + 1800 + 900 + 1800) / 3600:.2f}", f"{(5 * 3600 + 1800 + 900 + 1800) / 7200:.2f}",
    ]  # fmt: skip
    assert (experiment.report / "best-by-training-reacher.png").stat().st_size > 0


def test_a_stopped_candidate_is_never_a_runs_best_nor_its_best_so_far(experiment):
    inputs, _ = load([experiment.root])
    median = {r.seed: r for r in next(a for a in inputs.arms if a.name == "median").runs}
    assert median[0].final_best() == 0.5
    assert median[0].best_after_rounds() == [(2, 0.5), (4, 0.5)]
    assert median[0].best_after_training() == [(2 * FULL, 0.5), (3 * FULL + 1024, 0.5)]
    assert median[1].best_after_training() == [(FULL + 512, 0.7), (2 * FULL + 512 + 1024, 0.7)]


def test_experiment_status_shows_training_and_cpu_hours_per_run_and_per_arm(experiment):
    listed = CliRunner().invoke(arbo, ["experiment", "status", "--json", str(experiment.root)])
    assert listed.exit_code == 0, listed.output
    data = json.loads(listed.output)
    runs = {(r["arm"], r["seed"]): r for r in data["runs"]}
    assert (runs[("median", 1)]["trained"], runs[("median", 1)]["stopped"]) == (2 * FULL + 512 + 1024, 2)
    assert runs[("none", 0)]["cpu_hours"] == pytest.approx(4.0)
    arms = {a["arm"]: a for a in data["arms"]}
    assert (arms["none"]["runs"], arms["none"]["trained"], arms["none"]["cpu_hours"]) == (2, 8 * FULL, 8.0)
    assert arms["median"]["stopped"] == 3
    shown = CliRunner().invoke(arbo, ["experiment", "status", str(experiment.root)])
    assert shown.exit_code == 0, shown.output
    assert "spent per arm: none on reacher 16,384 trained, 8.00 CPU-h; median on reacher" in shown.output
    assert "(3 stopped), 6.25 CPU-h" in shown.output
    header = next(line for line in shown.output.splitlines() if "arm" in line and "seed" in line)
    assert "trained" in header
    assert "CPU-h" in header
    assert "5,632 (2 stopped)" in shown.output  # median seed 1: 2 x 2,048 + 512 + 1,024
