"""The messages between the oracle's processes: one model each, and a renamed field fails loudly."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from pydantic import ValidationError

import oracle
from oracle import messages
from oracle.messages import (
    LEARNER_EVENT,
    SCORER_EVENT,
    CheckpointEvent,
    DoneEvent,
    FailedEvent,
    GateAnswer,
    IsolationEvent,
    LearnerJob,
    ProgressEvent,
    ScoredEvent,
    ScoreRequest,
    ScorerStart,
    WorkerFailure,
    WorkerInit,
)
from oracle.results import Series

WORKER = Path(oracle.__file__).with_name("reward_worker.py")


def keys_read_from(name: str, source: Path) -> set[str]:
    """Every constant key the source reads from the variable `name`: name["k"] and name.get("k")."""
    keys = set()
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == name:
            keys.add(node.slice.value)
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "get"
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == name
        ):
            keys.add(node.args[0].value)
    return keys


def test_the_reward_worker_reads_exactly_the_fields_of_its_init_message():
    # The worker imports nothing of ours, so it cannot use the model: its reads are checked against it.
    assert keys_read_from("init", WORKER) == set(WorkerInit.model_fields)


def test_the_reward_worker_reports_a_failure_with_exactly_the_fields_of_its_model():
    tree = ast.parse(WORKER.read_text())
    (report,) = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "report"]
    (payload,) = [n for n in ast.walk(report) if isinstance(n, ast.Dict)]
    assert {k.value for k in payload.keys} == set(WorkerFailure.model_fields)


LEARNER_EVENTS = [
    IsolationEvent(isolation="namespaces"),
    ProgressEvent(timesteps=512, total=2048, means={"gpt_reward": -0.5, "rew_distance": -0.4}),
    CheckpointEvent(timesteps=1024, path="/tmp/x/step_000001024.pt", sha256="ab" * 32),
    CheckpointEvent(timesteps=1024, path="/tmp/x/step_000001024.pt", sha256="ab" * 32, awaits=True),
    DoneEvent(
        series={"gpt_reward": Series(timesteps=[512], values=[-0.5])},
        log=["a"],
        timesteps=2048,
        reward_seconds=0.1,
        reward_batch="rollout",
    ),
    DoneEvent(series={}, log=[], timesteps=1024, reward_seconds=0.1, reward_batch="rollout", stopped=True),
    FailedEvent(kind="nan_reward", message="term 'x' was nan", timesteps=512),
]


@pytest.mark.parametrize("event", LEARNER_EVENTS, ids=lambda e: e.event)
def test_every_learner_event_reads_back_as_itself(event):
    assert LEARNER_EVENT.validate_json(event.model_dump_json()) == event


def test_a_learner_event_with_a_renamed_field_is_refused_naming_the_field():
    line = ProgressEvent(timesteps=512, total=2048, means={}).model_dump_json().replace('"total"', '"budget"')
    with pytest.raises(ValidationError) as refused:
        LEARNER_EVENT.validate_json(line)
    assert "budget" in str(refused.value)
    assert "total" in str(refused.value)


def test_an_event_of_a_kind_nobody_sends_is_refused():
    with pytest.raises(ValidationError, match="event"):
        LEARNER_EVENT.validate_json('{"event": "finished", "timesteps": 1}')
    with pytest.raises(ValidationError, match="event"):
        SCORER_EVENT.validate_json('{"event": "progress", "timesteps": 1}')


def test_the_jobs_refuse_unknown_fields_and_read_back_as_themselves():
    job = LearnerJob(
        task="reacher",
        code="x",
        filename="r.py",
        seed=0,
        profile="quick",
        timesteps=2048,
        workdir="/tmp/w",
        limits=oracle.SandboxLimits(call_seconds=3.0),
    )
    assert LearnerJob.model_validate_json(job.model_dump_json()) == job
    with pytest.raises(ValidationError, match="time_steps"):
        LearnerJob.model_validate({**job.model_dump(), "time_steps": 10})
    scorer = ScorerStart(task="reacher", episodes=10, on_records=True)
    assert ScorerStart.model_validate_json(scorer.model_dump_json()) == scorer
    request = ScoreRequest(kind="record", timesteps=1, path="p", sha256="s")
    assert ScoreRequest.model_validate_json(request.model_dump_json()).path == "p"
    with pytest.raises(ValidationError, match="kind"):
        ScoreRequest.model_validate({**request.model_dump(), "kind": "policy"})
    assert SCORER_EVENT.validate_json(ScoredEvent(timesteps=1, value=0.5).model_dump_json()).value == 0.5


def test_a_gate_answer_is_stop_or_go_on_and_nothing_else():
    assert GateAnswer.model_validate_json('{"stop": true}') == GateAnswer(stop=True)
    assert GateAnswer.model_validate_json('{"stop": false, "cpu": 1}').cpu == 1
    with pytest.raises(ValidationError):
        GateAnswer.model_validate_json('{"stop": false, "score": 1.0}')


def test_the_worker_may_not_claim_a_failure_only_the_oracle_decides():
    for kind in ("timeout", "killed", "internal", "nan_reward"):
        with pytest.raises(ValidationError):
            WorkerFailure.model_validate_json(f'{{"kind": "{kind}", "message": "m"}}')
    assert WorkerFailure.model_validate_json('{"kind": "exception", "message": "m", "row": 3}').row == 3


def test_every_message_forbids_fields_it_does_not_declare():
    models = [m for m in vars(messages).values() if isinstance(m, type) and issubclass(m, messages.Message)]
    assert len(models) >= 12
    for model in models:
        assert model.model_config["extra"] == "forbid", model.__name__
