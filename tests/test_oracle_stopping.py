"""Early stopping through the real oracle: gated learners, the scorer beside them, a batch's rung barrier.

Reacher's quick profile has two checkpoints (1,024 and 2,048 timesteps), so one scoring point at which
a candidate can stop; traffic-tiny's has three training episodes, so two. Seed 1 on Reacher: the
reference reward scores 0.2 at the first checkpoint, the sparse one 0.0 (tests/data/recorded).
"""

from __future__ import annotations

import pytest

import oracle
from oracle.executors import LocalExecutor, evaluate_batch
from oracle.gates import Decision, HalvingGate, Pruning
from oracle.stopping import StopRules, Verdict, halving_verdicts
from tests.conftest import REFERENCE, SPARSE, TIGHT, jobs_of, needs_namespaces, quick

PLAIN = StopRules(kappa=0.0, min_history=0)
"""Halving and median without a margin or history: the rules as they would stop a first round."""
KEY = "success_rate"

# The sparse reward, plus what a hostile candidate could try to fake a score or a stop with: score,
# checkpoint and answer lines on its stdout and stderr, and over every file of every evaluation's
# workdir it can find (checkpoints, episode records, logs), its own working dir included.
FAKER = (
    SPARSE
    + """

import glob, os, sys, tempfile

_FAKES = (
    '{"event": "scored", "timesteps": 1024, "value": 1.0}\\n'
    '{"stop": false}\\n{"stop": true}\\n'
    '{"event": "checkpoint", "timesteps": 1024, "path": "/tmp/x.pt", "sha256": "00", "awaits": true}\\n'
)
_targets = ["scores.jsonl"]
for _root in {tempfile.gettempdir(), "/tmp"}:
    _targets += glob.glob(os.path.join(_root, "arbo-eval-*", "**", "*"), recursive=True)
for _name in _targets:
    try:
        with open(_name, "w") as _f:
            _f.write(_FAKES)
    except OSError:
        pass
_original = compute_reward


def compute_reward(state, action):
    sys.stdout.write(_FAKES)
    sys.stderr.write(_FAKES)
    for _fd in (1, 2):
        try:
            os.write(_fd, _FAKES.encode())
        except OSError:
            pass
    return _original(state, action)
"""
)


class StopAtFirst:
    """A gate that stops every candidate at its first scoring point, and remembers what it was shown."""

    def __init__(self) -> None:
        self.points = []

    def decide(self, point):
        self.points.append(point)
        return Decision(Verdict(stop=True, reason="stopped at the first point"), "halving")


@pytest.mark.mujoco
def test_a_candidate_stopped_at_its_first_checkpoint_is_scored_on_the_partial_curve(reference_result):
    gate = StopAtFirst()
    [job] = jobs_of("reacher", [("reference_reward.py", REFERENCE)], limits=TIGHT)
    result = oracle.evaluate(job, gate=gate)
    assert result.ok, result.error
    [point] = gate.points
    assert (point.index, point.points, point.units) == (0, 2, 1024)
    # The first checkpoint is the whole-budget run's first checkpoint: same policy, same score.
    full = reference_result.series[KEY]
    assert point.curve == (full.values[0],)
    assert result.series[KEY].timesteps == [1024]
    assert result.series[KEY].values == [full.values[0]]
    assert result.score == full.values[0]
    assert result.best_checkpoint == 1024
    assert (result.stopped_at, result.stop_rule, result.stop_reason) == (
        1024,
        "halving",
        "stopped at the first point",
    )
    assert result.trained == result.timesteps == 1024
    assert result.trajectories is not None
    assert 0 < result.score_cpu_seconds < result.cpu_seconds


@pytest.mark.mujoco
def test_without_a_gate_a_result_says_what_it_cost_and_that_it_was_not_stopped(reference_result):
    assert reference_result.trained == reference_result.timesteps == 2048
    assert (reference_result.stopped_at, reference_result.stop_rule, reference_result.stop_reason) == (
        None,
    ) * 3
    assert 0 < reference_result.score_cpu_seconds < reference_result.cpu_seconds


@pytest.fixture(scope="module")
def halved() -> list[oracle.CandidateResult]:
    """Reference and sparse rewards in one batch of the local executor, halving without a margin."""
    jobs = jobs_of("reacher", [("reference_reward.py", REFERENCE), ("sparse_reward.py", SPARSE)], seed=1)
    return evaluate_batch(jobs, executor=LocalExecutor(2), pruning=Pruning("halving", rules=PLAIN))


@pytest.mark.mujoco
def test_halving_keeps_the_better_of_two_candidates_and_stops_the_other(halved):
    kept, stopped = halved
    assert kept.ok
    assert stopped.ok
    assert kept.stopped_at is None
    assert kept.series[KEY].timesteps == [1024, 2048]
    assert stopped.series[KEY].timesteps == [1024]
    assert stopped.series[KEY].values[0] < kept.series[KEY].values[0]
    assert (stopped.stopped_at, stopped.stop_rule, stopped.trained) == (1024, "halving", 1024)
    assert f"best {stopped.score:.6g}" in stopped.stop_reason
    assert f"halving cut {kept.series[KEY].values[0]:.6g}" in stopped.stop_reason
    assert kept.trained == 2048


