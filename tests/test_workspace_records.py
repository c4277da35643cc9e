"""Observation lines, round.json and the run layout: what the host writes and the server reads."""

from __future__ import annotations

import json
import math
import stat
import typing
from datetime import UTC, datetime, timedelta

import pytest
from pydantic import BaseModel, ValidationError

import oracle
from arbo_mcp import workspace
from arbo_mcp.workspace import (
    CandidateRecord,
    Incumbent,
    Lineage,
    Observation,
    RoundFileError,
    RoundState,
    RunLayout,
    read_round,
    write_round,
)
from oracle.errors import FailureKind as OracleFailureKind

SHA_A = "a" * 40
SHA_B = "b" * 40


def candidate(file: str = "iteration_001/reward1.py", score: float | None = 0.5, **update) -> dict:
    record = {
        "file": file,
        "score": score,
        "metrics": {"success_mean": 0.4, "gpt_reward_final": 1.5, "rew_dist_mean": -0.2},
        "series": {"rew_dist": {"timesteps": [1000, 2000], "values": [-0.3, -0.1]}},
        "train_log": "step 2000 done",
        "code_sha": "c0de" * 16,
        "seconds": 12.5,
    }
    return record | update


def observation(**update) -> dict:
    line = {
        "round": 1,
        "mode": "explore",
        "decision": "accepted",
        "reward": 0.5,
        "commit": SHA_A,
        "branch": "explore/first",
        "parent": SHA_B,
        "samples_used": 2,
        "attempts_used": 1,
        "raw": {"candidates": [candidate(), candidate("iteration_001/reward2.py", 0.25)]},
    }
    return line | update


def round_state(**update) -> dict:
    state = {
        "round": 3,
        "mode": "exploit",
        "steering_prompt": "Refine the incumbent on main.",
        "state": "proposing",
        "candidate_dir": "iteration_003",
        "n_max": 4,
        "samples_used": 5,
        "samples_max": 20,
        "attempts_used": 2,
        "attempts_max": 10,
        "bootstrap_sha": SHA_B,
        "incumbent": {"file": "iteration_001/reward1.py", "score": 0.5, "commit": SHA_A},
        "deadline": datetime(2030, 1, 1, tzinfo=UTC).isoformat(),
    }
    return state | update


def test_the_candidate_record_holds_every_field_of_the_oracles_result():
    assert set(CandidateRecord.model_fields) == set(oracle.CandidateResult.model_fields)
    assert set(typing.get_args(workspace.FailureKind)) == set(typing.get_args(OracleFailureKind))


def test_an_oracle_result_copies_into_a_candidate_record_unchanged():
    result = oracle.CandidateResult(
        task="reacher",
        file="iteration_002/reward1.py",
        seed=0,
        profile="quick",
        score=None,
        error=oracle.CandidateError(kind="nan_reward", message="reward was NaN", traceback="Traceback ..."),
        series={"gpt_reward": oracle.Series(timesteps=[10], values=[float("nan")])},
        code_sha="f" * 64,
        seconds=3.0,
        duplicate=True,
    )
    record = CandidateRecord.model_validate(result.model_dump())
    assert record.error is not None
    assert record.error.kind == "nan_reward"
    assert record.duplicate
    assert not record.ok
    assert math.isnan(record.series["gpt_reward"].values[0])


def test_an_observation_line_survives_json_with_nan_and_infinity_in_its_curves():
    line = observation()
    line["raw"]["candidates"][0]["metrics"]["rew_dist_max"] = float("inf")
    line["raw"]["candidates"][0]["series"]["rew_dist"]["values"] = [float("nan"), -0.1]
    parsed = Observation.model_validate(line)
    text = parsed.model_dump_json()
    json.loads(text, parse_constant=lambda name: pytest.fail(f"non-standard JSON constant {name}"))
    again = Observation.model_validate_json(text)
    first = again.raw.candidates[0]
    assert first.metrics["rew_dist_max"] == float("inf")
    assert math.isnan(first.series["rew_dist"].values[0])
    assert again.model_dump_json() == text


def test_a_duplicate_candidate_keeps_its_score_and_is_marked():
    line = Observation.model_validate(
        observation(
            raw={
                "candidates": [
                    candidate(),
                    candidate("iteration_001/reward2.py", 0.5, duplicate=True, seconds=0.0),
                ]
            }
        )
    )
    original, copy = line.raw.candidates
    assert copy.duplicate
    assert not original.duplicate
    assert copy.score == original.score


def test_a_failed_candidate_carries_its_named_failure_and_traceback():
    error = {"kind": "exception", "message": "ZeroDivisionError", "traceback": "File reward1.py, line 3"}
    line = Observation.model_validate(observation(raw={"candidates": [candidate(score=None, error=error)]}))
    assert line.raw.candidates[0].error == workspace.CandidateError(**error)


def test_an_unnamed_failure_kind_is_refused():
    error = {"kind": "duplicate", "message": "seen before"}
    with pytest.raises(ValidationError, match="kind"):
        Observation.model_validate(observation(raw={"candidates": [candidate(score=None, error=error)]}))


