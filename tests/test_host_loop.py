"""`arbo run` as a user runs it: a real subprocess, real git, the real oracle on Reacher's quick profile."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import tasks
from arbo_mcp.host.agents import agent_sandbox
from arbo_mcp.workspace import ObservationLog, RunLayout, WorkspaceRepo, read_round
from tests.conftest import ROOT, processes_with

pytestmark = pytest.mark.mujoco

ARBO_RUN = [sys.executable, "-m", "arbo_mcp.cli", "run"]
REFERENCE = ROOT / "tasks" / "reacher" / "reference_reward.py"
GIT_AGENT = f"command:{sys.executable} {ROOT / 'tests' / 'host_agent.py'} {REFERENCE}"
SEARCH = ["--task", "reacher", "--profile", "quick", "--budget", "3", "--n-max", "2", "--max-attempts", "3"]
_TIMINGS = {"seconds", "train_seconds", "score_seconds", "reward_seconds", "cpu_seconds", "score_cpu_seconds"}


def arbo_run(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    """`arbo run ARGS`. Where bwrap cannot sandbox agents, the run accepts an unsandboxed agent
    (--unsafe-agent), so these tests of the loop still run; the sandbox has tests of its own."""
    unsandboxed = agent_sandbox.probe().isolation != "bwrap" and not {"--resume", "--agent-sandbox"} & set(
        args
    )
    extra = ["--unsafe-agent"] if unsandboxed else []
    return subprocess.run(
        [*ARBO_RUN, *args, *extra], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def parent_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def observations(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "host" / "observations.jsonl").read_text().splitlines()]


def journal(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "host" / "journal.jsonl").read_text().splitlines()]


def comparable(lines: list[dict]) -> list[dict]:
    """Observation lines without what differs between two runs of one seed: times and commit hashes."""

    def strip(value):
        if isinstance(value, dict):
            return {
                k: strip(v)
                for k, v in value.items()
                if k not in _TIMINGS | {"commit", "parent", "prev_sha256"}
            }
        if isinstance(value, list):
            return [strip(v) for v in value]
        if isinstance(value, str):
            return re.sub(r"\s*\d+ steps/s", " steps/s", value)
        return value

    return strip(lines)


def assert_records_agree(run: Path) -> None:
    """Observations, the workspace lineage, the mirror and the published incumbent tell one story."""
    layout = RunLayout(run)
    log = ObservationLog(layout.observations)
    log.verify()
    assert log.check_mirror(layout.mirror)
    lines = log.read()
    assert [o.round for o in lines] == list(range(1, len(lines) + 1))
    assert [o.attempts_used for o in lines] == list(range(1, len(lines) + 1))
    with WorkspaceRepo(layout) as repo:
        commits = {c.sha: c for c in repo.lineage().commits}
        heads = repo.branch_heads()
        for o in lines:
            if o.commit is None:
                continue
            assert commits[o.commit].parents[0] == o.parent
            assert o.branch in heads
            assert o.commit in {c.sha for c in repo.commits_since([repo.bootstrap_sha], [heads[o.branch]])}
            for candidate in o.raw.candidates:
                assert repo.read_file_at(o.commit, candidate.file)
    best = None
    for o in lines:
        if o.decision == "accepted":
            assert best is None or o.reward > best[0]
            top = max((c for c in o.raw.candidates if c.ok), key=lambda c: c.score)
            best = (o.reward, top.file, o.commit)
        elif o.decision == "rejected" and best is not None:
            assert o.reward is None or o.reward <= best[0]
    final = read_round(layout)
    assert final.state == "done"
    assert final.samples_used == lines[-1].samples_used
    if best is None:
        assert final.incumbent is None
    else:
        assert (final.incumbent.score, final.incumbent.file, final.incumbent.commit) == best


@pytest.fixture(scope="module")
def git_agent_run(tmp_path_factory) -> Path:
    """An uninterrupted search whose proposer commits 3 files a round with git itself."""
    runs = tmp_path_factory.mktemp("runs")
    done = arbo_run(*SEARCH, "--agent", f"{GIT_AGENT} 3", "--runs-dir", str(runs), "--run-id", "whole")
    assert done.returncode == 0, done.stderr
    return runs / "whole"


def test_a_search_spends_its_budget_and_its_records_agree(git_agent_run: Path):
    lines = observations(git_agent_run)
    assert [o["samples_used"] for o in lines] == [2, 3]
    assert [o["mode"] for o in lines] == ["explore", "explore"]
    assert lines[0]["decision"] == "accepted"
    assert [c["file"] for c in lines[0]["raw"]["candidates"]] == [
        "iteration_001/reward1.py",
        "iteration_001/reward2.py",
    ]
    assert [(e["kind"], e["file"]) for e in lines[0]["events"]] == [
        ("dropped_beyond_n_max", "iteration_001/reward3.py")
    ]
    assert [c["file"] for c in lines[1]["raw"]["candidates"]] == ["iteration_002/reward1.py"]
    assert [(e["kind"], e["file"]) for e in lines[1]["events"]] == [
        ("dropped_beyond_budget", "iteration_002/reward2.py"),
        ("dropped_beyond_n_max", "iteration_002/reward3.py"),
    ]
    assert_records_agree(git_agent_run)
    assert (git_agent_run / "host" / "logs" / "round_001.log").exists()
    assert oct((git_agent_run / "host").stat().st_mode & 0o777) == "0o700"


@pytest.mark.skipif(
    importlib.util.find_spec("clients.scripted") is None, reason="clients.scripted not there yet"
)
def test_the_scripted_proposer_runs_a_search_to_completion(tmp_path: Path):
    done = arbo_run(
        "--task", "reacher", "--agent", "scripted", "--profile", "quick", "--budget", "3", "--n-max", "2",
        "--runs-dir", str(tmp_path), "--run-id", "scripted",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = observations(tmp_path / "scripted")
    assert lines[-1]["samples_used"] == 3 or lines[-1]["attempts_used"] == 6
    assert any(o["decision"] == "accepted" for o in lines)
    assert_records_agree(tmp_path / "scripted")
    assert "incumbent: iteration_" in done.stdout


def test_rounds_without_a_commit_cost_attempts_and_no_samples(tmp_path: Path):
    done = arbo_run(
        *SEARCH[:-2],
        "--max-attempts",
        "2",
        "--agent",
        "command:true",
        "--runs-dir",
        str(tmp_path),
        "--run-id",
        "idle",
    )
    assert done.returncode == 0, done.stderr
    lines = observations(tmp_path / "idle")
    assert [(o["decision"], o["samples_used"], o["attempts_used"]) for o in lines] == [
        ("no_commit", 0, 1),
        ("no_commit", 0, 2),
    ]
    assert all(o["commit"] is None and o["raw"]["candidates"] == [] for o in lines)
    assert "no incumbent" in done.stdout
    assert_records_agree(tmp_path / "idle")


def test_a_hanging_agent_is_killed_at_the_round_timeout(tmp_path: Path):
    started = time.monotonic()
    done = arbo_run(
        *SEARCH[:-2], "--max-attempts", "1", "--round-timeout", "2", "--agent", "command:sleep 307; sleep 1",
        "--runs-dir", str(tmp_path), "--run-id", "hang",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert time.monotonic() - started < 60
    (line,) = observations(tmp_path / "hang")
    assert line["decision"] == "no_commit"
    assert [e["kind"] for e in line["events"]] == ["agent_timeout"]
    assert processes_with("sleep 307") == []
    assert "killed after 2 s" in (tmp_path / "hang" / "host" / "logs" / "round_001.log").read_text()


def test_an_invalid_commit_scores_nothing_and_is_recorded(tmp_path: Path):
    done = arbo_run(
        *SEARCH[:-2],
        "--max-attempts",
        "1",
        "--agent",
        f"{GIT_AGENT} 1 extra",
        "--runs-dir",
        str(tmp_path),
        "--run-id",
        "bad",
    )
    assert done.returncode == 0, done.stderr
    (line,) = observations(tmp_path / "bad")
    assert (line["decision"], line["samples_used"], line["attempts_used"]) == ("no_commit", 0, 1)
    assert [e["kind"] for e in line["events"]] == ["invalid_commit"]
    assert "notes.txt" in line["events"][0]["message"]


def test_a_tampered_mirror_is_restored_and_recorded(tmp_path: Path):
    tamper = "command:rm -f .arbo_history/observations.jsonl; echo forged > .arbo_history/observations.jsonl"
    done = arbo_run(
        *SEARCH[:-2], "--max-attempts", "2", "--agent", tamper, "--runs-dir", str(tmp_path), "--run-id", "t"
    )
    assert done.returncode == 0, done.stderr
    lines = observations(tmp_path / "t")
    assert [[e["kind"] for e in o["events"]] for o in lines] == [["mirror_restored"], ["mirror_restored"]]
    assert_records_agree(tmp_path / "t")


def test_the_task_prompt_comes_from_the_hosts_copy_or_is_rendered_again_never_from_the_workspace(
    tmp_path: Path,
):
    from arbo_mcp.host.creation import create_run, task_prompt
    from arbo_mcp.host.runconfig import RunConfig

    config = RunConfig(run_id="r", task="reacher", profile="quick", budget=1, max_attempts=1, n_max=1)
    layout = create_run(tmp_path, config)
    assert layout.root.stat().st_mode & 0o777 == 0o700
    rendered = layout.task_prompt.read_text()
    assert rendered == layout.task_md.read_text()
    assert rendered.startswith("# Task: reacher")
    # The agent's copy turned into a FIFO (F5) or a link to the key (F1) is never opened ...
    layout.task_md.unlink()
    os.mkfifo(layout.task_md)
    task = tasks.make("reacher")
    assert task_prompt(layout, config, task) == rendered
    # ... nor for a run made before the host kept a copy: its TASK.md is rendered again from the spec.
    layout.task_prompt.unlink()
    assert task_prompt(layout, config, task) == rendered


@pytest.mark.e2e
def test_resume_after_sigkill_during_training_equals_an_uninterrupted_run(
    tmp_path: Path, git_agent_run: Path
):
    args = [*SEARCH, "--agent", f"{GIT_AGENT} 3", "--runs-dir", str(tmp_path), "--run-id", "crash"]
    # The oracle's work folders land here (evaluate's mkdtemp), so the test can watch the checkpoints;
    # outside tmp_path, whose folders the reward worker's unprivileged user cannot enter.
    scratch = Path(tempfile.mkdtemp(prefix="arbo-test-crash-"))
    scratch.chmod(0o711)
    host = subprocess.Popen(
        [*ARBO_RUN, *args],
        cwd=ROOT,
        env={**os.environ, "TMPDIR": str(scratch)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    run = tmp_path / "crash"

    def checkpoints() -> list[str]:
        return sorted(p.name for p in scratch.glob("arbo-eval-*/checkpoints/step_*.pt"))

    deadline = time.monotonic() + 120
    try:
        # Round 1's learners are frozen once the first checkpoint is written: from then on nothing
        # trains, however fast the machine, and the kill lands in the middle of training.
        while not checkpoints():
            assert time.monotonic() < deadline, "no learner wrote a checkpoint within 120 s"
            assert host.poll() is None
            time.sleep(0.002)
        # This host's learners only: another run on the machine (a benchmark, a search) trains too.
        learners = [pid for pid in processes_with("oracle.learner") if parent_of(pid) == host.pid]
        for pid in learners:
            os.kill(pid, signal.SIGSTOP)
        # The profile's last checkpoint, written when training ends.
        final = f"step_{tasks.make('reacher').spec.profile('quick').timesteps:09d}.pt"
        assert learners, "the learners ended before the test could stop them"
        assert checkpoints().count(final) < len(learners), "every learner had finished training"
        assert not any(e["event"] == "evaluation_done" for e in journal(run))
    finally:
        os.killpg(host.pid, signal.SIGKILL)  # the host and its learners, stopped ones included
        host.wait()
        shutil.rmtree(scratch, ignore_errors=True)
    assert not any(e["event"] == "evaluation_done" for e in journal(run))
    done = arbo_run("--resume", str(run))
    assert done.returncode == 0, done.stderr
    assert comparable(observations(run)) == comparable(observations(git_agent_run))
    events = [e["event"] for e in journal(run)]
    assert events.count("evaluation_done") == events.count("observation_prepared") == 2
    assert_records_agree(run)


def test_resume_after_a_kill_mid_append_retrains_nothing(tmp_path: Path, git_agent_run: Path):
    # The state a SIGKILL inside the append leaves: the evaluation journalled, the line torn, the
    # mirror one line behind.
    run = tmp_path / "torn"
    shutil.copytree(git_agent_run, run, symlinks=True)
    (run / "host").chmod(0o700)
    log = run / "host" / "observations.jsonl"
    whole = log.read_bytes()
    last = whole[:-1].rfind(b"\n") + 1
    log.write_bytes(whole[: last + (len(whole) - last) // 2])
    entries = (run / "host" / "journal.jsonl").read_text().splitlines()
    assert json.loads(entries[-1])["event"] == "observation_prepared"
    (run / "host" / "journal.jsonl").write_text("\n".join(entries[:-1]) + "\n")
    mirror = run / "workspace" / ".arbo_history" / "observations.jsonl"
    mirror.unlink()
    mirror.write_bytes(whole[:last])
    mirror.chmod(0o444)
    started = time.monotonic()
    done = arbo_run("--resume", str(run))
    assert done.returncode == 0, done.stderr
    assert time.monotonic() - started < 20
    assert log.read_bytes() == whole
    assert_records_agree(run)


@pytest.mark.parametrize(
    "isolation",
    [
        pytest.param(
            "bwrap",
            marks=pytest.mark.skipif(
                agent_sandbox.probe().isolation != "bwrap", reason="no bwrap sandbox here"
            ),
        ),
        "none",
    ],
)
def test_resume_after_sigkill_during_proposal_stops_the_orphaned_agent_and_reruns_the_round(
    tmp_path: Path, isolation: str
):
    args = [
        *SEARCH[:-2],
        "--max-attempts",
        "1",
        "--round-timeout",
        "3",
        "--agent",
        "command:sleep $((300 + 9)); true",
        "--agent-sandbox",
        isolation,
        *(["--unsafe-agent"] if isolation == "none" else []),
    ]
    host = subprocess.Popen(
        [*ARBO_RUN, *args, "--runs-dir", str(tmp_path), "--run-id", "p"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    run = tmp_path / "p"
    deadline = time.monotonic() + 60
    try:
        while not processes_with("sleep 309"):
            assert time.monotonic() < deadline
            assert host.poll() is None
            time.sleep(0.1)
    finally:
        os.killpg(host.pid, signal.SIGKILL)  # the host's group only: the agent leads its own
        host.wait()
    if isolation == "bwrap":
        # The sandbox dies with the host that started it, and everything in it with it.
        while processes_with("sleep 309"):
            assert time.monotonic() < deadline, "the sandboxed agent outlived its host"
            time.sleep(0.1)
    else:
        assert processes_with("sleep 309")  # orphaned: resume must stop it
    done = arbo_run("--resume", str(run))
    assert done.returncode == 0, done.stderr
    assert processes_with("sleep 309") == []
    (line,) = observations(run)
    assert (line["decision"], line["attempts_used"]) == ("no_commit", 1)
    assert [e["kind"] for e in line["events"]] == ["agent_timeout"]
    assert [e["event"] for e in journal(run)].count("agent_started") == 2
