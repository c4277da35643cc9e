"""The locomotion tasks: the contract, the tracking metric on hand-checked cases, commands, terrain, oracle."""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import oracle
import tasks
from tasks.ant import env as ant
from tasks.ant import terrain
from tasks.state import STATE_KEY, unpack
from tasks.walker_track import env as walker
from tests.conftest import ROOT, jobs_of

pytestmark = pytest.mark.mujoco

LOCOMOTION = ("ant_flat", "ant_rough", "walker_track")


@pytest.mark.parametrize("task_id", LOCOMOTION)
def test_each_locomotion_task_passes_check_task(task_id):
    report = tasks.check_task(tasks.make(task_id))
    low, high = tasks.make(task_id).spec.metric.range
    assert low <= report["metric_of_random_policy"] < high
    assert "healthy" in report["terms"]["reference"]


@pytest.mark.parametrize("task_id", LOCOMOTION)
def test_each_locomotion_task_trains_and_scores_its_reference_reward_on_the_quick_profile(task_id):
    task = tasks.make(task_id)
    [job] = jobs_of(task_id, [("reward.py", tasks.reference_reward_file(task).read_text())])
    result = oracle.evaluate(job)
    assert result.error is None, result.error
    low, high = task.spec.metric.range
    assert low <= result.score <= high
    assert result.series["tracking_score"].values == [result.score]
    assert {"rew_healthy", "gpt_reward"} <= set(result.series)


def test_a_step_tracking_error_adds_the_planar_speed_error_and_the_scaled_yaw_rate_error():
    state = {f.name: np.zeros(f.shape) for f in ant.STATE_FIELDS}
    state["base_lin_vel"] = np.array([0.3, 0.4, 7.0])  # the vertical speed is not tracked
    state["command_lin_vel"] = np.array([0.0, 0.0])
    state["base_yaw_rate"] = np.array(1.0)
    state["command_yaw_rate"] = np.array(-1.0)
    vector = np.concatenate([state[f.name].ravel() for f in ant.STATE_FIELDS] + [np.zeros(8)])
    assert ant.tracking_error(vector) == pytest.approx(0.5 + 0.5 * 2.0)
    state["base_lin_vel"] = np.array([40.0, 0.0, 0.0])
    vector = np.concatenate([state[f.name].ravel() for f in ant.STATE_FIELDS] + [np.zeros(8)])
    assert ant.tracking_error(vector) == ant.ERROR_CAP


def test_a_fall_bills_the_commanded_speed_for_every_step_it_removed():
    # 10 steps lived at 0.5 m/s error out of 400, commanded 1.2 m/s: 0.5 + 1.2 * 390 / 400.
    assert ant.episode_error([0.5] * 10, 1.2) == pytest.approx(0.5 + 1.17)
    assert walker.episode_error([0.25] * 1000, 1.0) == pytest.approx(0.25)
    assert ant.command_speed(np.array([0.6, -0.8, 0.4])) == pytest.approx(1.0 + 0.2)


def test_a_walker_that_collapses_pays_the_fall_charge_computed_by_hand():
    def collapse(obs):
        return np.zeros((len(obs), 6))  # no torque: the walker folds up and falls backwards

    seed = 7
    env = walker.make_env()
    env.reset(seed=seed)
    command = env.command
    data = env.unwrapped.data
    errors, x = [], float(data.qpos[0])
    for _ in range(walker.EPISODE_STEPS):
        _, _, terminated, truncated, _ = env.step(np.zeros(6))
        errors.append(abs((data.qpos[0] - x) / 0.008 - command))
        x = float(data.qpos[0])
        if terminated or truncated:
            break
    lived = len(errors)
    assert terminated, "the torque-free walker should fall"
    assert lived < 200
    by_hand = -(sum(errors) / lived + command * (1000 - lived) / 1000)
    assert walker.tracking_score(collapse, [seed]) == pytest.approx(by_hand, rel=1e-9)
    # Falling costs more than standing still (-command) would.
    assert by_hand < -command