def test_a_round_without_a_commit_has_no_candidates_and_costs_an_attempt_only():
    line = Observation.model_validate(
        observation(decision="no_commit", reward=None, commit=None, branch=None, parent=None, raw={})
    )
    assert line.raw.candidates == []
    with pytest.raises(ValidationError, match="no_commit"):
        Observation.model_validate(observation(decision="no_commit", reward=None))


@pytest.mark.parametrize(
    ("update", "words"),
    [
        ({"decision": "accepted", "reward": None}, "accepted round has a reward"),
        ({"decision": "rejected", "commit": None}, "rejected round names its commit"),
        ({"mode": "refine"}, "mode"),
        ({"commit": "not-a-sha"}, "commit"),
        ({"round": 0}, "round"),
        ({"surprise": 1}, "surprise"),
    ],
)
def test_an_inconsistent_observation_line_is_refused(update, words):
    with pytest.raises(ValidationError, match=words):
        Observation.model_validate(observation(**update))


def test_host_events_and_token_usage_ride_along_with_the_round():
    line = Observation.model_validate(
        observation(
            events=[
                {
                    "kind": "dropped_beyond_n_max",
                    "message": "N_max is 2.",
                    "file": "iteration_001/reward3.py",
                },
                {"kind": "mirror_restored", "message": "The mirror was edited and has been restored."},
            ],
            tokens={"prompt_tokens": 1200, "completion_tokens": 300},
        )
    )
    assert [event.kind for event in line.events] == ["dropped_beyond_n_max", "mirror_restored"]
    assert line.tokens is not None
    assert line.tokens.completion_tokens == 300
    assert Observation.model_validate(observation()).tokens is None


def _undescribed(model: type[BaseModel]) -> list[str]:
    schema = model.model_json_schema()
    missing = []
    for name, definition in [(model.__name__, schema), *schema.get("$defs", {}).items()]:
        for field, spec in definition.get("properties", {}).items():
            if not spec.get("description"):
                missing.append(f"{name}.{field}")
    return missing


@pytest.mark.parametrize("model", [Observation, RoundState, Lineage])
def test_every_field_carries_a_description_for_the_output_schema(model):
    assert _undescribed(model) == []


@pytest.mark.parametrize(
    ("update", "words"),
    [
        ({"samples_used": 21}, "exceed"),
        ({"attempts_used": 11}, "exceed"),
        ({"candidate_dir": "../elsewhere"}, "candidate_dir"),
        ({"state": "training"}, "state"),
        ({"deadline": "2030-01-01T00:00:00"}, "timezone"),
        ({"n_max": 0}, "n_max"),
    ],
)
def test_an_impossible_round_state_is_refused(update, words):
    with pytest.raises(ValidationError, match=words):
        RoundState.model_validate(round_state(**update))


def test_a_published_round_reads_back_the_same_and_is_read_only(tmp_path):
    layout = RunLayout(tmp_path / "run")
    published = RoundState.model_validate(round_state())
    write_round(layout, published)
    assert read_round(layout) == published
    assert stat.S_IMODE(layout.round_json.stat().st_mode) == 0o444

    later = published.model_copy(
        update={
            "state": "evaluating",
            "incumbent": Incumbent(file="iteration_003/reward1.py", score=0.9, commit=SHA_B),
            "deadline": datetime.now(UTC) + timedelta(minutes=5),
        }
    )
    write_round(layout, later)
    assert read_round(layout) == later
    assert sorted(p.name for p in layout.arbo_dir.iterdir()) == ["round.json"]


def test_reading_a_round_before_the_host_published_one_says_so(tmp_path):
    layout = RunLayout(tmp_path)
    with pytest.raises(RoundFileError, match="not published"):
        read_round(layout)
    layout.arbo_dir.mkdir(parents=True)
    layout.round_json.write_text("{}")
    with pytest.raises(RoundFileError, match="valid round"):
        read_round(layout)


def test_the_layout_places_every_path_as_the_design_lays_out(tmp_path):
    layout = RunLayout(str(tmp_path))
    relative = {
        name: getattr(layout, name).relative_to(tmp_path).as_posix()
        for name in [
            "run_toml",
            "workspace",
            "env_py",
            "task_md",
            "analysis_md",
            "mirror",
            "round_json",
            "host",
            "observations",
            "journal",
            "cache",
            "policies",
            "logs",
            "recording",
        ]
    }
    assert relative == {
        "run_toml": "run.toml",
        "workspace": "workspace",
        "env_py": "workspace/env.py",
        "task_md": "workspace/TASK.md",
        "analysis_md": "workspace/analysis.md",
        "mirror": "workspace/.arbo_history/observations.jsonl",
        "round_json": "workspace/.arbo/round.json",
        "host": "host",
        "observations": "host/observations.jsonl",
        "journal": "host/journal.jsonl",
        "cache": "host/cache",
        "policies": "host/policies",
        "logs": "host/logs",
        "recording": "recording.rrd",
    }
    assert layout.iteration_dir(7) == tmp_path / "workspace" / "iteration_007"
    assert RunLayout.iteration_name(1000) == "iteration_1000"
    with pytest.raises(ValueError, match="from 1"):
        RunLayout.iteration_name(0)
    assert not any(tmp_path.iterdir())
