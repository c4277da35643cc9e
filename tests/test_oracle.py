"""The oracle on real (tiny) training: results, determinism, dedupe, parallel batches."""

from __future__ import annotations

import threading

import pytest

import oracle
from oracle.executors import LocalExecutor, evaluate_batch
from tests.conftest import REFERENCE, SPARSE, jobs_of, quick

pytestmark = pytest.mark.mujoco


def test_the_reference_reward_gets_a_score_and_a_curve_for_every_term(reference_result):
    result = reference_result
    assert result.error is None
    assert result.score is not None
    assert 0.0 <= result.score <= 1.0
    assert result.score == max(result.series["success_rate"].values)
    assert result.best_checkpoint in result.series["success_rate"].timesteps
    for name in ("gpt_reward", "rew_distance", "rew_control"):
        curve = result.series[name]
        assert len(curve.values) == len(curve.timesteps) >= 2
        assert curve.timesteps == sorted(curve.timesteps)
        for stat in ("mean", "min", "max", "final"):
            assert f"{name}_{stat}" in result.metrics
    assert result.series["success_rate"].timesteps[-1] == result.timesteps >= 2048
    assert len(result.series["success_rate"].values) == 2  # the quick profile's checkpoints
    assert result.metrics["rew_distance_max"] <= 0.0
    assert "steps/s" in result.train_log
    assert result.code_sha == oracle.code_sha(REFERENCE)


def test_the_same_code_and_seed_give_the_same_result(reference_result):
    again = quick(REFERENCE, file="reference_reward.py")
    assert again.score == reference_result.score
    assert again.series == reference_result.series


def test_another_seed_trains_another_policy(reference_result):
    other = oracle.evaluate(
        oracle.CandidateJob(task_id="reacher", code=REFERENCE, file="reward.py", seed=1, profile="quick")
    )
    assert other.series["rew_distance"] != reference_result.series["rew_distance"]


def test_a_repeat_with_other_comments_and_formatting_is_not_retrained(tmp_path):
    cache = oracle.ResultCache(tmp_path / "cache")
    first = quick(SPARSE, file="iteration_001/reward1.py", cache=cache)
    assert not first.duplicate
    reformatted = "# same reward, new words\n" + SPARSE.replace(
        "    return success, {", "    return (success), {"
    )
    progress = []
    again = quick(
        reformatted, file="iteration_002/reward3.py", cache=cache, progress=lambda *a: progress.append(a)
    )
    assert again.duplicate
    assert progress == []  # nothing trained
    assert again.file == "iteration_002/reward3.py"
    assert (again.score, again.series, again.code_sha) == (first.score, first.series, first.code_sha)


def test_a_failed_candidate_is_cached_but_a_timeout_is_not(tmp_path):
    cache = oracle.ResultCache(tmp_path / "cache")
    broken = quick("def compute_reward(state, action):\n    return 1.0 / 0.0, {}\n", cache=cache)
    assert broken.error.kind == "exception"
    assert quick("def compute_reward(state, action):\n    return 1.0 / 0.0, {}\n", cache=cache).duplicate
    hang = "def compute_reward(state, action):\n    while True:\n        pass\n"
    limits = oracle.SandboxLimits(call_seconds=1.0)
    assert quick(hang, cache=cache, limits=limits).error.kind == "timeout"
    assert not quick(hang, cache=cache, limits=limits).duplicate


def test_a_batch_trains_its_candidates_concurrently_and_dedupes_within_itself():
    seen: dict[str, list[int]] = {}
    order: list[str] = []
    lock = threading.Lock()

    def progress(file, done, total):
        with lock:
            seen.setdefault(file, []).append(done)
            order.append(file)

    candidates = [("r1.py", REFERENCE), ("r2.py", SPARSE), ("r3.py", "# a copy\n" + REFERENCE)]
    # 12 rollouts each rather than quick's 4, so a slow process start cannot hide the overlap.
    results = evaluate_batch(
        jobs_of("reacher", candidates, timesteps=6144), progress=progress, executor=LocalExecutor(2)
    )
    assert [r.file for r in results] == ["r1.py", "r2.py", "r3.py"]
    assert all(r.error is None for r in results)
    assert results[2].duplicate
    assert results[2].score == results[0].score
    assert set(seen) == {"r1.py", "r2.py"}
    # Both trained at once: each one's progress began before the other's ended.
    first_done = {f: max(i for i, g in enumerate(order) if g == f) for f in seen}
    first_seen = {f: order.index(f) for f in seen}
    assert first_seen["r1.py"] < first_done["r2.py"]
    assert first_seen["r2.py"] < first_done["r1.py"]


def test_a_bad_invocation_raises_before_anything_trains():
    with pytest.raises(KeyError, match="no profile 'huge'"):
        oracle.evaluate(
            oracle.CandidateJob(task_id="reacher", code=REFERENCE, file="r.py", seed=0, profile="huge")
        )
    with pytest.raises(KeyError, match="unknown task"):
        evaluate_batch(jobs_of("no-such-task", [("r.py", REFERENCE)]))
