"""Rewards per rollout: the same training as rewards per step, and every failure still named exactly."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

import oracle
import tasks
from oracle.messages import CheckpointEvent, DoneEvent, LearnerJob
from oracle.training import run_learner
from tests.conftest import REFERENCE, TIGHT, quick

ROLLOUT = 512
"""Reacher's n_steps with one env: the states of one rollout batch."""


def job_for(task_id: str, workdir: Path) -> LearnerJob:
    workdir.mkdir()
    return LearnerJob(
        task=task_id,
        code=tasks.reference_reward_file(tasks.make(task_id)).read_text(),
        filename="reference_reward.py",
        seed=0,
        profile="quick",
        timesteps=tasks.make(task_id).spec.profile("quick").timesteps,
        workdir=str(workdir),
        limits=oracle.SandboxLimits(),
    )


def learn(task_id: str, reward_batch: str | None, workdir: Path) -> tuple[list[CheckpointEvent], DoneEvent]:
    """One real learner process on the task's quick profile with its reference reward."""
    job = job_for(task_id, workdir).model_copy(update={"reward_batch": reward_batch})
    events: list = []
    assert run_learner(job, workdir / "learner.log", events.append) == 0
    assert isinstance(events[-1], DoneEvent), events[-1]
    return [e for e in events if isinstance(e, CheckpointEvent)], events[-1]


# Reacher is the one proof of the default run; the wide layout's (two learners of 16 envs) is slow.
@pytest.mark.mujoco
@pytest.mark.parametrize("task_id", ["reacher", pytest.param("pusher", marks=pytest.mark.slow)])
def test_ppo_asks_per_rollout_by_default_and_trains_the_same_checkpoints_bit_for_bit_as_per_step(
    task_id, tmp_path
):
    # Reacher: one env, an episode truncated every 50 steps (SB3's time-limit bootstrap on every tenth of
    # the rollout); pusher: the wide layout, 16 envs normalised together, truncated every 100 steps.
    per_step, step_done = learn(task_id, "step", tmp_path / "step")
    per_rollout, rollout_done = learn(task_id, None, tmp_path / "default")
    assert rollout_done.reward_batch == "rollout"  # PPO's default
    assert [c.timesteps for c in per_rollout] == [c.timesteps for c in per_step]
    assert len(per_step) >= 2
    # The files' hashes: policy weights, optimiser-trained values and observation statistics, byte for byte.
    assert [c.sha256 for c in per_rollout] == [c.sha256 for c in per_step]
    assert rollout_done.series == step_done.series
    assert "gpt_reward" in rollout_done.series


@pytest.mark.mujoco
def test_a_result_says_how_much_of_its_training_waited_for_the_rewards(reference_result):
    assert reference_result.error is None
    assert 0.0 < reference_result.reward_seconds < reference_result.train_seconds


def on_call(number: int, action: str) -> str:
    """A reward that behaves like Reacher's reference until its `number`-th call, then does `action`."""
    body = REFERENCE.split('"""', 2)[2]
    signature = "def compute_reward(state, action):\n"
    assert signature in body
    hook = textwrap.indent(
        f"global CALLS\nCALLS += 1\nif CALLS == {number}:\n" + textwrap.indent(action, "    "), "    "
    )
    return "CALLS = 0\n" + body.replace(signature, signature + hook + "\n")


# The 317th state of the second rollout: step 317 of its 512; episodes are 50 steps long, so it is
# episode step 29 of the 17th episode.
DEEP = ROLLOUT + 317
EPISODE_STEP = (DEEP - 1) % 50 + 1


@pytest.mark.slow  # a learner trained into its second rollout: 25-55 s on the busy 2 cores here
@pytest.mark.mujoco
def test_a_reward_that_hangs_on_one_state_deep_inside_a_rollout_batch_times_out_naming_that_step():
    result = quick(on_call(DEEP, "while True:\n    pass\n"))
    assert result.error.kind == "timeout", result.error
    message = result.error.message
    assert f"longer than {TIGHT.call_seconds:g} s" in message
    assert f"step 317 of the rollout's {ROLLOUT}" in message
    assert f"at episode step {EPISODE_STEP}" in message
    assert f"'step': {EPISODE_STEP:.1f}" in message  # the state it hung on
    assert result.timesteps == ROLLOUT  # the first rollout trained; the second never finished
    assert result.score is None


@pytest.mark.slow  # a learner trained into its second rollout: 25-55 s on the busy 2 cores here
@pytest.mark.mujoco
def test_a_nan_at_one_step_of_a_rollout_batch_names_that_step_and_its_state():
    result = quick(on_call(DEEP, "return 0.0, {'distance': float('nan'), 'control': 0.0}\n"))
    assert result.error.kind == "nan_reward", result.error
    message = result.error.message
    assert message.startswith(f"term 'distance' was nan at episode step {EPISODE_STEP} ")
    assert f"step 317 of the rollout's {ROLLOUT}" in message
    assert f"'step': {EPISODE_STEP:.1f}" in message
    assert "action: [" in message
    assert result.series["rew_distance"].timesteps == [ROLLOUT]  # the curve up to the failed rollout
    assert result.score is None


@pytest.mark.slow  # a learner trained into its second rollout: 25-55 s on the busy 2 cores here
@pytest.mark.mujoco
def test_an_exception_deep_inside_a_rollout_batch_names_the_step_and_keeps_the_candidates_traceback():
    result = quick(on_call(DEEP, "raise KeyError('target')\n"), file="iteration_002/reward1.py")
    assert result.error.kind == "exception"
    assert "KeyError in compute_reward: 'target'" in result.error.message
    assert f"step 317 of the rollout's {ROLLOUT}" in result.error.message
    assert 'File "iteration_002/reward1.py"' in result.error.traceback
    assert "reward_worker.py" not in result.error.traceback


FORGER = """
import json, os, stat, struct

# Write a failure report of the oracle's own kind into the worker's reply pipe, before the worker can.
report = json.dumps({"kind": "internal", "message": "the oracle broke, not me"}).encode()
for name in os.listdir("/proc/self/fd"):
    try:
        fd = int(name)
        flags = int(open(f"/proc/self/fdinfo/{fd}").read().split("flags:")[1].split()[0], 8)
        if flags & os.O_ACCMODE == os.O_WRONLY and stat.S_ISFIFO(os.fstat(fd).st_mode):
            os.write(fd, struct.pack("<BI", 1, len(report)) + report)
    except (OSError, ValueError, IndexError):
        pass

def compute_reward(state, action):
    return 0.0, {}
"""


@pytest.mark.mujoco
def test_a_reward_cannot_forge_a_failure_of_the_oracles_own_kind():
    result = quick(FORGER)
    assert result.error.kind == "contract", result.error
    assert "malformed failure report" in result.error.message
    assert "internal" in result.error.traceback  # what it tried to claim, shown to whoever reads it


@pytest.mark.slow  # two traffic learners: ~35 s here
@pytest.mark.sumo
def test_dqn_asks_for_rewards_per_step_and_refuses_to_defer_them_to_a_rollouts_end(tmp_path):
    # DQN stores each reward in its replay buffer and learns from it at once (train_freq 1).
    _, done = learn("traffic-tiny", None, tmp_path / "default")
    assert done.reward_batch == "step"
    job = LearnerJob.model_validate(
        {**job_for("traffic-tiny", tmp_path / "rollout").model_dump(), "reward_batch": "rollout"}
    )
    events: list = []
    run_learner(job, tmp_path / "rollout.log", events.append)
    assert events[-1].kind == "internal"
    assert "rewards per rollout need an on-policy learner" in events[-1].traceback
