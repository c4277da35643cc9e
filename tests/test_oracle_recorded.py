"""The oracle's results against recorded runs, field by field: what refactoring the trusted side (and
running it with no stopping rule) must leave bit for bit as it was.

Each file under tests/data/recorded/ is `arbo evaluate FILE --task T --profile quick --seed S --json
--no-rerun` as printed before the trusted side was cut into pieces (issue 22), on this machine's pinned
stack (constraints.txt). Timings, the sandbox and the training speed in the log's lines are the
machine's, not the result's, and are left out. Another CPU may round differently and legitimately
disagree: record the files again there with the command above (file named `<task>-<reward>-<seed>.json`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import oracle
import tasks
from tests.conftest import ROOT

RECORDED = ROOT / "tests" / "data" / "recorded"
MACHINE = {"seconds", "train_seconds", "score_seconds", "reward_seconds", "cpu_seconds", "isolation"}
"""Fields that say how long it took or where it ran, not what it computed."""
SPEED = re.compile(r"\s+\d+ steps/s")


def comparable(result: dict) -> dict:
    same = {k: v for k, v in result.items() if k not in MACHINE}
    same["train_log"] = SPEED.sub("", same["train_log"])
    return same


def recorded_job(path: Path) -> tuple[oracle.CandidateJob, dict]:
    result = json.loads(path.read_text())
    code = tasks.reference_reward_file(tasks.make(result["task"])).parent / result["file"]
    job = oracle.CandidateJob(
        task_id=result["task"],
        code=code.read_text(),
        file=result["file"],
        seed=result["seed"],
        profile=result["profile"],
    )
    return job, result


CASES = [
    pytest.param("reacher-reference-0.json", marks=pytest.mark.mujoco),
    pytest.param("reacher-sparse-1.json", marks=pytest.mark.mujoco),
    pytest.param("traffic-tiny-reference-0.json", marks=pytest.mark.sumo),
    pytest.param("traffic-cologne1-reference-0.json", marks=pytest.mark.sumo),
]


@pytest.mark.parametrize("name", CASES)
def test_a_candidate_evaluates_to_its_recorded_result_bit_for_bit(name):
    job, recorded = recorded_job(RECORDED / name)
    result = oracle.evaluate(job).model_dump(mode="json")
    expected, got = comparable(recorded), comparable(result)
    assert got.keys() >= expected.keys()
    differing = [k for k in expected if got[k] != expected[k]]
    assert not differing, f"{name}: {differing} differ from the recorded run"
