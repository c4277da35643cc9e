"""`arbo report`'s numbers on run directories with known observation logs (no training): every table is
recomputed here by hand from the lines the test wrote."""

from __future__ import annotations

import io
import json
import statistics
from pathlib import Path

import pytest
from rich.console import Console

import tasks
from arbo_mcp.experiments import ReportError
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.reference_points import Baseline, shipped_rewards
from arbo_mcp.experiments.reference_points import read as read_baseline
from arbo_mcp.experiments.report import write_report
from arbo_mcp.experiments.runner import measure
from arbo_mcp.experiments.signing import write_reference_point
from arbo_mcp.host.journal import Journal, ObservationPrepared
from arbo_mcp.host.key import create_key
from arbo_mcp.host.runconfig import RunConfig, write_run_toml
from arbo_mcp.workspace import CandidateRecord, Observation, ObservationLog, RunLayout
from arbo_mcp.workspace.observations import line_hash

SHA = "a" * 40


def candidate(file: str, score: float | None, kind: str | None = None, duplicate: bool = False) -> dict:
    return {
        "file": file,
        "score": score,
        "error": None if kind is None else {"kind": kind, "message": "it failed"},
        "code_sha": file,
        "seconds": 1.0,
        "duplicate": duplicate,
        "series": {}
        if score is None
        else {"success_rate": {"timesteps": [100, 200], "values": [0.0, score]}},
    }


def make_run(
    root: Path,
    seed: int,
    rounds: list[list[dict]],
    agent: str = "scripted",
    tokens=None,
    task: str = "reacher",
    model: str | None = None,
) -> Path:
    """A run directory as its host leaves it: run.toml, the key, and each observation line announced in
    the signed journal before it is appended (as the host does)."""
    layout = RunLayout(root)
    layout.host.mkdir(parents=True)
    config = RunConfig(run_id=root.name, task=task, profile="quick", seed=seed, budget=4, max_attempts=8, n_max=2, agent=agent, model=model)  # fmt: skip
    write_run_toml(layout.run_toml, config)
    journal = Journal(layout.journal, create_key(layout.key))
    log = ObservationLog(layout.observations)
    samples = 0
    for n, candidates in enumerate(rounds, start=1):
        samples += len(candidates)
        scores = [c["score"] for c in candidates if c["error"] is None]
        line = {
            "round": n,
            "mode": "explore",
            "decision": "rejected" if candidates else "no_commit",
            "reward": max(scores) if scores else None,
            "samples_used": samples,
            "attempts_used": n,
            "raw": {"candidates": candidates},
            "tokens": tokens,
        }
        if candidates:
            line |= {"commit": SHA, "branch": "main", "parent": SHA}
        observation = Observation.model_validate(line)
        journal.append(ObservationPrepared(round=n, head=line_hash(log.line_for(observation))))
        log.append(observation)
    return root


def keep_point(layout: ExperimentLayout, which: str, seed: int, score: float, task: str = "reacher") -> None:
    """A reference point's result, kept as the runner keeps it (signed with the experiment's key)."""
    record = CandidateRecord.model_validate(candidate(f"{which}.py", score))
    write_reference_point(layout, Baseline(task, "quick", which, seed), record)


def build(root: Path) -> ExperimentLayout:
    layout = ExperimentLayout(root)
    layout.root.mkdir()
    layout.spec.write_text('name = "exp"\nfull_method = "full"\n[arms.full]\n[arms.ablated]\n')
    layout.plan.write_text("{}")
    c = candidate
    make_run(
        layout.run_root("full/reacher-s0"),
        0,
        [[c("r1", 0.2), c("r2", 0.6)], [c("r3", 0.9), c("r4", None, "syntax")]],
    )
    make_run(layout.run_root("full/reacher-s1"), 1, [[c("r1", 0.4)], [], [c("r2", 0.7), c("r3", 0.7, duplicate=True), c("r4", 0.1)]])  # fmt: skip
    make_run(
        layout.run_root("ablated/reacher-s0"), 0, [[c("r1", 0.3), c("r2", 0.5)], [c("r3", None, "timeout"), c("r4", 0.2)]],
        tokens={"prompt_tokens": 300, "completion_tokens": 100},
    )  # fmt: skip
    make_run(
        layout.run_root("ablated/reacher-s1"),
        1,
        [[c("r1", 0.4), c("r2", 0.1)], [c("r3", 0.3), c("r4", 0.35)]],
    )
    for seed, reference, sparse in ((0, 0.5, 0.1), (1, 0.7, 0.3)):
        keep_point(layout, "reference", seed, reference)
        keep_point(layout, "sparse", seed, sparse)
    return layout


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> ExperimentLayout:
    """One experiment, reported once, for the tests that only read the report."""
    layout = build(tmp_path_factory.mktemp("report") / "exp")
    write_report([layout.root], measure_baselines=False)
    return layout


def tables(layout: ExperimentLayout, section: str = "reacher") -> dict:
    return {k: {row[0]: row[1:] for row in t["rows"]} for k, t in json.loads((layout.report / "tables.json").read_text())[section].items()}  # fmt: skip


def test_the_final_best_table_is_the_mean_and_spread_over_seeds_of_each_runs_best(experiment):
    final = tables(experiment)["final_best"]
    assert list(final) == ["full", "ablated"]  # the spec's order, by arm name
    assert final["full"][2:] == [
        f"{(0.9 + 0.7) / 2:.3f}",
        f"{statistics.stdev([0.9, 0.7]):.3f}",
        "0.700",
        "0.900",
    ]
    assert final["ablated"][2] == f"{(0.5 + 0.4) / 2:.3f}"
    report = (experiment.report / "report.md").read_text()
    assert "| full | 0, 1 | 4/4, 4/4 | 0.800 |" in report


