"""`arbo run` under each schedule variant, each paired with one history variant: real, tiny searches on
Reacher's quick profile with the scripted proposer (and one with the OpenAI-compatible loop), as a
user runs them.

Three are the default run's end-to-end proofs: the history no-observations, the history none (the IID
control, with a shell agent that searches its workspace for earlier rounds) and the schedule none; the
other searches are marked slow (`pytest -m slow tests/test_ablation_search.py`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from arbo_mcp.host.agents import agent_sandbox
from arbo_mcp.workspace import ObservationLog, RunLayout, WorkspaceRepo, read_round
from arbo_mcp.workspace.round_archive import scored_commits
from tests.test_host_loop import (
    ARBO_RUN,
    REFERENCE,
    ROOT,
    arbo_run,
    assert_records_agree,
    journal,
    observations,
)

pytestmark = [pytest.mark.mujoco, pytest.mark.e2e]

TINY = ["--task", "reacher", "--profile", "quick", "--n-max", "1"]
IID_AGENT = f"command:{sys.executable} {ROOT / 'tests' / 'iid_agent.py'} {REFERENCE}"


def arbo_validate(run: Path, seeds: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*ARBO_RUN[:-1], "validate", str(run), "--seeds", seeds, "--workers", "1"],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip


def search(tmp_path: Path, name: str, *options: str) -> Path:
    done = arbo_run(*TINY, *options, "--runs-dir", str(tmp_path), "--run-id", name, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "ablation:" in done.stderr
    return tmp_path / name


def everything_in(workspace: Path) -> str:
    """Every file of the workspace and every git object, as text: what an agent with a shell can read."""
    files = [p.read_bytes().decode(errors="replace") for p in workspace.rglob("*") if p.is_file()]
    objects = subprocess.run(
        ["git", "cat-file", "--batch-all-objects", "--batch"], cwd=workspace, capture_output=True, check=True
    ).stdout.decode(errors="replace")
    return "\n".join(files) + objects


def test_alternating_with_no_observations_keeps_only_the_last_round_in_the_workspace(tmp_path):
    run = search(tmp_path, "alt", "--budget", "2", "--n0", "1", "--history", "no-observations")
    lines = observations(run)
    assert [o["mode"] for o in lines] == ["explore", "exploit"]
    layout = RunLayout(run)
    assert not layout.mirror.exists()
    final = read_round(layout)
    assert final.state == "done"
    assert final.last_round.round == 2
    seen = everything_in(layout.workspace)
    first, last = lines[0]["raw"]["candidates"][0], lines[1]["raw"]["candidates"][0]
    assert first["code_sha"] not in seen
    assert first["train_log"][-200:] not in seen
    assert last["code_sha"] in seen  # the bounded context: the last round, in round.json
    ObservationLog(layout.observations).verify()
    assert 'history = "no-observations"' in (run / "run.toml").read_text()
    again = arbo_run("--resume", str(run), "--history", "no-observations")  # the run's own switch: accepted
    assert again.returncode == 0, again.stderr
    assert observations(run) == lines


def test_history_none_gives_every_round_a_fresh_workspace_where_a_shell_agent_finds_no_earlier_one(tmp_path):
    run = search(tmp_path, "iid", "--budget", "3", "--n0", "1", "--history", "none", "--agent", IID_AGENT)
    lines = observations(run)
    assert lines[0]["decision"] == "accepted"
    # ψ reads no acceptance record under this history: it never exploits, as it would after round 1.
    assert [o["mode"] for o in lines] == ["explore", "explore", "explore"]
    layout = RunLayout(run)
    with scored_commits(layout) as repo:  # the host's archive: every round, as it was scored
        for o in lines:
            code = repo.read_file_at(o["commit"], f"iteration_{o['round']:03d}/reward1.py")
            assert f"IID-ROUND-{o['round']}-MARK" in code
            # What the agent's shell found of earlier rounds in its workspace, files and git alike.
            assert "# found earlier rounds: []" in code
    with WorkspaceRepo(layout) as repo:  # the last round's workspace: the bootstrap and its one commit
        assert {c.sha for c in repo.lineage().commits} == {repo.bootstrap_sha, lines[-1]["commit"]}
    final = read_round(layout)
    assert (final.state, final.incumbent, final.progress) == ("done", None, [])
    for n in (1, 2, 3):
        prompt = (run / "host" / "logs" / f"round_{n:03d}.prompt.md").read_text()
        assert "## No history" in prompt
        assert "incumbent" not in prompt
    assert not layout.mirror.exists()
    ObservationLog(layout.observations).verify()
    # `arbo validate` reads the incumbent's code from the archive.
    validated = arbo_validate(run, "5")
    assert validated.returncode == 0, validated.stderr


def test_the_same_shell_agent_under_the_full_history_finds_the_earlier_round(tmp_path):
    options = [
        "--budget",
        "2",
        "--n0",
        "1",
        "--agent",
        IID_AGENT,
        "--runs-dir",
        str(tmp_path),
        "--run-id",
        "full",
    ]
    done = arbo_run(*TINY, *options, timeout=600)
    assert done.returncode == 0, done.stderr
    run = tmp_path / "full"
    second = observations(run)[1]
    with WorkspaceRepo(RunLayout(run)) as repo:
        code = repo.read_file_at(second["commit"], "iteration_002/reward1.py")
    assert "# found earlier rounds: [1]" in code  # the probe works: what the IID control hides is there


def test_history_none_resets_the_workspace_under_a_live_session_between_its_rounds(tmp_path):
    run = search(tmp_path, "iid-session", "--budget", "2", "--history", "none", "--schedule", "none")
    lines = observations(run)
    assert [(o["mode"], o["decision"] != "no_commit") for o in lines] == [("none", True), ("none", True)]
    assert [e["round"] for e in journal(run) if e["event"] == "agent_started"] == [1]  # one session
    layout = RunLayout(run)
    with scored_commits(layout) as repo:
        bootstrap = repo.bootstrap_sha
        for o in lines:  # each round's commit grew from the bootstrap alone, not from the round before
            assert o["parent"] == bootstrap
            assert repo.read_file_at(o["commit"], f"iteration_{o['round']:03d}/reward1.py")
    with WorkspaceRepo(layout) as repo:
        assert lines[0]["commit"] not in {c.sha for c in repo.lineage().commits}
    assert "No result comes back" in (run / "host" / "logs" / "round_001.prompt.md").read_text()


@pytest.mark.slow
def test_explore_only_with_embedding_retrieval_explores_every_round(tmp_path):
    run = search(
        tmp_path, "explore", "--budget", "2", "--schedule", "explore-only", "--history", "retrieval-embed"
    )
    lines = observations(run)
    assert [o["mode"] for o in lines] == ["explore", "explore"]
    assert all(o["branch"].startswith("explore/") for o in lines)
    assert_records_agree(run)  # the mirror is kept, for the server's retriever


@pytest.mark.slow
def test_exploit_only_without_a_belief_exploits_on_main_and_never_writes_analysis(tmp_path):
    run = search(tmp_path, "exploit", "--budget", "2", "--schedule", "exploit-only", "--history", "no-belief")
    lines = observations(run)
    assert [(o["mode"], o["branch"], o["decision"] != "no_commit") for o in lines] == [
        ("exploit", "main", True),
        ("exploit", "main", True),
    ]
    layout = RunLayout(run)
    assert not layout.analysis_md.exists()
    with WorkspaceRepo(layout) as repo:
        assert all("analysis.md" not in c.files for c in repo.lineage().commits)
    assert "analysis.md" not in (run / "host" / "logs" / "round_001.prompt.md").read_text()
    assert_records_agree(run)


def test_without_a_schedule_one_session_of_the_agent_plays_every_round(tmp_path):
    run = search(tmp_path, "none", "--budget", "2", "--schedule", "none", "--history", "retrieval-ga")
    lines = observations(run)
    assert [(o["mode"], o["decision"] != "no_commit") for o in lines] == [("none", True), ("none", True)]
    started = [e for e in journal(run) if e["event"] == "agent_started"]
    assert [(e["round"], e.get("session")) for e in started] == [(1, True)]
    log = (run / "host" / "logs" / "session_001.log").read_text()
    assert "--session" in log
    assert "agent session exit status 0" in log
    prompt = (run / "host" / "logs" / "round_001.prompt.md").read_text()
    assert "search_mode" not in prompt
    assert "until that round's state is `done`" in prompt
    assert_records_agree(run)


@pytest.mark.slow
def test_an_openai_session_without_a_schedule_records_each_rounds_tokens(tmp_path, chat_server, monkeypatch):
    from tests.test_openai_agent import KEY, KEY_VAR, MODEL

    server = chat_server()
    monkeypatch.setenv(KEY_VAR, KEY)
    run = search(
        tmp_path, "openai", "--budget", "2", "--schedule", "none", "--agent", "openai", "--base-url", server.url,
        "--model", MODEL, "--api-key-env", KEY_VAR,
    )  # fmt: skip
    lines = observations(run)
    assert [o["decision"] != "no_commit" for o in lines] == [True, True]
    assert all(o["tokens"]["prompt_tokens"] > 0 for o in lines)
    prompt, completion = server.usage_sums()
    assert sum(o["tokens"]["prompt_tokens"] for o in lines) == prompt
    assert sum(o["tokens"]["completion_tokens"] for o in lines) == completion
    assert [e["round"] for e in journal(run) if e["event"] == "agent_started"] == [1]
    assert_records_agree(run)


@pytest.mark.slow
def test_a_session_whose_first_round_is_its_last_ends_cleanly(tmp_path):
    run = search(tmp_path, "one", "--budget", "1", "--schedule", "none")
    (line,) = observations(run)
    assert (line["mode"], line["samples_used"]) == ("none", 1)
    assert read_round(RunLayout(run)).state == "done"
    (ended,) = [e for e in journal(run) if e["event"] == "session_ended"]
    assert (ended["round"], ended["returncode"]) == (1, 0)
    assert "agent session exit status 0" in (run / "host" / "logs" / "session_001.log").read_text()


@pytest.mark.slow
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
def test_resume_after_a_host_crash_stops_the_orphaned_session_and_starts_a_new_one(tmp_path, isolation):
    import os
    import signal
    import time

    from tests.test_host_loop import ARBO_RUN, ROOT, processes_with

    args = [*TINY, "--budget", "3", "--max-attempts", "1", "--round-timeout", "3", "--schedule", "none"]
    args += ["--agent", "command:sleep $((300 + 13)); true", "--agent-sandbox", isolation]
    args += [
        *(["--unsafe-agent"] if isolation == "none" else []),
        "--runs-dir",
        str(tmp_path),
        "--run-id",
        "s",
    ]
    host = subprocess.Popen(
        [*ARBO_RUN, *args],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    run = tmp_path / "s"
    deadline = time.monotonic() + 60
    try:
        while not processes_with("sleep 313"):
            assert time.monotonic() < deadline
            assert host.poll() is None
            time.sleep(0.1)
    finally:
        os.killpg(host.pid, signal.SIGKILL)  # the host's group only: the session leads its own
        host.wait()
    if isolation == "bwrap":
        # The sandbox dies with the host that started it, and the session in it.
        while processes_with("sleep 313"):
            assert time.monotonic() < deadline, "the sandboxed session outlived its host"
            time.sleep(0.1)
    else:
        assert processes_with("sleep 313")  # orphaned: resume must stop it
    done = arbo_run("--resume", str(run))
    assert done.returncode == 0, done.stderr
    assert processes_with("sleep 313") == []
    (line,) = observations(run)
    assert (line["decision"], [e["kind"] for e in line["events"]]) == ("no_commit", ["agent_timeout"])
    started = [e for e in journal(run) if e["event"] == "agent_started"]
    assert [e.get("session") for e in started] == [True, True]
    ended = [e for e in journal(run) if e["event"] == "session_ended"]
    # Killed: the orphan by the resume, the new session at the round timeout.
    assert [(e["pgid"], e["returncode"]) for e in ended] == [(s["pgid"], None) for s in started]
