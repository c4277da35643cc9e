"""A pruned round through the host's evaluator on every registered task, at the quick profile.

Each case is a real run directory (`create_run`) whose `RoundEvaluator` hands the real oracle a round of
the task's shipped rewards under `--prune median|halving`, after an earlier round given as its log: three
fully trained candidates whose curves stay at the top of the metric's range (out of any candidate's
reach), each flat, so their catch-up spread, and the margin, is 0. A task whose quick profile has one
scoring point only (a single checkpoint or training episode) decides nothing before its end: its
candidates train their whole profile. Where it has more, the median rule must stop every candidate at
its first scoring point past a quarter of the budget, and halving must stop exactly what
`oracle.stopping` decides on the first points the oracle scored.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import pytest

import tasks
from arbo_mcp.host.creation import create_run
from arbo_mcp.host.executor_options import ExecutorOptions
from arbo_mcp.host.journal import Journal
from arbo_mcp.host.key import load_key
from arbo_mcp.host.round_evaluation import RoundEvaluator
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.workspace import CandidateRecord, Observation, Raw, Series
from oracle.evaluation import scoring_points
from oracle.job import CandidateJob
from oracle.stopping import DEFAULT_RULES, halving_verdicts, margin, median_verdict, rung_points
from tests.test_task_facts import family_mark

SHA = "c" * 40


def points_of(task_id: str) -> int:
    spec = tasks.make(task_id).spec
    return scoring_points(spec, CandidateJob(task_id=task_id, code="", file="x.py", seed=0, profile="quick"))


def cases() -> list:
    """Both rules where the quick profile has a point to decide at; elsewhere halving only, in the e2e
    run (a whole quick training that decides nothing: it shows the gate is harmless there)."""
    found = []
    for task_id in tasks.registered():
        decides = points_of(task_id) > 1
        marks = [family_mark(task_id)] + ([] if decides else [pytest.mark.e2e])
        rules = ("median", "halving") if decides else ("halving",)
        found += [pytest.param(task_id, rule, marks=marks, id=f"{task_id}-{rule}") for rule in rules]
    return found


def earlier_round(task_id: str) -> Observation:
    """Round 1 as the log holds it: three fully trained candidates, flat at the top of the metric's range."""
    spec = tasks.make(task_id).spec
    points, top = points_of(task_id), spec.metric.range[1]
    curve = Series(timesteps=list(range(1, points + 1)), values=[top] * points)
    candidates = [
        CandidateRecord(
            file=f"iteration_001/reward{i}.py", score=top, code_sha=f"{i}" * 64, seconds=1.0, series={spec.metric.key: curve}
        )
        for i in (1, 2, 3)
    ]  # fmt: skip
    return Observation(
        round=1, mode="explore", decision="accepted", reward=top, commit=SHA, branch="explore/a", parent=SHA,
        samples_used=3, attempts_used=1, raw=Raw(candidates=candidates),
    )  # fmt: skip


def round_of(task_id: str) -> list[tuple[str, str]]:
    """The task's shipped rewards: its reference and its sparse reward, or the reference made to pay the
    opposite where it ships no sparse one (two rewards the rule can tell apart)."""
    task = tasks.make(task_id)
    reference = tasks.reference_reward_file(task).read_text()
    sparse = tasks.sparse_reward_file(task)
    second = (
        sparse.read_text()
        if sparse is not None
        else reference + "\n\n_own = compute_reward\n\n\ndef compute_reward(state, action):\n"
        "    value, terms = _own(state, action)\n    return -value, terms\n"
    )
    return [("iteration_002/reward1.py", reference), ("iteration_002/reward2.py", second)]


@pytest.mark.parametrize(("task_id", "rule"), cases())
def test_a_pruned_round_through_the_host_stops_exactly_what_its_rule_decides(tmp_path: Path, task_id, rule):
    config = RunConfig(
        run_id="pruned", task=task_id, profile="quick", seed=0, budget=5, max_attempts=5, n_max=2, prune=rule,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )  # fmt: skip
    layout = create_run(tmp_path, config)
    key = load_key(layout.key)
    evaluator = RoundEvaluator(config, layout, key, ExecutorOptions(), Journal(layout.journal, key), None)
    before = [earlier_round(task_id)]
    pruning = evaluator.pruning(before)
    assert pruning.rule == rule
    assert len(pruning.history) == 3
    records, _ = evaluator.evaluate(2, round_of(task_id), before, lambda *progress: None)
    assert all(r.ok for r in records), [r.error for r in records]
    spec = tasks.make(task_id).spec
    budget = spec.profile("quick")
    whole = budget.episodes or budget.timesteps
    points, metric = points_of(task_id), spec.metric.key
    first = {i: r.series[metric].values[0] for i, r in enumerate(records)}
    if points == 1:
        expected = dict.fromkeys(first, False)  # nothing is decided at the end of training
    elif rule == "median":
        k = next(k for k in range(points - 1) if (k + 1) / points >= DEFAULT_RULES.min_fraction)
        expected = {
            i: median_verdict(r.series[metric].values[: k + 1], points, pruning.history).stop
            for i, r in enumerate(records)
        }
        assert all(expected.values())  # the flat top of the range is out of every candidate's reach
    else:
        rung = rung_points(points)[0]
        bests = {i: max(r.series[metric].values[: rung + 1]) for i, r in enumerate(records)}
        verdicts = halving_verdicts(bests, rung, points, margin(pruning.history, rung, DEFAULT_RULES))
        expected = {i: v.stop for i, v in verdicts.items()}
    for i, record in enumerate(records):
        assert (record.stopped_at is not None) == expected[i], (record.file, first, record.stop_reason)
        if record.stopped_at is None:
            assert record.trained == whole
            assert (record.stop_rule, record.stop_reason) == (None, None)
        else:
            assert record.stop_rule == rule
            assert record.trained == record.stopped_at < whole
            assert len(record.series[metric].values) < points
            assert record.score == max(record.series[metric].values)
            assert not record.fully_trained
