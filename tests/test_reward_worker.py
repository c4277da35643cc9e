"""The sandboxed reward worker on batches of several steps: answers in order, limits per step."""

from __future__ import annotations

import os
import pwd
import tempfile
import textwrap

import numpy as np
import pytest

import oracle
from oracle.errors import CandidateFailure
from oracle.sandbox import WORKER_HOME_PLACES, RewardWorker, namespaces_available, worker_home_place

FIELDS = [("x", (2,)), ("step", ())]
ENVS = 2
ROW = 2 + 1 + 1  # x, step, a scalar action


def worker(tmp_path, code: str, call_seconds: float = 2.0, max_rows: int = 64) -> RewardWorker:
    limits = oracle.SandboxLimits(call_seconds=call_seconds, load_seconds=20.0)
    return RewardWorker(
        code=textwrap.dedent(code),
        filename="reward.py",
        fields=FIELDS,
        action_shape=(),
        n_envs=ENVS,
        limits=limits,
        log_path=tmp_path / "reward.log",
        max_rows=max_rows,
    )


def batch(steps: int) -> np.ndarray:
    rows = np.zeros((steps * ENVS, ROW))
    rows[:, 0] = np.arange(steps * ENVS)  # x[0]: the row's own index
    rows[:, 2] = np.repeat(np.arange(1, steps + 1), ENVS)  # step
    return rows


SUM = """
def compute_reward(state, action):
    assert state["step"].shape == () and state["x"].shape == (2,) and not state["x"].flags.writeable
    return float(state["x"][0]), {"step": float(state["step"])}
"""


def test_a_batch_of_many_steps_comes_back_row_for_row_in_order_and_so_does_one_step(tmp_path):
    with worker(tmp_path, SUM) as w:
        values = w.compute(batch(20))
        assert w.term_names == ["step"]
        np.testing.assert_array_equal(values[:, 0], np.arange(40))
        np.testing.assert_array_equal(values[:, 1], np.repeat(np.arange(1, 21), ENVS))
        np.testing.assert_array_equal(w.compute(batch(1))[:, 0], [0, 1])


def test_a_batch_that_is_not_whole_steps_is_refused_before_it_is_sent(tmp_path):
    with worker(tmp_path, SUM) as w, pytest.raises(ValueError, match="k \\* 2"):
        w.compute(batch(2)[:3])


SLOW = """
import time

def compute_reward(state, action):
    time.sleep(0.15)
    return 0.0, {}
"""


def test_the_call_limit_holds_per_step_so_a_batch_may_take_longer_than_one_call(tmp_path):
    # Each step takes 2 x 0.15 s, under its 0.5 s; the batch of 5 steps takes 1.5 s, over one call's.
    with worker(tmp_path, SLOW, call_seconds=0.5) as w:
        assert w.compute(batch(5)).shape == (10, 1)


HANG = """
def compute_reward(state, action):
    while state["x"][0] == 7:
        pass
    return 0.0, {}
"""


def test_a_state_that_hangs_in_a_batch_is_named_by_its_row(tmp_path):
    with worker(tmp_path, HANG, call_seconds=0.5) as w, pytest.raises(oracle.CandidateFailure) as failed:
        w.compute(batch(6))
    assert failed.value.kind == "timeout"
    assert failed.value.row == 7
    assert "longer than 0.5 s" in failed.value.message


def test_a_state_that_raises_in_a_batch_is_named_by_its_row(tmp_path):
    code = "def compute_reward(state, action):\n    return 1 // int(state['x'][0] - 5), {}\n"
    with worker(tmp_path, code) as w, pytest.raises(oracle.CandidateFailure) as failed:
        w.compute(batch(6))
    assert failed.value.kind == "exception"
    assert failed.value.row == 5
    assert "ZeroDivisionError" in failed.value.message


needs_namespaces = pytest.mark.skipif(
    not namespaces_available(), reason="the worker runs as nobody only as root, with util-linux unshare"
)


def closed_folder(tmp_path) -> str:
    """A folder no other user may enter (as TMPDIR often is under /root, or made by mktemp -d)."""
    folder = tmp_path / "private"
    folder.mkdir(mode=0o700)
    return str(folder)


def test_the_workers_home_is_made_where_its_user_can_reach_it(tmp_path, monkeypatch):
    nobody = pwd.getpwnam("nobody")
    private = closed_folder(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", private)  # TMPDIR, as tempfile read it
    assert worker_home_place(None, None) == private  # unsandboxed, the worker is the host's user
    assert worker_home_place(nobody.pw_uid, nobody.pw_gid) == WORKER_HOME_PLACES[0]
    monkeypatch.setattr("oracle.sandbox.WORKER_HOME_PLACES", (private,))
    with pytest.raises(CandidateFailure) as refused:
        worker_home_place(nobody.pw_uid, nobody.pw_gid)
    assert refused.value.kind == "internal"  # the machine's failure, never the candidate's
    assert f"TMPDIR={private} is not reachable by the sandbox user nobody" in refused.value.message
    assert "point TMPDIR at a folder every user may traverse" in refused.value.message


@needs_namespaces
def test_a_tmpdir_only_the_host_may_enter_does_not_fail_the_candidate(tmp_path, monkeypatch):
    private = closed_folder(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", private)
    with worker(tmp_path, SUM) as w:
        assert w.isolation == "namespaces"
        np.testing.assert_array_equal(w.compute(batch(1))[:, 0], [0, 1])
        assert not os.listdir(private)


@needs_namespaces
def test_a_machine_where_the_worker_can_reach_no_temp_folder_fails_as_internal_naming_the_fix(
    tmp_path, monkeypatch
):
    private = closed_folder(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", private)
    monkeypatch.setattr("oracle.sandbox.WORKER_HOME_PLACES", (private,))
    with pytest.raises(CandidateFailure) as failed, worker(tmp_path, SUM):
        pass
    assert failed.value.kind == "internal"
    assert "point TMPDIR at" in failed.value.message