def test_candidate_statistics_pool_the_seeds_and_count_failures_as_not_clearing(experiment):
    row = tables(experiment)["candidates"]["full"]
    scored = [0.2, 0.6, 0.9, 0.4, 0.7, 0.7, 0.1]
    assert row[:3] == ["8", "7", f"{statistics.mean(scored):.3f}"]
    assert row[3] == f"{sum(s >= 0.5 for s in scored) / 8:.2f}"  # reacher's thresholds: 0.5, 0.8
    assert row[4] == f"{sum(s >= 0.8 for s in scored) / 8:.2f}"
    # budget 4: the first quarter is sample 1 of each run, the last is sample 4.
    assert row[5:] == [f"{(0.2 + 0.4) / 2:.3f}", "0.100"]


def test_failures_duplicates_and_rounds_without_a_commit_are_counted(experiment):
    failures = tables(experiment)["failures"]
    columns = json.loads((experiment.report / "tables.json").read_text())["reacher"]["failures"]["columns"][
        1:
    ]
    full = dict(zip(columns, failures["full"], strict=True))
    assert (full["syntax"], full["duplicate"], full["no-commit rounds"], full["timeout"]) == (
        "1",
        "1",
        "1",
        "0",
    )
    assert dict(zip(columns, failures["ablated"], strict=True))["timeout"] == "1"


def test_tokens_are_divided_by_every_attempted_candidate(experiment):
    tokens = tables(experiment)["tokens"]
    assert tokens["ablated"] == ["2", "600", "200", f"{800 / 8:,.0f}"]
    assert tokens["full"][-1] == "n/a"


def test_normalised_score_and_ablation_loss_use_the_measured_reference_and_sparse_rewards(experiment):
    t = tables(experiment)
    reference, sparse = (0.5 + 0.7) / 2, (0.1 + 0.3) / 2
    full, ablated = 0.8, 0.45
    assert t["normalised"]["full"][1] == "1.000"
    assert t["normalised"]["ablated"][1] == f"{(ablated - reference) / (full - reference):.3f}"
    assert t["ablation"]["full"][1] == "0.000"
    assert t["ablation"]["ablated"][1] == f"{(full - ablated) / (full - sparse):.3f}"
    assert t["baselines"]["reference"] == ["0.500", "0.700", "0.600"]


def test_the_html_report_embeds_its_figures(experiment):
    html = (experiment.report / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') == 6
    assert "<td>full</td>" in html


def test_run_directories_of_one_configuration_form_one_arm_and_a_bad_path_is_named(experiment, tmp_path):
    runs = [experiment.run_root("full/reacher-s0"), experiment.run_root("full/reacher-s1")]
    out = write_report(runs, out=tmp_path / "r", measure_baselines=False)
    final = {
        row[0]: row for row in json.loads((out / "tables.json").read_text())["reacher"]["final_best"]["rows"]
    }
    assert list(final) == ["scripted"]
    assert final["scripted"][3] == "0.800"
    with pytest.raises(ReportError, match="is not a run directory"):
        write_report([tmp_path], measure_baselines=False)
    assert Baseline("reacher", "quick", "sparse", 0).key == "sparse reacher-s0 (quick)"


def test_a_log_that_does_not_verify_stops_the_report_naming_the_run(tmp_path):
    experiment = build(tmp_path / "exp")
    path = RunLayout(experiment.run_root("full/reacher-s0")).observations
    path.write_bytes(path.read_bytes().replace(b'"score":0.2,', b'"score":0.25,'))
    with pytest.raises(ReportError, match=r"full/reacher-s0: its records do not verify"):
        write_report([experiment.root], measure_baselines=False)


@pytest.mark.mujoco
def test_a_task_without_a_sparse_reward_is_measured_against_its_untrained_policy(tmp_path):
    assert set(shipped_rewards("reacher")) == {"reference", "sparse"}
    assert set(shipped_rewards("walker_track")) == {"reference", "untrained"}
    # Scored on training episodes: no untrained policy, but the network's fixed-time programmes.
    assert set(shipped_rewards("traffic-tiny")) == {"reference", "fixed_time"}
    assert set(shipped_rewards("grid_case14")) == {"reference", "do_nothing"}  # the suite row's zero
    layout = ExperimentLayout(tmp_path)
    baseline = Baseline("walker_track", "quick", "untrained", 0)
    assert measure(layout, [(baseline, None)], Console(file=io.StringIO())) == []
    record = read_baseline(layout, baseline)
    spec = tasks.make("walker_track").spec
    assert record.ok
    assert spec.metric.range[0] <= record.score <= spec.metric.range[1]
    assert record.series[spec.metric.key].values == [record.score]


def test_the_normalised_score_is_na_when_no_arm_beats_the_reference(tmp_path):
    layout = build(tmp_path / "exp")
    for seed in (0, 1):
        keep_point(layout, "reference", seed, 0.95)
    write_report([layout.root], measure_baselines=False)
    table = json.loads((layout.report / "tables.json").read_text())["reacher"]["normalised"]
    assert [row[2] for row in table["rows"]] == ["n/a", "n/a"]
    assert "no arm beat the reference reward" in (layout.report / "report.md").read_text()
