"""`arbo experiment run --executor ray` on the session's real Ray cluster on loopback (tests/conftest.py,
tests/ray_cluster.py; token auth on, two nodes of one CPU each): 2 arms x 1 seed on Reacher's quick
profile with the real scripted proposer, beside the same experiment through the local executor, and
the clusters the runner cannot use."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from arbo_mcp.experiments.layout import ExperimentLayout
from tests import ray_cluster
from tests.conftest import ROOT
from tests.test_experiment_run import hosts_in, lines
from tests.test_host_loop import comparable
from tests.test_ray_executor import ours, parent, strip_executor

pytestmark = [
    pytest.mark.ray,
    pytest.mark.mujoco,
    pytest.mark.skipif(ray_cluster.available() is not None, reason=str(ray_cluster.available())),
]

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]
ARMS = ("narrow", "wide")
SPEC = """
name = "cluster"
task = "reacher"
seeds = [0]
validate_seeds = [1]
profile = "quick"
budget = 1
n_max = 1
no_rerun = true

[arms.narrow]
agent = "scripted"
agent_arg = ["--explore-sigma", "0.3"]

[arms.wide]
agent = "scripted"
agent_arg = ["--explore-sigma", "1.2"]
"""


def run_roots(layout: ExperimentLayout) -> dict[str, Path]:
    return {arm: layout.run_root(f"{arm}/reacher-s0") for arm in ARMS}


def baselines(layout: ExperimentLayout) -> dict[str, dict]:
    return {
        which: json.loads(layout.baseline("reacher", "quick", which, 0).read_text())
        for which in ("reference", "sparse")
    }


def experiment(tmp_path: Path, where: str, *options: str) -> list[str]:
    spec = tmp_path / "cluster.toml"
    spec.write_text(SPEC)
    return [*ARBO, "experiment", "run", str(spec), "--experiments-dir", str(tmp_path / where), *options]


def parent_of(pid: int) -> int | None:
    """The parent of `pid`, or None if it has just exited."""
    try:
        return parent(pid)
    except OSError:
        return None


def one_cpu() -> None:
    # The runner gets one CPU of this machine, so that a default of 2 runs at once can only come from
    # the cluster's two CPUs (the local executor would allow 1).
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> ExperimentLayout:
    """The same experiment through the local executor: what the cluster must reproduce."""
    tmp = tmp_path_factory.mktemp("local")
    done = subprocess.run(experiment(tmp, "local"), capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-4000:]
    return ExperimentLayout(tmp / "local" / "cluster")


@pytest.mark.timeout(1800)
def test_an_experiment_on_the_cluster_keeps_its_hosts_here_trains_on_its_nodes_and_matches_local(
    cluster, local, tmp_path
):
    layout = ExperimentLayout(tmp_path / "ray" / "cluster")
    roots = run_roots(layout)
    command = experiment(tmp_path, "ray", "--executor", "ray", "--ray-address", ray_cluster.ADDRESS)
    with (tmp_path / "runner.log").open("wb") as out:
        runner = subprocess.Popen(
            cluster.enter(*command),
            stdout=out,
            stderr=subprocess.STDOUT,
            env=cluster.env(),
            cwd=ROOT,
            preexec_fn=one_cpu,
        )
    try:
        # --parallel defaults to the cluster's CPUs: both runs' hosts live at once, children of the runner.
        most, deadline = 0, time.monotonic() + 1500
        while runner.poll() is None and time.monotonic() < deadline:
            hosts = hosts_in(layout.runs)
            most = max(most, len(hosts))
            assert {parent_of(pid) for pid in hosts} <= {runner.pid, None}
            time.sleep(0.2)
        runner.wait(timeout=60)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    output = " ".join((tmp_path / "runner.log").read_text(errors="replace").split())  # unwrap the table
    assert runner.returncode == 0, output[-4000:]
    assert "all 2 runs finished" in output
    assert f"parallel 2, 2 CPUs of the Ray cluster at {ray_cluster.ADDRESS}, 2 nodes" in output
    assert most == 2

    # Every candidate, and every baseline (`arbo evaluate --executor ray`), trained on a node of the
    # cluster, and the local experiment's on this machine.
    nodes = {f"ray:{node.node_id}" for node in cluster.nodes}
    assert len(nodes) == 2
    candidates = [c for root in roots.values() for o in lines(root) for c in o["raw"]["candidates"]]
    assert len(candidates) == 2
    assert {c["executor"] for c in candidates} <= nodes
    assert {b["executor"] for b in baselines(layout).values()} <= nodes
    # So did each run's validation (`arbo validate --executor ray`), to the local experiment's scores.
    for arm, root in roots.items():
        seeds = json.loads((root / "host" / "validation.json").read_text())["seeds"]
        there = json.loads((run_roots(local)[arm] / "host" / "validation.json").read_text())["seeds"]
        assert [s["seed"] for s in seeds] == [1], arm
        assert {s["executor"] for s in seeds} <= nodes, arm
        assert {s["executor"] for s in there} == {"local"}, arm
        assert [s["score"] for s in seeds] == [s["score"] for s in there], arm
    here = [c for root in run_roots(local).values() for o in lines(root) for c in o["raw"]["candidates"]]
    assert {c["executor"] for c in here} | {b["executor"] for b in baselines(local).values()} == {"local"}

    # What the cluster observed is what the local executor observed for the same seeds.
    for arm, root in roots.items():
        assert [o["samples_used"] for o in lines(root)] == [1], arm
        assert strip_executor(comparable(lines(root))) == strip_executor(
            comparable(lines(run_roots(local)[arm]))
        ), arm

    # Each experiment signs its reference points with its own key: the same results, other MACs.
    def unsigned(results: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "mac"} for r in results]

    assert all(r["mac"] for r in baselines(layout).values())
    assert strip_executor(unsigned(comparable(list(baselines(layout).values())))) == strip_executor(
        unsigned(comparable(list(baselines(local).values())))
    )

    # The executor is frozen nowhere: a resumed experiment may train on another cluster, or here.
    assert layout.plan.read_text() == local.plan.read_text()
    assert "--executor" not in layout.plan.read_text()
    assert layout.spec.read_text() == SPEC
    for root in roots.values():
        config = tomllib.loads((root / "run.toml").read_text())
        assert not {"executor", "ray_address", "ray_wait"} & set(config)
    for marker in ("ray_driver", "oracle.learner", "ray::train"):
        assert ours(cluster, marker) == [], marker
    assert not list(cluster.scratch.glob("job-*"))


def test_an_experiment_without_the_clusters_token_starts_nothing_and_says_how_to_pass_it(cluster, tmp_path):
    env = cluster.env()
    del env["RAY_AUTH_MODE"], env["RAY_AUTH_TOKEN_PATH"]
    command = experiment(tmp_path, "ray", "--executor", "ray", "--ray-address", ray_cluster.ADDRESS)
    done = subprocess.run(
        cluster.enter(*command), capture_output=True, text=True, timeout=300, env=env, cwd=ROOT
    )
    assert done.returncode == 1, done.stderr[-4000:]
    message = " ".join(done.stderr.split())
    assert f"the Ray cluster at {ray_cluster.ADDRESS} cannot be used" in message
    assert "RAY_AUTH_MODE=token" in message
    assert "No run was started" in message
    assert not (tmp_path / "ray").exists()
    assert ours(cluster, "ray_driver") == []


def test_an_address_where_no_cluster_listens_is_given_up_within_its_bound_with_the_drivers_last_word(
    cluster, tmp_path
):
    # Ray retries such an address without end; the runner's question (cluster_size) has a deadline.
    probe = (
        "from oracle.errors import ExecutorUnavailable\n"
        "from oracle.executors import cluster_size\n"
        "try:\n"
        "    cluster_size('127.0.0.1:6390', timeout=15)\n"
        "except ExecutorUnavailable as exc:\n"
        "    print('REFUSED', exc)\n"
    )
    started = time.monotonic()
    done = subprocess.run(
        cluster.enter(sys.executable, "-c", probe),
        capture_output=True,
        text=True,
        timeout=120,
        env=cluster.env(),
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    refusal = done.stdout.strip().splitlines()[-1]
    assert refusal.startswith("REFUSED the Ray cluster at 127.0.0.1:6390 did not answer within 15 s (")
    assert refusal != "REFUSED the Ray cluster at 127.0.0.1:6390 did not answer within 15 s (no output)"
    assert time.monotonic() - started < 60
    assert ours(cluster, "ray_driver") == []
