"""The task contract: registry, check_task on the real Reacher task and on deliberately broken ones."""

from __future__ import annotations

import shutil
from pathlib import Path

import gymnasium as gym
import pytest

import tasks
from tasks.reacher import ReacherTask

pytestmark = pytest.mark.mujoco


def test_reacher_passes_check_task():
    report = tasks.check_task(tasks.make("reacher"))
    assert report["terms"] == {"reference": ["control", "distance"], "sparse": ["success"]}
    assert 0.0 <= report["metric_of_random_policy"] <= 1.0


def test_an_unknown_task_names_the_registered_ones():
    with pytest.raises(tasks.UnknownTaskError, match=r"registered tasks: .*reacher"):
        tasks.make("no-such-task")


def test_making_the_registry_imports_no_simulator():
    import subprocess
    import sys

    probe = (
        "import sys, tasks; tasks.registered(); print('mujoco' in sys.modules, 'gymnasium' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


class NativeRewardTask(ReacherTask):
    """Forgot to remove the env's own reward."""

    def make_env(self):
        return gym.make("Reacher-v5")


class UndocumentedFieldTask(ReacherTask):
    def __init__(self, root: Path):
        super().__init__()
        self.root = root


class OutOfRangeMetricTask(ReacherTask):
    def evaluate_policy(self, policy, seeds):
        return 1.5


class ShortSpecTask(ReacherTask):
    """The spec forgets a field the env produces."""

    def __init__(self):
        super().__init__()
        self.spec = self.spec.model_copy(update={"state": self.spec.state[:-1]})


def copy_task_files(tmp_path: Path, edit) -> Path:
    root = tmp_path / "task"
    shutil.copytree(ReacherTask.root, root, ignore=shutil.ignore_patterns("__pycache__"))
    edit(root)
    return root


def test_check_task_refuses_an_env_that_still_pays_its_own_reward():
    with pytest.raises(tasks.TaskCheckError, match=r"returned reward -?\d.* it must be rewardless \(0\)"):
        tasks.check_task(NativeRewardTask())


def test_check_task_refuses_a_state_field_env_py_does_not_document(tmp_path):
    def drop_docs(root: Path) -> None:
        text = (root / "env.py").read_text().replace('"fingertip_vel"', '"tip_velocity"')
        (root / "env.py").write_text(text)

    with pytest.raises(tasks.TaskCheckError, match=r"does not document the state fields \['fingertip_vel'\]"):
        tasks.check_task(UndocumentedFieldTask(copy_task_files(tmp_path, drop_docs)))


def test_check_task_refuses_a_reference_reward_that_breaks_the_contract(tmp_path):
    def break_reward(root: Path) -> None:
        (root / "reference_reward.py").write_text("def compute_reward(state):\n    return 0.0, {}\n")

    with pytest.raises(
        tasks.TaskCheckError, match=r"reference_reward.py breaks the reward contract: .*two positional"
    ):
        tasks.check_task(UndocumentedFieldTask(copy_task_files(tmp_path, break_reward)))


def test_check_task_refuses_a_missing_env_py(tmp_path):
    with pytest.raises(tasks.TaskCheckError, match=r"env\.py is missing"):
        tasks.check_task(
            UndocumentedFieldTask(copy_task_files(tmp_path, lambda root: (root / "env.py").unlink()))
        )


def test_check_task_refuses_a_metric_outside_its_declared_range():
    with pytest.raises(
        tasks.TaskCheckError, match=r"metric returned 1.5, outside its declared range \[0.0, 1.0\]"
    ):
        tasks.check_task(OutOfRangeMetricTask())


def test_check_task_refuses_a_spec_that_does_not_match_the_env_state():
    with pytest.raises(tasks.TaskCheckError, match="has 16 values; the spec's state and action need 15"):
        tasks.check_task(ShortSpecTask())
