"""Our proposers under the ablation switches: each reads the served tool list and uses what is there.

The scripted proposer and the OpenAI-compatible loop run as the host starts them (their CLIs over
stdio, the server started with the run's switches), against real run directories and, for the loop,
the local Chat Completions stand-in."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import anyio
import git
import pytest
from ablation_fixtures import variant_run
from chat_server import CANDIDATE
from mcp import Client
from server_fixtures import Run, round_json

from arbo_mcp.server import build_server
from arbo_mcp.workspace import Observation, ObservationLog, read_round, write_round
from arbo_mcp.workspace.variants import Variant
from clients.openai_agent import parse_usage
from clients.openai_agent.loop import (
    NEW_ROUND_MARK,
    Settings,
    TranscriptLog,
    _next_round,
    chat_client,
    run_session,
)

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "tasks" / "reacher" / "reference_reward.py"
KEY_VAR = "ARBO_TEST_CHAT_KEY"
KEY = "sk-test-not-a-secret"
MODEL = "scripted-designer"


def server_command(variant: Variant) -> str:
    return " ".join([sys.executable, "-m", "arbo_mcp.server.cli", *variant.server_flags()])


def scripted(run: Run, variant: Variant) -> subprocess.CompletedProcess[str]:
    argv = [
        sys.executable,
        "-m",
        "clients.scripted",
        "--run",
        str(run.root),
        "--seed-program",
        str(REFERENCE),
    ]
    return subprocess.run(
        [*argv, "--server-command", server_command(variant)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


def openai_cli(run: Run, url: str, variant: Variant) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, KEY_VAR: KEY}
    argv = [sys.executable, "-m", "clients.openai_agent", "--run", str(run.root), "--base-url", url]
    argv += ["--model", MODEL, "--api-key-env", KEY_VAR, "--server-command", server_command(variant)]
    return subprocess.run(argv, input="", capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)


def head_of_round(run: Run, number: int = 3) -> git.Commit:
    repo = git.Repo(run.layout.workspace)
    (commit,) = [c for c in repo.iter_commits("--all") if c.message.startswith(f"Round {number}:")]
    return commit


# The scripted proposer


@pytest.mark.parametrize("history", ["no-observations", "retrieval-embed", "retrieval-ga"])
def test_the_scripted_proposer_refines_the_incumbent_without_the_history_tools(tmp_path, history):
    run = variant_run(tmp_path / "run", history)
    done = scripted(run, Variant(history=history))
    assert done.returncode == 0, done.stderr
    commit = head_of_round(run)
    analysis = (commit.tree / "analysis.md").data_stream.read().decode()
    assert "Merged `explore/first` into `main`" in analysis
    assert "Base program: the incumbent iteration_001/reward1.py (score 0.5)" in analysis
    assert round_json(run)["state"] == "evaluating"


def test_the_scripted_proposer_keeps_no_notes_without_a_belief(tmp_path):
    run = variant_run(tmp_path / "run", "no-belief")
    done = scripted(run, Variant(history="no-belief"))
    assert done.returncode == 0, done.stderr
    commit = head_of_round(run)
    assert commit.message.strip() == "Round 3: candidates"
    assert sorted(item.path for item in commit.tree.traverse() if item.type == "blob") == sorted(
        {
            "env.py",
            "TASK.md",
            ".gitignore",
            "analysis.md",
            "iteration_001/reward1.py",
            "iteration_001/reward2.py",
        }
        | {f"iteration_003/reward{k}.py" for k in (1, 2, 3)}
    )  # analysis.md is round 1's, merged from explore/first: this round wrote none
    assert commit.stats.files.keys() == {f"iteration_003/reward{k}.py" for k in (1, 2, 3)}


def test_without_a_schedule_the_scripted_proposer_stays_on_its_branch_and_climbs_from_the_best(tmp_path):
    run = variant_run(tmp_path / "run", "full", "none")
    done = scripted(run, Variant(schedule="none"))
    assert done.returncode == 0, done.stderr
    commit = head_of_round(run)
    assert git.Repo(run.layout.workspace).active_branch.name == "explore/first"  # where it was left
    analysis = (commit.tree / "analysis.md").data_stream.read().decode()
    assert "# Round 3 (none)" in analysis
    assert "the best so far iteration_001/reward1.py" in analysis


@pytest.mark.parametrize("schedule", ["alternating", "none"])
def test_under_the_iid_control_the_scripted_proposer_varies_the_seed_afresh_on_main(tmp_path, schedule):
    run = variant_run(tmp_path / "run", "none", schedule)
    done = scripted(run, Variant(history="none", schedule=schedule))
    assert done.returncode == 0, done.stderr
    commit = head_of_round(run)
    assert commit.parents[0].hexsha == run.bootstrap  # the only commit the fresh workspace had
    assert commit.stats.files.keys() == {f"iteration_003/reward{k}.py" for k in (1, 2, 3)}
    assert commit.message.strip() == "Round 3: candidates"  # no notes: commit_round takes no message
    assert git.Repo(run.layout.workspace).active_branch.name == "main"
    assert round_json(run)["state"] == "evaluating"


# The OpenAI-compatible loop


def test_the_openai_loop_offers_no_analysis_without_a_belief_and_commits_without_one(tmp_path, chat_server):
    run = variant_run(tmp_path / "run", "no-belief")
    server = chat_server()
    done = openai_cli(run, server.url, Variant(history="no-belief"))
    assert done.returncode == 0, done.stderr
    first = server.requests()[0]["request"]
    assert "analysis" not in first["messages"][0]["content"]
    assert "write_analysis" not in {t["function"]["name"] for t in first["tools"]}
    commit = head_of_round(run)
    assert commit.stats.files.keys() == {"iteration_003/reward1.py"}
    assert (commit.tree / "iteration_003" / "reward1.py").data_stream.read().decode() == CANDIDATE


def test_the_openai_loop_offers_only_the_served_tools_without_observations(tmp_path, chat_server):
    run = variant_run(tmp_path / "run", "no-observations")
    server = chat_server()
    done = openai_cli(run, server.url, Variant(history="no-observations"))
    assert done.returncode == 0, done.stderr
    offered = {t["function"]["name"] for t in server.requests()[0]["request"]["tools"]}
    assert offered == Variant(history="no-observations").tools - {"wait_for_next_round"}
    assert parse_usage(done.stdout).stop == "committed"


def test_the_openai_loop_under_the_iid_control_offers_no_history_and_speaks_of_none(tmp_path, chat_server):
    run = variant_run(tmp_path / "run", "none")
    server = chat_server()
    done = openai_cli(run, server.url, Variant(history="none"))
    assert done.returncode == 0, done.stderr
    first = server.requests()[0]["request"]
    assert {t["function"]["name"] for t in first["tools"]} == Variant(history="none").tools - {
        "wait_for_next_round"
    }
    system, prompt = first["messages"][0]["content"], first["messages"][1]["content"]
    assert "history" not in system
    instruction, _task_md, steering = prompt.split("\n\n---\n\n")  # (the fixture's TASK.md is full's)
    assert "## No history" in instruction
    assert "incumbent" not in instruction + steering
    assert head_of_round(run).stats.files.keys() == {"iteration_003/reward1.py"}


async def play_host(run: Run, rounds: int) -> list[int]:
    """What the host does between the rounds of a session: on each hand-over, record the round and
    publish the next; after `rounds`, publish done. Returns the rounds it saw committed."""
    committed = []
    log = ObservationLog(run.layout.observations)
    with anyio.fail_after(60):
        while len(committed) < rounds:
            current = read_round(run.layout)
            if current.state != "evaluating":
                await anyio.sleep(0.05)
                continue
            committed.append(current.round)
            last = log.read()[-1]
            log.append(
                Observation(
                    round=current.round, mode="none", decision="no_commit", reward=None,
                    samples_used=last.samples_used, attempts_used=last.attempts_used + 1,
                )
            )  # fmt: skip
            if run.layout.history_dir.exists():
                log.mirror_to(run.layout.mirror)
            if len(committed) == rounds:
                write_round(run.layout, current.model_copy(update={"state": "done"}))
            else:
                run.publish_next_round()
    return committed


@pytest.mark.anyio
@pytest.mark.parametrize("history", ["full", "none"])
async def test_an_openai_session_plays_round_after_round_in_one_conversation(tmp_path, chat_server, history):
    run = variant_run(tmp_path / "run", history, "none")
    server = chat_server()
    stream = io.StringIO()
    log = TranscriptLog(stream)
    reports = []
    chat = chat_client(server.url, KEY, max_retries=1, timeout=30, log=log)
    async with Client(build_server(run.root)) as mcp:
        prompt = (await mcp.get_prompt("reward_design")).messages[0].content.text
        async with anyio.create_task_group() as tasks:
            seen: list[list[int]] = []

            async def host() -> None:
                seen.append(await play_host(run, rounds=2))

            tasks.start_soon(host)
            usage = await run_session(mcp, chat, Settings(model=MODEL), prompt, log, reports.append, 5)
    await chat.close()
    assert seen == [[3, 4]]
    assert usage.stop == "committed"
    assert [r.stop for r in reports] == ["committed", "committed"]
    assert reports[0].turns < reports[1].turns == usage.turns
    assert (usage.prompt_tokens, usage.completion_tokens) == server.usage_sums()
    requests = server.requests()
    last = requests[-1]["request"]["messages"]
    assert last[1]["content"] == prompt  # one conversation: round 4 still holds round 3's start
    (opened,) = [
        m["content"] for m in last if m["role"] == "user" and m["content"].startswith(NEW_ROUND_MARK)
    ]
    # Under the IID control no result comes back, and the loop does not say one did.
    assert ("The results of your last commit are in" in opened) == (history == "full")
    assert "every round" in last[0]["content"]
    assert "search_mode" not in prompt
    assert "wait_for_next_round" not in {t["function"]["name"] for t in requests[0]["request"]["tools"]}
    rounds = [
        json.loads(m["content"])["round"]
        for m in last
        if m["role"] == "tool" and '"steering_prompt"' in m["content"]
    ]
    assert rounds == [3, 4]


@pytest.mark.anyio
async def test_a_session_finds_the_round_the_host_published_before_it_asked(tmp_path):
    # The host may publish round N+1 between the agent's commit of round N and its next call (one run
    # in ~25 did under load): the session must wait for a round after N, not after the current one.
    run = variant_run(tmp_path / "run", "full", "none")
    committed = read_round(run.layout).round
    run.publish_next_round()
    async with Client(build_server(run.root)) as mcp:
        with anyio.fail_after(20):
            current = await _next_round(mcp, committed, wait_seconds=1)
    assert current["round"] == committed + 1
    assert current["state"] == "proposing"