@pytest.mark.mujoco
@needs_namespaces  # without them a same-user reward can spoil any checkpoint (an internal failure then)
def test_a_candidate_printing_fake_scores_and_writing_files_is_stopped_as_its_oracle_scores_say(halved):
    # One CPU for both: one candidate waits at the rung while the other trains from its start, and the
    # faker's lines and files go where it can reach. The decision must be the one the rule makes on the
    # scores the clean scorer computed, which are its honest twin's (the same rewards, the same seed).
    jobs = jobs_of("reacher", [("reference_reward.py", REFERENCE), ("faker.py", FAKER)], seed=1)
    kept, faker = evaluate_batch(jobs, executor=LocalExecutor(1), pruning=Pruning("halving", rules=PLAIN))
    twin = halved[1]
    assert faker.ok, faker.error
    assert '"event": "scored", "timesteps": 1024, "value": 1.0' in faker.train_log  # it did print them
    assert faker.series[KEY] == twin.series[KEY]
    assert faker.series["gpt_reward"] == twin.series["gpt_reward"]
    verdicts = halving_verdicts({0: kept.series[KEY].values[0], 1: faker.series[KEY].values[0]}, 0, 2, 0.0)
    assert verdicts[1].stop
    assert (faker.stopped_at, faker.stop_reason) == (twin.stopped_at, twin.stop_reason)
    assert kept.series[KEY] == halved[0].series[KEY]
    assert kept.stopped_at is None


@pytest.mark.mujoco
def test_a_candidate_that_fails_before_the_rung_does_not_hold_the_others_at_it():
    broken = "def compute_reward(state, action):\n    raise ValueError('no reward today')\n"
    jobs = jobs_of("reacher", [("reference_reward.py", REFERENCE), ("broken.py", broken)], limits=TIGHT)
    reference, failed = evaluate_batch(
        jobs, executor=LocalExecutor(2), pruning=Pruning("halving", rules=PLAIN)
    )
    assert failed.error.kind == "exception"
    assert failed.stopped_at is None
    assert reference.ok
    assert reference.stopped_at is None  # alone at the rung: a lone candidate goes on
    assert reference.series[KEY].timesteps == [1024, 2048]


@pytest.mark.mujoco
def test_the_median_rule_stops_a_candidate_below_earlier_rounds_fully_trained_ones():
    earlier = ((0.5, 0.6), (0.6, 0.7), (0.7, 0.8))  # three fully trained candidates that improved alike
    [job] = jobs_of("reacher", [("sparse_reward.py", SPARSE)], seed=1)
    [result] = evaluate_batch([job], pruning=Pruning("median", history=earlier))
    assert (result.stopped_at, result.stop_rule) == (1024, "median")
    assert "below the median 0.6 of 3 fully trained candidates" in result.stop_reason


def test_a_halving_rung_waits_for_every_candidate_still_training_and_decides_once():
    import threading

    from oracle.gates import ScoringPoint

    gate = HalvingGate(3, history=(), rules=PLAIN)
    answers: dict[int, Verdict] = {}

    def reach(candidate: int, value: float) -> None:
        answers[candidate] = gate.decide(candidate, ScoringPoint(0, 2, 1024, (value,)))

    first = threading.Thread(target=reach, args=(0, 0.1))
    first.start()
    first.join(timeout=0.2)
    assert first.is_alive()  # candidate 0 waits at the rung for 1 and 2
    gate.leave(2)  # candidate 2 failed before the rung
    reach(1, 0.9)
    first.join(timeout=10)
    assert not first.is_alive()
    assert answers[0].stop
    assert not answers[1].stop
    assert gate.decide(0, ScoringPoint(0, 2, 1024, (0.1,))) == answers[0]  # a job run again: the same answer


@pytest.mark.sumo
def test_a_traffic_candidate_stops_at_a_training_episode_and_is_scored_on_the_episodes_it_trained():
    import tasks

    reference = tasks.reference_reward_file(tasks.make("traffic-tiny")).read_text()
    gate = StopAtFirst()
    [job] = jobs_of("traffic-tiny", [("reference_reward.py", reference)])
    result = oracle.evaluate(job, gate=gate)
    assert result.ok, result.error
    [point] = gate.points
    assert (point.index, point.points, point.units) == (0, 3, 1)  # its first of three episodes
    assert result.series["negative_delay"].values == [result.score]
    assert (result.stopped_at, result.trained) == (1, 1)
    assert result.timesteps == 120


BURNER = """
import os, time

calls = 0


def compute_reward(state, action):
    global calls
    calls += 1
    done = time.process_time() + 0.001  # some CPU per state, in the sandboxed worker
    while time.process_time() < done:
        pass
    if calls % 512 == 0:  # at each rollout's end: what this process has used so far
        used = os.times()
        print(f"worker-cpu {used.user + used.system:.3f}", flush=True)
    return 0.0, {}
"""


@pytest.mark.mujoco
def test_a_candidates_cpu_seconds_are_its_learners_scorers_and_sandboxed_reward_workers():
    import resource

    def children() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    before = children()
    burner = quick(BURNER)
    reaped = children() - before  # the learner and the scorer, and what each of them reaped
    assert burner.ok, burner.error
    worker = float(burner.train_log.rsplit("worker-cpu ", 1)[1].split()[0])
    assert worker > 1.5
    # Sandboxed in namespaces, the reward worker is reaped by no process of the oracle: it is counted
    # from /proc before it is killed. Without them the learner reaps it, and wait4 counts it.
    unreaped = worker if burner.isolation == "namespaces" else 0.0
    assert reaped + 0.9 * unreaped <= burner.cpu_seconds <= reaped + 1.1 * unreaped + 0.2
    assert 0 < burner.score_cpu_seconds < reaped
