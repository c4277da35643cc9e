"""What an agent is told about its task: the facts come from the spec the oracle trains with, the world's
numbers from the live environment, the noise from the suite record; TASK.md and `.arbo/task.json` say
the same."""

from __future__ import annotations

import os

import pytest

import tasks
from arbo_mcp.host.loop import create_run
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.workspace import TaskFacts, read_task_facts, write_task_facts
from tasks.world_facts import measure, suite_spread


def family_mark(task_id: str):
    if task_id.startswith("traffic-"):
        return pytest.mark.sumo
    if task_id == "grid_case14":
        return pytest.mark.grid
    return pytest.mark.mujoco


@pytest.mark.parametrize("task_id", [pytest.param(t, marks=family_mark(t)) for t in tasks.registered()])
def test_every_tasks_recorded_world_is_what_its_live_environment_measures(task_id):
    spec = tasks.make(task_id).spec
    measured = measure(task_id)
    assert [fact.model_dump() for fact in spec.world] == measured["world"]
    assert (spec.episode_steps, spec.step_seconds) == (measured["episode_steps"], measured["step_seconds"])


@pytest.mark.parametrize("task_id", tasks.registered())
def test_every_reference_spread_is_the_range_the_suite_record_holds(task_id):
    spread = tasks.make(task_id).spec.reference_spread
    recorded = suite_spread(task_id)
    if recorded is None:
        assert spread is None
        return
    assert spread is not None
    assert spread.model_dump(exclude={"source"}) == {**recorded, "seeds": tuple(recorded["seeds"])}
    assert spread.low <= spread.mean <= spread.high


@pytest.mark.parametrize(
    ("task_id", "algorithm", "gamma", "normalised", "trajectories"),
    [("reacher", "PPO", 0.9, True, True), ("traffic-cologne1", "DQN", 0.99, False, False)],
)
def test_the_agents_facts_are_the_specs_training_configuration(
    task_id, algorithm, gamma, normalised, trajectories
):
    spec = tasks.make(task_id).spec
    facts = spec.agent_facts("quick")
    training = facts.training
    assert (training.algorithm, training.gamma) == (algorithm, gamma)
    assert (training.normalize_reward, training.normalize_obs) == (normalised, normalised)
    assert training.timesteps == spec.profile("quick").timesteps
    assert training.hyperparameters == spec.training.hyperparameters
    assert facts.state_fields == tuple(f.name for f in spec.state)
    assert facts.records_trajectories is trajectories


@pytest.mark.parametrize(
    ("task_id", "algorithm", "gamma"), [("reacher", "PPO", "0.9"), ("traffic-cologne1", "DQN", "0.99")]
)
def test_a_new_run_holds_task_md_with_its_training_and_the_facts_file_the_server_reads(
    tmp_path, task_id, algorithm, gamma
):
    config = RunConfig(
        run_id="facts", task=task_id, profile="quick", budget=4, max_attempts=4, n_max=2, agent="none"
    )
    layout = create_run(tmp_path, config)
    text = layout.task_md.read_text()
    training = text[text.index("## How your reward is trained") : text.index("## The world in numbers")]
    assert f"stable-baselines3 {algorithm}" in training
    assert f"gamma = {gamma}" in training
    assert "quick profile" in training
    assert "- control step:" in text
    assert read_task_facts(layout.task_facts) == tasks.make(task_id).spec.agent_facts("quick")


def facts() -> TaskFacts:
    return tasks.make("reacher").spec.agent_facts("quick")


def test_the_facts_file_round_trips_and_is_left_read_only(tmp_path):
    path = tmp_path / ".arbo" / "task.json"
    write_task_facts(path, facts())
    assert read_task_facts(path) == facts()
    assert os.stat(path).st_mode & 0o777 == 0o444


def test_the_server_reads_no_facts_through_a_link_a_fifo_an_oversized_or_a_broken_file(tmp_path):
    real = tmp_path / "real.json"
    write_task_facts(real, facts())
    link = tmp_path / "link.json"
    link.symlink_to(real)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    big = tmp_path / "big.json"
    big.write_text(" " * 300_000 + real.read_text())
    broken = tmp_path / "broken.json"
    broken.write_text('{"task_id": "reacher"}')
    for path in (link, fifo, big, broken, tmp_path / "absent.json", tmp_path):
        assert read_task_facts(path) is None, path.name
