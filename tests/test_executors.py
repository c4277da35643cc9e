"""The executor seam without a cluster: import rules, jobs as plain data, a worker's scratch dirs and
CPU slots (real processes, real locks). The cluster itself is tested in test_ray_executor.py."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from oracle.executors.jobs import CandidateJob, CandidateOutcome, Segment
from oracle.executors.worker import clean_scratch, cpu_slot, private_dir, scratch_root
from oracle.recording import RecordingSpec
from oracle.results import CandidateResult
from oracle.sandbox import SandboxLimits
from tests.conftest import ROOT, jobs_of

PACKAGES = ("arbo_mcp", "oracle", "tasks", "clients")


def imports_ray(path: Path) -> bool:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "ray" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "ray" and not node.level:
            return True
    return False


def test_only_the_ray_driver_imports_ray():
    importers = sorted(
        str(path.relative_to(ROOT))
        for package in PACKAGES
        for path in (ROOT / package).rglob("*.py")
        if imports_ray(path)
    )
    assert importers == ["oracle/executors/ray_driver.py"]


def test_the_host_the_oracle_and_the_experiment_runner_load_without_ray():
    probe = (
        "import sys, oracle, oracle.executors, arbo_mcp.cli.run, arbo_mcp.experiments.runner, "
        "arbo_mcp.cli.experiment; print('ray' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_a_job_and_its_outcome_travel_as_plain_json():
    job = CandidateJob(
        task_id="reacher",
        code="def compute_reward(state, action):\n    return 0.0, {}\n",
        file="iteration_001/reward1.py",
        seed=3,
        profile="quick",
        timesteps=4096,
        limits=SandboxLimits(memory_mb=512, call_seconds=2.5),
        recording=RecordingSpec(
            recording_id="run", segment_dir="/run/host/rerun", path="candidates/1/reward1.py"
        ),
        keep_policy="/run/host/policies/reward1.pt",
    )
    wire = json.loads(job.model_dump_json())
    assert wire["limits"]["memory_mb"] == 512
    assert wire["recording"]["segment_dir"] == "/run/host/rerun"
    assert CandidateJob.model_validate_json(job.model_dump_json()) == job
    result = CandidateResult(
        task="reacher",
        file="reward1.py",
        seed=3,
        profile="quick",
        score=0.5,
        code_sha="abc",
        seconds=1.0,
        executor="ray:0123abcd",
    )
    outcome = CandidateOutcome(
        result=result,
        segments=[Segment(name="1.a.learner.9.0000.rrd", data=b"\x00\xffrrd")],
        policy=b"\x01\x02",
    )
    back = CandidateOutcome.model_validate_json(outcome.model_dump_json())
    assert back == outcome
    assert back.result.executor == "ray:0123abcd"


def test_a_job_with_an_unknown_field_is_refused():
    with pytest.raises(ValueError, match="extra"):
        CandidateJob.model_validate(
            {"task_id": "reacher", "code": "", "file": "r.py", "seed": 0, "profile": "quick", "workdir": "/"}
        )


HOLDER = """
import sys, time
from pathlib import Path
from oracle.executors.worker import cpu_slot, private_dir
root = Path(sys.argv[1])
with cpu_slot(root) as cpu, private_dir(root) as folder:
    (folder / "checkpoint.pt").write_bytes(b"weights")
    print(cpu, folder, flush=True)
    time.sleep(600)
