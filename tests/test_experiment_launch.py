"""The experiment runner's launchers start real child processes: what command line and which CPUs a job
gets, here (`LocalLauncher`) and with its candidates on a Ray cluster (`RayLauncher`). No cluster is
needed: the Ray launcher asks the cluster for its size only when the runner shares out CPUs (that part is
tests/test_experiment_ray.py, marker ray)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from arbo_mcp.experiments.launch import Job, LocalLauncher, RayLauncher, lock_is_held, try_lock
from arbo_mcp.host.executor_options import ExecutorOptions

PROBE = """
import json, os, signal, sys
ignores_ctrl_c = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
print(json.dumps({"argv": sys.argv[1:], "cpus": sorted(os.sched_getaffinity(0)), "ignores_ctrl_c": ignores_ctrl_c}))
"""
CLUSTER = ExecutorOptions(kind="ray", ray_address="10.0.0.1:6379", reconnect_timeout=90.0)


@pytest.fixture
def probe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A module the jobs run instead of `arbo`, which prints the arguments and CPUs it was given."""
    (tmp_path / "launch_probe.py").write_text(PROBE)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    return tmp_path


def launched(launcher: LocalLauncher, tmp_path: Path, trains: bool, cpus: list[int]) -> dict:
    name = f"{type(launcher).__name__}-{trains}"
    job = Job(
        key=name,
        argv=["run", "--resume", "runs/reacher-s0"],
        log=tmp_path / f"{name}.log",
        lock=tmp_path / f"{name}.lock",
        stdout=tmp_path / f"{name}.out",
        module="launch_probe",
        trains=trains,
    )
    fd = try_lock(job.lock)
    assert fd is not None
    started = launcher.start(job, cpus, fd)
    assert started.proc.wait(timeout=60) == 0, job.log.read_text()
    assert started.poll() == 0
    assert not lock_is_held(job.lock)  # released with the child
    return json.loads(job.stdout.read_text())


def test_on_a_cluster_a_training_job_is_told_the_executor_and_is_not_pinned_to_this_machines_cpus(
    probe, tmp_path
):
    mine = sorted(os.sched_getaffinity(0))
    child = launched(RayLauncher(CLUSTER), tmp_path, trains=True, cpus=mine[:1])
    assert child["argv"] == [
        "run",
        "--resume",
        "runs/reacher-s0",
        "--executor",
        "ray",
        "--ray-address",
        "10.0.0.1:6379",
        "--ray-wait",
        "90",
    ]
    assert child["cpus"] == mine  # its host and agent use the machine; Ray places its candidates


def test_on_a_cluster_a_job_that_trains_nothing_stays_pinned_and_is_not_told_the_executor(probe, tmp_path):
    mine = sorted(os.sched_getaffinity(0))
    child = launched(RayLauncher(CLUSTER), tmp_path, trains=False, cpus=mine[-1:])
    assert child == {
        "argv": ["run", "--resume", "runs/reacher-s0"],
        "cpus": mine[-1:],
        "ignores_ctrl_c": False,
    }


def test_here_a_training_job_keeps_its_command_line_and_trains_on_the_cpus_it_is_given(probe, tmp_path):
    mine = sorted(os.sched_getaffinity(0))
    child = launched(LocalLauncher(), tmp_path, trains=True, cpus=mine[:1])
    assert child == {
        "argv": ["run", "--resume", "runs/reacher-s0"],
        "cpus": mine[:1],
        "ignores_ctrl_c": False,
    }
    assert LocalLauncher().cpus() == len(mine)


def test_a_runner_started_in_the_background_can_still_stop_its_runs_with_ctrl_c(probe, tmp_path):
    # `arbo experiment run spec.toml &` (or nohup) starts the runner with SIGINT ignored, and children
    # inherit that; the runner stops its runs with SIGINT, so each child must take it back.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        child = launched(LocalLauncher(), tmp_path, trains=True, cpus=sorted(os.sched_getaffinity(0))[:1])
    finally:
        signal.signal(signal.SIGINT, previous)
    assert child["ignores_ctrl_c"] is False


def test_the_cluster_launcher_takes_its_address_from_ray_address_when_none_is_given(monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.2:6379")
    assert RayLauncher(ExecutorOptions(kind="ray")).address == "10.0.0.2:6379"
    monkeypatch.delenv("RAY_ADDRESS")
    assert RayLauncher(ExecutorOptions(kind="ray")).address == "auto"
    assert RayLauncher(CLUSTER).address == "10.0.0.1:6379"
