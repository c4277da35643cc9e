"""The Ray executor on a real two-node Ray cluster on loopback (tests/ray_cluster.py), token auth on:
`arbo run --executor ray` as a user runs it, the real oracle on Reacher's quick profile, and its faults
(a worker SIGKILLed mid-training, Ctrl-C, the head killed and restarted) done to real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests import ray_cluster
from tests.conftest import ROOT
from tests.test_host_loop import ARBO_RUN, comparable, journal, observations

pytestmark = [
    pytest.mark.ray,
    pytest.mark.mujoco,
    pytest.mark.skipif(ray_cluster.available() is not None, reason=str(ray_cluster.available())),
]

AGENT = ROOT / "tests" / "files_agent.py"
REFERENCE = (ROOT / "tasks" / "reacher" / "reference_reward.py").read_text()
VARIANT = REFERENCE.replace("-1.0 * float(", "-0.75 * float(")
SPARSE = (ROOT / "tasks" / "reacher" / "sparse_reward.py").read_text()
HOSTILE = {
    "reward1.py": VARIANT,
    "reward2.py": textwrap.dedent("""
        def compute_reward(state, action):
            bad = float("nan") if state["step"] >= 3 else 0.0
            return 0.0, {"bad": bad}
        """),
    "reward3.py": "def compute_reward(state, action):\n    while True:\n        pass\n",
    "reward4.py": textwrap.dedent("""
        def compute_reward(state, action):
            hoard = []
            while True:
                hoard.append(bytearray(64 * 1024 * 1024))
        """),
}
SEARCH = ["--task", "reacher", "--profile", "quick", "--n0", "1"]


def wait_for(condition: Callable[[], object], seconds: float, what: str):
    deadline = time.monotonic() + seconds
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {seconds:g} s")
        time.sleep(0.2)
    return value


def strip_executor(value):
    if isinstance(value, dict):
        return {k: strip_executor(v) for k, v in value.items() if k != "executor"}
    if isinstance(value, list):
        return [strip_executor(v) for v in value]
    return value


def candidates(run: Path) -> list[dict]:
    return [c for o in observations(run) for c in o["raw"]["candidates"]]


def trained(record: dict) -> dict:
    """What a training produced, whatever its round or file name."""
    keys = ("score", "metrics", "series", "error", "timesteps", "best_checkpoint", "code_sha")
    return comparable([{k: record[k] for k in keys}])[0]


def entity_paths(recording: Path) -> set[str]:
    from oracle.recording import read_chunks

    return {str(c.entity_path) for c in read_chunks(recording) if "/candidates/" in str(c.entity_path)}


PLAN_ENV = "ARBO_TEST_PLAN"
"""Names the plan file to the agent sandbox (`--agent-env`), which shows the agent only what it is given."""


def write_plan(tmp_path: Path, plan: dict[int, dict[str, str]]) -> tuple[list[str], dict[str, str]]:
    """The `arbo run` options of a files_agent.py proposer committing `plan`, and the environment they need."""
    path = tmp_path / "plan.json"
    path.write_text(json.dumps({str(k): v for k, v in plan.items()}))
    return ["--agent", f"command:{sys.executable} {AGENT} {path}", "--agent-env", PLAN_ENV], {
        PLAN_ENV: str(path)
    }


# Process checks: everything the oracle starts for the cluster inherits its scratch root.


def environ(pid: int) -> dict[str, str]:
    try:
        raw = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return {}
    return dict(item.split("=", 1) for item in raw.decode(errors="replace").split("\0") if "=" in item)


def ours(cluster: ray_cluster.LoopbackCluster, marker: str) -> list[int]:
    """Live processes of this cluster's candidates (or driver) whose command line holds `marker`."""
    found = []
    for entry in os.listdir("/proc"):
        if (
            entry.isdigit()
            and marker in ray_cluster.cmdline(int(entry))
            and environ(int(entry)).get("ARBO_SCRATCH") == str(cluster.scratch)
        ):
            found.append(int(entry))
    return found


def parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[1])