"""


def hold(root: Path) -> tuple[subprocess.Popen, int, Path]:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(root)], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    cpu, folder = proc.stdout.readline().split()
    return proc, int(cpu), Path(folder)


@pytest.fixture
def root(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("ARBO_SCRATCH", str(tmp_path / "scratch"))
    return scratch_root()


def test_a_killed_jobs_scratch_dir_is_cleaned_and_a_live_ones_is_kept(root: Path):
    live, _, live_dir = hold(root)
    dead, _, dead_dir = hold(root)
    try:
        dead.send_signal(signal.SIGKILL)  # no finally runs: its dir stays behind, its lock goes
        dead.wait(timeout=10)
        assert dead_dir.exists()
        assert clean_scratch(root, wait=1.0) == 1
        assert not dead_dir.exists()
        assert not dead_dir.with_suffix(".lock").exists()
        assert (live_dir / "checkpoint.pt").read_bytes() == b"weights"
    finally:
        for proc in (live, dead):
            proc.kill()
            proc.wait(timeout=10)
            proc.stdout.close()


def test_two_jobs_on_one_machine_hold_different_cpus(root: Path):
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs two CPUs")
    first, cpu1, _ = hold(root)
    try:
        with cpu_slot(root) as cpu2:
            assert cpu2 != cpu1
            assert cpu2 in os.sched_getaffinity(0)
    finally:
        first.kill()
        first.wait(timeout=10)
        first.stdout.close()


def test_a_private_dir_is_gone_when_its_job_ends(root: Path):
    with private_dir(root) as folder:
        (folder / "x").write_text("x")
    assert not folder.exists()
    assert not list(root.glob("job-*"))


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--task", "reacher", "--budget", "1"],
        ["evaluate", str(ROOT / "tasks" / "reacher" / "reference_reward.py"), "--task", "reacher"],
        ["experiment", "run", "spec.toml"],
    ],
    ids=["run", "evaluate", "experiment run"],
)
def test_the_ray_address_without_the_ray_executor_is_refused(command):
    from arbo_mcp.cli import main

    result = CliRunner().invoke(main, [*command, "--ray-address", "127.0.0.1:6379"])
    assert result.exit_code == 2
    assert "--ray-address needs --executor ray" in result.output


def _round_trip(argvs: list[list[str]]) -> list:
    """Parse each argv, then the argv the parsed options give a child: both must parse to the same options."""
    import click

    from arbo_mcp.host.executor_options import executor_options

    seen: list = []

    @click.command()
    @executor_options
    def child(executor) -> None:
        seen.append(executor)

    for argv in argvs:
        assert CliRunner().invoke(child, argv).exit_code == 0
        assert CliRunner().invoke(child, seen[-1].argv()).exit_code == 0
        assert seen[-1] == seen[-2]
    return seen


def test_the_local_executor_is_the_default_and_gives_a_child_no_options():
    [default, _] = _round_trip([[]])
    assert default.kind == "local"
    assert default.argv() == []


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="Ray is installed here")
def test_without_ray_the_ray_executor_is_refused_at_parse_time_with_the_install_line():
    import click

    from arbo_mcp.host.executor_options import executor_options

    @click.command()
    @executor_options
    def child(executor) -> None:
        raise AssertionError("a refused option must not reach the command")

    result = CliRunner().invoke(child, ["--executor", "ray"])
    assert result.exit_code == 2
    assert "pip install 'arbo-mcp[ray]'" in result.output


# --executor ray parses only where ray is installed: this runs with the ray extra (make test-ray).
@pytest.mark.ray
def test_the_executor_options_a_child_is_given_choose_the_executor_its_parent_was_given():
    from arbo_mcp.host.executor_options import ExecutorOptions

    seen = _round_trip(
        [["--executor", "ray"], ["--executor", "ray", "--ray-address", "10.0.0.1:6379", "--ray-wait", "90"]]
    )
    assert seen[-1] == ExecutorOptions(kind="ray", ray_address="10.0.0.1:6379", reconnect_timeout=90.0)


def test_the_executor_is_not_frozen_into_the_run_configuration():
    from arbo_mcp.host.runconfig import RunConfig

    assert not {"executor", "ray_address"} & set(RunConfig.model_fields)


# The ray executor refuses to start where ray is not installed, so this runs with the ray extra (make test-ray).
@pytest.mark.ray
@pytest.mark.mujoco
def test_the_cache_is_read_on_the_host_before_anything_is_dispatched(tmp_path: Path):
    import oracle
    from oracle.executors import RayExecutor, evaluate_batch

    reference = (ROOT / "tasks" / "reacher" / "reference_reward.py").read_text()
    cache = oracle.ResultCache(tmp_path / "cache")
    [first] = evaluate_batch(jobs_of("reacher", [("r1.py", reference)]), cache=cache)
    assert first.ok
    assert first.executor == "local"
    # No cluster answers at this address: the second batch must not need one.
    nowhere = RayExecutor("127.0.0.1:9", reconnect_timeout=0)
    [again] = evaluate_batch(
        jobs_of("reacher", [("iteration_002/r1.py", reference)]), cache=cache, executor=nowhere
    )
    assert again.duplicate
    assert again.file == "iteration_002/r1.py"
    assert (again.score, again.series, again.executor) == (first.score, first.series, "local")