def test_an_ant_that_stands_still_scores_minus_its_commands_speed():
    seeds = [3, 4]
    envs = [ant.make_env() for _ in seeds]
    speeds = [ant.command_speed(env.reset(seed=s)[0][27:30]) for env, s in zip(envs, seeds, strict=True)]
    score = ant.tracking_score(lambda obs: np.zeros((len(obs), 8)), seeds)
    # An ant holding its servos at the middle of their ranges settles on its legs and does not move.
    assert score == pytest.approx(-np.mean(speeds), abs=0.02)


def test_the_ant_servos_hold_the_joint_angles_its_action_maps_onto_the_joint_ranges():
    env = ant.make_env()
    env.reset(seed=0)
    model, data = env.unwrapped.model, env.unwrapped.data
    action = np.random.default_rng(0).uniform(-0.8, 0.8, size=8)
    for _ in range(40):
        _, _, terminated, _, info = env.step(action)
        assert not terminated
    state, _ = unpack(ant.STATE_FIELDS, (8,), info[STATE_KEY])
    for i, a in enumerate(action):  # the action is in actuator order, the state's joints in model order
        joint = model.actuator_trnid[i, 0]
        low, high = model.jnt_range[joint]
        target = low + (a + 1) / 2 * (high - low)
        assert data.qpos[model.jnt_qposadr[joint]] == pytest.approx(target, abs=0.02)
    # Holding a pose under the ant's weight takes little of the torque the servos have.
    assert np.all(np.abs(state["joint_torque"]) < 0.1 * ant.TORQUE_LIMIT)
    assert np.array_equal(state["joint_pos"], data.qpos[7:15])


COMMANDS = [
    # module, command range, where the command sits in the observation, its state field
    (ant, ant.COMMAND_LOW, ant.COMMAND_HIGH, slice(27, 30), "command_lin_vel"),
    (walker, walker.COMMAND_LOW, walker.COMMAND_HIGH, slice(17, 18), "command_speed"),
]


@pytest.mark.parametrize(("module", "low", "high", "in_obs", "field"), COMMANDS)
def test_commands_are_drawn_per_episode_within_range_and_reproduced_by_the_seed(
    module, low, high, in_obs, field
):
    env = module.make_env()
    obs, _ = env.reset(seed=11)
    expected = np.atleast_1d(np.random.default_rng(11).uniform(low, high))
    assert np.allclose(np.atleast_1d(env.command), expected)
    assert np.allclose(obs[in_obs], expected)
    later = []
    for _ in range(20):
        later.append(np.atleast_1d(env.reset()[0][in_obs]).copy())
    later = np.array(later)
    assert np.all(later >= low)
    assert np.all(later <= high)
    assert len({tuple(c) for c in later}) == 20, "every unseeded reset draws a new command"
    env.reset(seed=11)
    assert np.allclose(np.atleast_1d(env.command), expected)
    _, _, _, _, info = env.step(env.action_space.sample())
    state, _ = unpack(module.STATE_FIELDS, env.action_space.shape, info[STATE_KEY])
    assert np.allclose(np.atleast_1d(state[field]), expected[: state[field].size])


def test_the_rough_ground_is_the_seeded_heightfield_and_ground_height_matches_mujoco():
    heights = terrain.terrain_heights()
    assert np.array_equal(heights, terrain.terrain_heights())
    assert set(np.unique(heights).round(6)) == {0.0, 0.02, 0.04, 0.06, 0.08}
    env = ant.make_env("rough")
    env.reset(seed=0)
    model, data = env.unwrapped.model, env.unwrapped.data
    geom = np.zeros(1, np.int32)
    for x, y in np.random.default_rng(0).uniform(-25, 25, size=(50, 2)):
        top = np.array([x, y, 2.0])
        distance = mujoco.mj_ray(model, data, top, np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
        assert 2.0 - distance == pytest.approx(terrain.height_at(heights, x, y), abs=1e-9)


def test_arbo_tasks_lists_each_locomotion_task_with_its_metric_budget_and_measured_time():
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "tasks"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "COLUMNS": "250"},
    )
    assert done.returncode == 0, done.stderr
    for task_id in LOCOMOTION:
        row = next(line for line in done.stdout.splitlines() if line.split()[:1] == [task_id])
        standard = tasks.make(task_id).spec.profile("standard")
        assert "tracking_score" in row
        assert f"standard {standard.timesteps:,}" in row
        measured = standard.seconds
        assert (f"{measured / 60:.1f} min" if measured is not None else "not measured") in row
