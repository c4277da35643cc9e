"""What a stopped candidate is in the host's records (pure, no training): a scored candidate with a
partial curve that counts in no round's reward, acceptance or incumbent; and what a run has spent,
with the training budget that ends it."""

from __future__ import annotations

import typing

import pytest

import oracle
from arbo_mcp.host.commit_check import CommitCheck
from arbo_mcp.host.journal import RoundOpened
from arbo_mcp.host.observation import incumbent_of, observation_of
from arbo_mcp.host.runconfig import Prune, RunOptions
from arbo_mcp.host.spending import Spent, spent_line
from arbo_mcp.server.history import HistoryIndex
from arbo_mcp.server.round_view import RoundView, RoundWithoutResults, round_view
from arbo_mcp.workspace import CandidateRecord, RoundState
from arbo_mcp.workspace.variants import Variant

SHA = "d" * 40


def record(
    file: str, score: float | None, stopped_at: int | None = None, trained: int = 2048
) -> CandidateRecord:
    return CandidateRecord(
        file=file,
        score=score,
        code_sha=file.ljust(64, "0")[:64],
        seconds=1.0,
        trained=trained if stopped_at is None else stopped_at,
        cpu_seconds=10.0 if stopped_at is None else 5.0,
        stopped_at=stopped_at,
        stop_rule=None if stopped_at is None else "median",
        stop_reason=None if stopped_at is None else "best 0.9 at 50% of training is below ...",
    )


def line(n: int, records: list[CandidateRecord], before: list):
    check = CommitCheck(commit=SHA, branch="main", parent=SHA, files=[r.file for r in records])
    opened = RoundOpened(round=n, mode="explore", base_heads={})
    return observation_of(check, records, [opened], before)


def test_the_host_offers_exactly_none_and_the_oracles_stopping_rules():
    assert typing.get_args(Prune) == ("none", *oracle.STOP_RULES)


def test_a_stopped_candidate_scoring_above_the_rest_neither_makes_the_reward_nor_the_incumbent():
    first = line(1, [record("iteration_001/reward1.py", 0.5)], [])
    second = line(2, [record("iteration_002/reward1.py", 0.9, stopped_at=1024), record("iteration_002/reward2.py", 0.4)], [first])  # fmt: skip
    assert (first.decision, first.reward) == ("accepted", 0.5)
    assert (second.decision, second.reward) == ("rejected", 0.4)
    assert incumbent_of([first, second]).file == "iteration_001/reward1.py"
    assert second.raw.candidates[0].score == 0.9  # the agent still reads what it reached


def test_a_round_of_stopped_candidates_alone_is_rejected_with_no_reward_even_without_an_incumbent():
    only = line(1, [record("iteration_001/reward1.py", 0.7, stopped_at=1024)], [])
    assert (only.decision, only.reward) == ("rejected", None)
    assert incumbent_of([only]) is None


def test_a_round_is_accepted_on_its_best_fully_trained_candidate():
    first = line(1, [record("iteration_001/reward1.py", 0.5)], [])
    second = line(2, [record("iteration_002/reward1.py", 0.95, stopped_at=1024), record("iteration_002/reward2.py", 0.6)], [first])  # fmt: skip
    assert (second.decision, second.reward) == ("accepted", 0.6)
    assert incumbent_of([first, second]).file == "iteration_002/reward2.py"


def options(**given) -> RunOptions:
    return RunOptions(task="reacher", budget=10, max_attempts=20, **given)


def test_spending_sums_the_candidates_training_and_cpu_and_counts_the_stopped():
    rounds = [
        line(1, [record("iteration_001/reward1.py", 0.5), record("iteration_001/reward2.py", 0.2, stopped_at=512)], [])
    ]  # fmt: skip
    spent = Spent.of(rounds)
    assert (spent.samples, spent.attempts, spent.trained, spent.stopped) == (2, 1, 2048 + 512, 1)
    assert spent.cpu_seconds == 15.0
    assert spent_line(spent, options(train_budget=5000), "timesteps") == (
        "trained 2,560/5,000 timesteps (1 stopped early), 0.00 CPU-hours"
    )
    assert Spent.of([]) == Spent()


@pytest.mark.parametrize(
    ("trained", "train_budget", "finished", "left"),
    [(4095, 4096, False, 1), (4096, 4096, True, 0), (5000, 4096, True, 0), (10**9, None, False, None)],
)
def test_the_training_budget_ends_a_search_once_spent_reaches_it(trained, train_budget, finished, left):
    spent = Spent(samples=1, attempts=1, trained=trained)
    assert spent.finished(options(train_budget=train_budget)) is finished
    assert spent.train_left(options(train_budget=train_budget)) == left


def test_the_sample_and_attempt_budgets_still_end_a_search_with_training_left():
    assert Spent(samples=10, attempts=3, trained=1).finished(options(train_budget=10**6))
    assert Spent(samples=3, attempts=20, trained=1).finished(options(train_budget=10**6))


def test_a_round_after_spending_counts_its_candidates_whatever_they_trained():
    after = Spent(samples=2, attempts=1, trained=4096).after(
        [record("a.py", 0.1), record("b.py", 0.0, stopped_at=1024)]
    )
    assert (after.samples, after.attempts, after.trained, after.stopped) == (4, 2, 4096 + 2048 + 1024, 1)


def state(**fields) -> RoundState:
    base = dict(
        round=3, mode="explore", steering_prompt="", state="proposing", candidate_dir="iteration_003", n_max=2,
        samples_used=4, samples_max=10, attempts_used=2, attempts_max=20, bootstrap_sha=SHA,
    )  # fmt: skip
    return RoundState(**(base | fields))


def test_get_round_says_the_training_spent_and_left(tmp_path):
    history = HistoryIndex(tmp_path / "none.jsonl")
    view = round_view(state(trained_used=6000, train_max=10000), Variant(), history)
    assert isinstance(view, RoundView)
    assert (view.trained_used, view.train_max, view.train_left) == (6000, 10000, 4000)
    spent = round_view(state(trained_used=12000, train_max=10000), Variant(), history)
    assert spent.train_left == 0
    unbudgeted = round_view(state(trained_used=6000), Variant(), history)
    assert (unbudgeted.train_max, unbudgeted.train_left) == (None, None)


def test_under_history_none_get_round_shows_no_training_spent():
    # What earlier candidates trained depends on whether they failed or were stopped: a result.
    view = round_view(state(trained_used=6000, train_max=10000), Variant(history="none"), HistoryIndex("x"))
    assert type(view) is RoundWithoutResults
    assert not {"trained_used", "train_max", "train_left"} & set(view.model_dump())