def training_worker(cluster, exclude: set[int] = frozenset()) -> tuple[int, ray_cluster.Node] | None:
    """A Ray worker (not in `exclude`) whose candidate wrote its first checkpoint, and its node."""
    for learner in ours(cluster, "oracle.learner"):
        tmp = environ(learner).get("TMPDIR", "")
        try:
            worker = parent(learner)
        except OSError:
            continue
        if worker in exclude or not list(Path(tmp).glob("arbo-eval-*/checkpoints/*.pt")):
            continue
        node = next((n for n in cluster.nodes if worker in n.workers()), None)
        if node is not None:
            return worker, node
    return None


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_search(cluster, tmp_path: Path, run_id: str, plan, *options: str) -> subprocess.Popen:
    agent, agent_env = write_plan(tmp_path, plan)
    with (tmp_path / f"{run_id}.out").open("w") as out:
        return subprocess.Popen(
            cluster.enter(
                *ARBO_RUN,
                *SEARCH,
                *agent,
                "--runs-dir",
                str(tmp_path),
                "--run-id",
                run_id,
                "--executor",
                "ray",
                *options,
            ),
            stdout=out,
            stderr=subprocess.STDOUT,
            env=cluster.env(RAY_ADDRESS=ray_cluster.ADDRESS, **agent_env),
            cwd=ROOT,
            preexec_fn=_default_sigint,  # a suite started with `&` ignores SIGINT: the search must not
        )


