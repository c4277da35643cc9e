"""benchmarks/prune_replay.py: the stopping rules replayed on recorded full curves decide as the oracle's
own gates do, leave a close population alone and stop a clearly worse candidate.

tests/data/replay/traffic-cologne1-s0 is a finished standard-profile search of the scripted agent (seed 0,
budget 8, N_max 2, no stopping rule), trimmed to what the replay reads: its run.toml as written, and each
observation line with its candidates' records cut to the acceptance series (`negative_delay`, one value
per training episode) and the fields file, score, error, code_sha, seconds, duplicate, duplicate_of,
task, seed, profile, timesteps, best_checkpoint; train logs, metrics, the other curves and trajectories
left out, and `prev_sha256` emptied (the trimmed lines are no longer the chain the host wrote).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import threading

import pytest

from oracle.gates import Pruning, ScoringPoint
from oracle.stopping import StopRules
from tests.conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "prune_replay.py"
RECORDED = ROOT / "tests" / "data" / "replay" / "traffic-cologne1-s0"
_spec = importlib.util.spec_from_file_location("prune_replay", SCRIPT)
prune_replay = sys.modules.setdefault("prune_replay", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(prune_replay)


def through_the_gates(run, rule: str, rules: StopRules) -> dict[str, int]:
    """Each round's candidates through a real `Pruning(...).gate`, one thread per candidate as the
    executors run them (halving's rungs are barriers): the point each one is stopped at."""
    history: list[tuple[float, ...]] = []
    stopped: dict[str, int] = {}
    for candidates in run.rounds:
        decided = [c for c in candidates if c.curve is not None]
        gate = Pruning(rule, history=tuple(history), rules=rules).gate(len(decided))

        def train(i: int, curve: tuple[float, ...], file: str, gate=gate) -> None:
            for k in range(run.points - 1):
                if gate.decide(i, ScoringPoint(k, run.points, k + 1, curve[: k + 1])).stop:
                    stopped[file] = k
                    break
            gate.leave(i)

        threads = [threading.Thread(target=train, args=(i, c.curve, c.file)) for i, c in enumerate(decided)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
            assert not thread.is_alive(), "a candidate was left waiting at a rung"
        history += [c.curve for c in decided if c.file not in stopped]
    return stopped


@pytest.mark.parametrize("rule", ["median", "halving"])
@pytest.mark.parametrize(
    "rules", [StopRules(), StopRules(kappa=0.0, min_history=0)], ids=["default", "plain"]
)
def test_the_replay_stops_what_the_oracles_gates_stop_on_a_recorded_search(rule, rules):
    run = prune_replay.read_run(RECORDED)
    assert (run.points, len(run.candidates)) == (100, 8)
    replayed = prune_replay.replay(run, rule, rules)
    assert {file: k for file, (k, _) in replayed.stopped.items()} == through_the_gates(run, rule, rules)


def synthetic(rounds: list[list[tuple[float, ...]]]):
    """A run of 4 scoring points whose candidates have these curves, each a whole profile of 100 units."""
    return prune_replay.RecordedRun(
        "synthetic",
        "reacher",
        4,
        [
            [
                prune_replay.Candidate(f"iteration_{n:03d}/reward{i}.py", max(c), c, 100)
                for i, c in enumerate(r, 1)
            ]
            for n, r in enumerate(rounds, 1)
        ],
    )


# Three candidates whose curves improved alike, but not exactly: the evidence of round 3.
EARLIER = [[(0.1, 0.3, 0.5, 0.6), (0.2, 0.3, 0.4, 0.7)], [(0.15, 0.35, 0.45, 0.55)]]


@pytest.mark.parametrize("rule", ["median", "halving"])
def test_a_close_population_is_left_alone_and_a_clearly_worse_candidate_stops(rule):
    close = synthetic([*EARLIER, [(0.1, 0.3, 0.4, 0.62), (0.12, 0.28, 0.45, 0.6)]])
    assert prune_replay.replay(close, rule, StopRules()).stopped == {}
    worse = synthetic([*EARLIER, [(0.1, 0.3, 0.4, 0.62), (0.0, 0.0, 0.0, 0.0)]])
    found = prune_replay.replay(worse, rule, StopRules())
    assert list(found.stopped) == ["iteration_003/reward2.py"]
    point = found.stopped["iteration_003/reward2.py"][0]
    assert found.saved == pytest.approx((1 - (point + 1) / 4) * 100 / 500)
    assert found.survived


def test_a_replay_that_stops_the_incumbent_says_so_with_the_regret():
    # A late bloomer: behind every earlier candidate until its last point, then the best of the run.
    run = synthetic([*EARLIER, [(0.0, 0.0, 0.0, 0.9)]])
    found = prune_replay.replay(run, "median", StopRules())
    assert not found.survived
    assert found.incumbent.file == "iteration_003/reward1.py"
    assert found.regret == pytest.approx(0.9 - 0.7)


def test_the_benchmark_prints_per_rule_the_training_saved_and_the_incumbents_fate():
    shown = subprocess.run(
        [sys.executable, str(SCRIPT), str(RECORDED)], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    listed = json.loads(
        subprocess.run(
            [sys.executable, str(SCRIPT), str(RECORDED), "--json"], capture_output=True, text=True, check=True, cwd=ROOT
        ).stdout
    )  # fmt: skip
    assert [r["rule"] for r in listed] == ["median", "halving"]
    for replayed in listed:
        # Every candidate of this search trained its whole profile: the share saved is the stops' alone.
        saved = sum(1 - (stop["point"] + 1) / 100 for stop in replayed["stopped"].values()) / 8
        assert replayed["saved"] == pytest.approx(saved)
        fate = "survives" if replayed["survived"] else f"STOPPED, regret {replayed['regret']:.4g}"
        row = (
            f"{'traffic-cologne1-s0':28}{8:>11}{len(replayed['stopped']):>9}{replayed['saved']:>8.1%}  {fate}"
        )
        assert row in shown
    assert shown.index("median") < shown.index("halving")


def test_a_log_made_with_a_stopping_rule_is_refused_with_a_sentence(tmp_path):
    run = tmp_path / "pruned"
    (run / "host").mkdir(parents=True)
    (run / "run.toml").write_text((RECORDED / "run.toml").read_text())
    lines = (RECORDED / "host" / "observations.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    first["raw"]["candidates"][0] |= {"stopped_at": 25, "stop_rule": "median", "stop_reason": "below"}
    (run / "host" / "observations.jsonl").write_text(json.dumps(first) + "\n")
    done = subprocess.run([sys.executable, str(SCRIPT), str(run)], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 1
    assert (
        "iteration_001/reward1.py was stopped by --prune median: replay runs made without one" in done.stderr
    )
