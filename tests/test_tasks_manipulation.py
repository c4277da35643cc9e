"""The manipulation tasks (pusher, adroit_door): contract, rewards against the benchmarks' own, metric,
and a real quick training through the oracle."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import oracle
import tasks
from tasks.state import STATE_KEY, unpack
from tests.conftest import ROOT, jobs_of

pytestmark = pytest.mark.mujoco

MANIPULATION = ["pusher", "adroit_door"]


def load_reward(path):
    namespace: dict = {}
    exec(compile(path.read_text(), str(path), "exec"), namespace)
    return namespace["compute_reward"]


def rollout(task, steps: int, seed: int = 0):
    """(state, action) after each step of a random-action rollout of the task's rewardless env."""
    env = task.make_env()
    env.reset(seed=seed)
    env.action_space.seed(seed)
    out = []
    for _ in range(steps):
        _, reward, _, _, info = env.step(env.action_space.sample())
        assert reward == 0.0
        out.append(unpack(task.spec.state, task.spec.action_shape, info[STATE_KEY].copy()))
    env.close()
    return out


@pytest.mark.parametrize("task_id", MANIPULATION)
def test_each_manipulation_task_passes_check_task(task_id):
    report = tasks.check_task(tasks.make(task_id))
    assert set(report["terms"]) == {"reference", "sparse"}
    assert report["metric_of_random_policy"] == 0.0  # random flailing never succeeds


@pytest.mark.parametrize("task_id", MANIPULATION)
def test_each_manipulation_task_trains_and_scores_on_its_quick_profile(task_id):
    task = tasks.make(task_id)
    code = tasks.reference_reward_file(task).read_text()
    [job] = jobs_of(task_id, [("reference_reward.py", code)])
    result = oracle.evaluate(job)
    assert result.error is None, result.error
    assert 0.0 <= result.score <= 1.0
    assert len(result.series["success_rate"].values) == task.spec.profile("quick").checkpoints
    assert result.timesteps >= task.spec.profile("quick").timesteps
    assert "gpt_reward" in result.series


def test_the_pusher_reference_reward_is_pusher_v5s_own_reward():
    # Same seed and actions through the native env and our rewardless one: the rewritten reward must
    # reproduce gymnasium's at every step, term by term.
    task = tasks.make("pusher")
    reward = load_reward(tasks.reference_reward_file(task))
    native = gym.make("Pusher-v5")
    native.reset(seed=3)
    native.action_space.seed(3)
    for state, action in rollout(task, 100, seed=3):  # one whole episode
        _, native_reward, _, _, info = native.step(action)
        total, terms = reward(state, action)
        assert total == pytest.approx(native_reward, abs=1e-9)
        assert terms["near"] == pytest.approx(info["reward_near"], abs=1e-9)
        assert terms["dist"] == pytest.approx(info["reward_dist"], abs=1e-9)
    native.close()


def test_the_pusher_world_steps_as_pusher_v5_and_its_state_is_read_from_that_world():
    # The task env skips Pusher-v5's own reward and writes the state in whole-array operations: same
    # seed and actions (out-of-range ones too) must give Pusher-v5's observations and episode ends bit
    # for bit, over an episode boundary, and the state must be that world's bodies, joints and actions.
    from tasks.pusher import env as pusher

    task = tasks.make("pusher")
    ours = task.make_env()
    native = gym.make("Pusher-v5", max_episode_steps=pusher.EPISODE_STEPS)
    fields, shape = task.spec.state, task.spec.action_shape
    actions = np.random.default_rng(7).uniform(-3.0, 3.0, size=(250, 7)).astype(np.float32)
    obs, _ = ours.reset(seed=7)
    native_obs, _ = native.reset(seed=7)
    assert np.array_equal(obs, native_obs)
    data = native.unwrapped.data
    before = {body: data.body(body).xpos.copy() for body in ("tips_arm", "object")}
    prev, step = np.zeros(7), 0
    for action in actions:
        obs, reward, terminated, truncated, info = ours.step(action)
        clipped = np.clip(action.astype(np.float64), -2.0, 2.0)
        native_obs, _, native_terminated, native_truncated, _ = native.step(clipped)
        assert np.array_equal(obs, native_obs)
        assert (reward, terminated, truncated) == (0.0, native_terminated, native_truncated)
        step += 1
        state, packed_action = unpack(fields, shape, info[STATE_KEY])
        for field, body in [("fingertip", "tips_arm"), ("object", "object")]:
            assert np.array_equal(state[f"{field}_pos"], data.body(body).xpos)
            assert np.array_equal(
                state[f"{field}_vel"], (data.body(body).xpos - before[body]) / native.unwrapped.dt
            )
            before[body] = data.body(body).xpos.copy()
        assert np.array_equal(state["goal_pos"], data.body("goal").xpos)
        assert np.array_equal(state["joint_angles"], data.qpos[:7])
        assert np.array_equal(state["joint_velocities"], data.qvel[:7])
        assert np.array_equal(state["prev_action"], prev)
        assert np.array_equal(packed_action, clipped)
        assert (state["step"], state["episode_steps"]) == (step, pusher.EPISODE_STEPS)
        prev = clipped
        if truncated:
            obs, _ = ours.reset()
            native_obs, _ = native.reset()
            assert np.array_equal(obs, native_obs)
            before = {body: data.body(body).xpos.copy() for body in ("tips_arm", "object")}
            prev, step = np.zeros(7), 0
    assert step == 50  # two whole episodes and half of a third
    ours.close()
    native.close()