def finish(proc: subprocess.Popen, tmp_path: Path, run_id: str, timeout: float = 600) -> str:
    proc.wait(timeout=timeout)
    output = (tmp_path / f"{run_id}.out").read_text()
    assert proc.returncode == 0, output[-4000:]
    return output


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    """The hostile round through the local executor: what the cluster must reproduce."""
    tmp = tmp_path_factory.mktemp("local")
    args = [*SEARCH, "--budget", "4", "--n-max", "4", "--max-attempts", "1"]
    agent, agent_env = write_plan(tmp, {1: HOSTILE})
    done = subprocess.run(
        [*ARBO_RUN, *args, *agent, "--runs-dir", str(tmp), "--run-id", "local"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
        env={**os.environ, **agent_env},
    )
    assert done.returncode == 0, done.stderr[-4000:]
    return tmp / "local"


def test_a_search_on_the_cluster_observes_what_the_local_executor_observes(cluster, local_run, tmp_path):
    proc = start_search(cluster, tmp_path, "ray", {1: HOSTILE}, "--budget", "4", "--n-max", "4")
    finish(proc, tmp_path, "ray")
    run = tmp_path / "ray"
    assert strip_executor(comparable(observations(run))) == strip_executor(
        comparable(observations(local_run))
    )
    kinds = [c["error"]["kind"] if c["error"] else None for c in candidates(run)]
    assert kinds == [None, "nan_reward", "timeout", "memory"]
    nodes = {cluster_node.node_id for cluster_node in cluster.nodes}
    assert {c["executor"] for c in candidates(run)} <= {f"ray:{n}" for n in nodes}
    assert {c["executor"] for c in candidates(local_run)} == {"local"}
    # The workers' segments reached the run's recording through the host.
    assert entity_paths(run / "recording.rrd") == entity_paths(local_run / "recording.rrd")
    assert not list(cluster.scratch.glob("job-*"))


def test_a_remote_candidates_progress_segments_and_policy_reach_the_host(cluster, tmp_path):
    script = tmp_path / "one.py"
    script.write_text(
        textwrap.dedent(f"""
        import json, sys
        from pathlib import Path
        from oracle.executors import CandidateJob, RayExecutor
        from oracle.recording import RecordingSpec
        tmp = Path({str(tmp_path)!r})
        job = CandidateJob(
            task_id="reacher", code={REFERENCE!r}, file="reward1.py", seed=0, profile="quick",
            recording=RecordingSpec(recording_id="one", segment_dir=str(tmp / "segments"), path="candidates/reward1.py"),
            keep_policy=str(tmp / "policy.pt"),
        )
        seen = []
        [result] = RayExecutor().run([job], progress=lambda f, t, total: seen.append((f, t, total)))
        print(json.dumps({{"result": json.loads(result.model_dump_json()), "progress": seen}}))
        """)
    )
    done = subprocess.run(
        cluster.enter(sys.executable, str(script)),
        capture_output=True,
        text=True,
        timeout=600,
        env=cluster.env(RAY_ADDRESS=ray_cluster.ADDRESS),
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    report = json.loads(done.stdout.splitlines()[-1])
    result, progress = report["result"], report["progress"]
    assert result["score"] is not None
    assert result["executor"].startswith("ray:")
    steps = [t for _, t, _ in progress]
    assert len(steps) >= 2
    assert steps == sorted(steps)
    assert {f for f, _, _ in progress} == {"reward1.py"}
    assert steps[-1] == progress[-1][2] == result["timesteps"]
    roles = {p.name.split(".")[-4] for p in (tmp_path / "segments").glob("*.rrd")}
    assert {"learner", "scorer"} <= roles
    import torch

    weights = torch.load(tmp_path / "policy.pt", weights_only=True)
    assert weights


def test_a_driver_without_the_clusters_token_is_refused_and_says_why(cluster, tmp_path):
    script = tmp_path / "untokened.py"
    script.write_text(
        textwrap.dedent(f"""
        from oracle.errors import ExecutorUnavailable
        from oracle.executors import CandidateJob, RayExecutor
        job = CandidateJob(task_id="reacher", code={REFERENCE!r}, file="r.py", seed=0, profile="quick")
        try:
            RayExecutor(reconnect_timeout=0).run([job])
        except ExecutorUnavailable as exc:
            print("REFUSED", exc)
        """)
    )
    env = cluster.env(RAY_ADDRESS=ray_cluster.ADDRESS)
    del env["RAY_AUTH_MODE"], env["RAY_AUTH_TOKEN_PATH"]
    done = subprocess.run(
        cluster.enter(sys.executable, str(script)),
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    refusal = done.stdout.strip().splitlines()[-1]
    assert refusal.startswith("REFUSED the Ray cluster at 127.0.0.1:6379 was out of reach")
    assert "Authentication" in refusal or "token" in refusal.lower()


def test_a_worker_killed_mid_training_is_retried_on_another_node_then_named_killed(
    cluster, local_run, tmp_path
):
    plan = {1: {"reward1.py": VARIANT}, 2: {"reward1.py": VARIANT}}
    proc = start_search(cluster, tmp_path, "killed", plan, "--budget", "2", "--n-max", "1")
    killed: set[int] = set()

    def kill_one(what: str) -> ray_cluster.Node:
        worker, node = wait_for(lambda: training_worker(cluster, killed), 300, what)
        os.kill(worker, signal.SIGKILL)
        killed.add(worker)
        return node

    first = kill_one("round 1's candidate training")
    second = kill_one("round 1's retry training")
    third = kill_one("round 2's candidate training")
    finish(proc, tmp_path, "killed")
    run = tmp_path / "killed"
    assert second is not first  # the retry went to the other node
    round1, round2 = candidates(run)
    assert round1["error"]["kind"] == "killed"
    assert round1["score"] is None
    assert round1["executor"] == f"ray:{second.node_id}"
    # Round 2's retry trained on the other node and scored exactly as the local executor did.
    assert round2["executor"] != f"ray:{third.node_id}"
    [local] = [c for c in candidates(local_run) if c["file"].endswith("reward1.py")]
    assert trained(round2) == trained(local)
    assert [o["samples_used"] for o in observations(run)] == [1, 2]
    assert not list(cluster.scratch.glob("job-*"))


def test_ctrl_c_cancels_the_remote_candidates_and_leaves_no_process_or_scratch_dir(cluster, tmp_path):
    plan = {1: {"reward1.py": VARIANT, "reward2.py": REFERENCE}}
    # The standard profile (12 checkpoints over about 6 CPU-minutes): after the first checkpoint there
    # are minutes of training left for the Ctrl-C to land in; at the quick profile an idle machine
    # finished both candidates first and the search ended with status 0.
    options = ("--budget", "2", "--n-max", "2", "--profile", "standard")
    proc = start_search(cluster, tmp_path, "cancel", plan, *options)
    wait_for(lambda: training_worker(cluster), 300, "a candidate training")
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=180)
    assert proc.returncode != 0
    for marker in ("oracle.learner", "oracle.scorer", "reward_worker", "ray::train", "ray_driver"):
        assert ours(cluster, marker) == [], marker
    assert not list(cluster.scratch.glob("job-*"))
    entries = [e["event"] for e in journal(tmp_path / "cancel")]
    assert "commit_validated" in entries
    assert "evaluation_done" not in entries


def test_the_host_outlives_the_head_and_finishes_the_round_when_the_cluster_is_back(
    cluster, local_run, tmp_path
):
    plan = {1: {"reward1.py": VARIANT, "reward2.py": HOSTILE["reward2.py"]}}
    proc = start_search(cluster, tmp_path, "head", plan, "--budget", "2", "--n-max", "2")
    wait_for(lambda: training_worker(cluster), 300, "a candidate training")
    head = cluster.head
    for pid in head.processes():  # the head dies: no drain, no goodbye
        os.kill(pid, signal.SIGKILL)
    head.proc.wait(timeout=30)
    run = tmp_path / "head"
    wait_for(
        lambda: any(e["event"] == "evaluation_interrupted" for e in journal(run)),
        240,
        "the round journalled as interrupted",
    )
    assert proc.poll() is None, "the host died with the head"
    for node in list(cluster.nodes):
        cluster.stop(node)
    cluster.start(cpus=1)
    cluster.add_node(cpus=1)
    finish(proc, tmp_path, "head")
    interrupted = [e for e in journal(run) if e["event"] == "evaluation_interrupted"]
    assert [e["round"] for e in interrupted] == [1]
    local = {Path(c["file"]).name: trained(c) for c in candidates(local_run)}
    assert {Path(c["file"]).name: trained(c) for c in candidates(run)} == {
        name: local[name] for name in plan[1]
    }
    assert not list(cluster.scratch.glob("job-*"))


def test_halving_stops_a_remote_candidate_at_a_rung_with_more_candidates_than_the_clusters_cpus(
    cluster, tmp_path
):
    # Three candidates, two CPUs: the first two to reach the rung wait there, lending their CPUs to the
    # third; then the host's gate decides for all three. Seed 1: the reference and its variant score
    # 0.2 at the first checkpoint, the sparse reward 0.0 (tests/test_oracle_stopping.py, locally).
    script = tmp_path / "halving.py"
    script.write_text(
        textwrap.dedent(f"""
        import json
        import oracle
        from oracle.executors import RayExecutor, evaluate_batch
        from oracle.gates import Pruning
        from oracle.stopping import StopRules
        rewards = {{"reward1.py": {REFERENCE!r}, "reward2.py": {VARIANT!r}, "reward3.py": {SPARSE!r}}}
        jobs = [oracle.CandidateJob(task_id="reacher", code=c, file=f, seed=1, profile="quick")
                for f, c in rewards.items()]
        plain = Pruning("halving", rules=StopRules(kappa=0.0, min_history=0))
        results = evaluate_batch(jobs, executor=RayExecutor(), pruning=plain)
        print(json.dumps([json.loads(r.model_dump_json()) for r in results]))
        """)
    )
    done = subprocess.run(
        cluster.enter(sys.executable, str(script)),
        capture_output=True,
        text=True,
        timeout=900,
        env=cluster.env(RAY_ADDRESS=ray_cluster.ADDRESS),
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    reference, variant, sparse = json.loads(done.stdout.splitlines()[-1])
    assert all(r["executor"].startswith("ray:") for r in (reference, variant, sparse))
    assert (sparse["stopped_at"], sparse["stop_rule"], sparse["trained"]) == (1024, "halving", 1024)
    assert sparse["series"]["success_rate"]["values"] == [0.0]
    assert "halving cut 0.2" in sparse["stop_reason"]
    for kept in (reference, variant):
        assert kept["stopped_at"] is None
        assert kept["series"]["success_rate"]["timesteps"] == [1024, 2048]
        assert kept["series"]["success_rate"]["values"][0] == 0.2