def test_the_door_rewards_are_the_benchmarks_with_the_reach_sign_of_the_original():
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    task = tasks.make("adroit_door")
    dense = load_reward(tasks.reference_reward_file(task))
    sparse = load_reward(tasks.sparse_reward_file(task))
    native_dense = gym.make("AdroitHandDoor-v1")
    native_sparse = gym.make("AdroitHandDoorSparse-v1")
    native_dense.reset(seed=5)
    native_sparse.reset(seed=5)
    for state, action in rollout(task, 60, seed=5):
        _, dense_reward, *_ = native_dense.step(action)
        _, sparse_reward, *_ = native_sparse.step(action)
        total, terms = dense(state, action)
        reach = float(np.linalg.norm(state["palm_pos"] - state["handle_pos"]))
        # gymnasium-robotics 1.4.2 adds +0.1 x reach where the original subtracts it.
        assert total == pytest.approx(dense_reward - 0.2 * reach, abs=1e-9)
        assert terms["reach"] == pytest.approx(-0.1 * reach)
        assert sparse(state, action)[0] == sparse_reward
    native_dense.close()
    native_sparse.close()


def test_the_pusher_metric_counts_an_object_on_the_goal_marker_and_nothing_else():
    from tasks.pusher import env

    goal = np.array([0.45, -0.05, -0.323])
    near = {"object_pos": goal + np.array([0.079, 0.0, 0.048]), "goal_pos": goal}
    far = {"object_pos": goal + np.array([0.06, 0.06, 0.048]), "goal_pos": goal}  # 0.085 m away in the plane
    assert env.is_success(near)
    assert not env.is_success(far)

    def still(obs):
        return np.zeros((len(obs), 7))

    # Objects start at least 0.17 m from the goal and a still arm never touches them.
    assert env.success_rate(still, [1_000_000 + i for i in range(5)]) == 0.0


def test_the_door_counts_as_opened_only_after_more_than_25_open_steps():
    from tasks.adroit_door import env

    assert not env.is_success({"open_steps": np.array(25.0)})
    assert env.is_success({"open_steps": np.array(26.0)})


def test_the_door_state_counts_the_steps_the_door_stood_open():
    # Force the hinge open from outside the policy and watch the counter the metric relies on.
    task = tasks.make("adroit_door")
    door = task.make_env()
    door.reset(seed=0)
    base = door.unwrapped
    hinge = base.model.jnt_qposadr[base.model.joint("door_hinge").id]
    counts = []
    for step in range(6):
        if step >= 3:
            base.data.qpos[hinge] = 1.5
        _, _, _, _, info = door.step(np.zeros(28))
        state, _ = unpack(task.spec.state, task.spec.action_shape, info[STATE_KEY])
        counts.append(float(state["open_steps"]))
    door.close()
    assert counts[:3] == [0.0, 0.0, 0.0]
    assert counts[3:] == [1.0, 2.0, 3.0]


def test_arbo_tasks_lists_each_manipulation_task_with_metric_unit_and_measured_time():
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "tasks"],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
        cwd=ROOT,
        check=True,
    )
    # Piped, the table is as wide as it needs: one line per task, the id first.
    rows = {line.split()[0]: line for line in done.stdout.splitlines() if line.strip()}
    for task_id in MANIPULATION:
        spec = tasks.make(task_id).spec
        assert "success_rate" in rows[task_id]
        assert "timesteps" in rows[task_id]
        seconds = spec.profile("standard").seconds
        measured = "not measured" if seconds is None else f"{seconds / 60:.1f} min"
        assert measured in rows[task_id]
