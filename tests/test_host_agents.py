"""The agents `arbo run` launches: a user's command, the CLI coding agents, persistent agents over HTTP."""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import anyio
import pytest
from mcp import Client
from mcp.client.streamable_http import streamable_http_client
from mcp.shared._httpx_utils import create_mcp_http_client

from arbo_mcp.host import agents
from arbo_mcp.host.agents import ServerSpec, mcp_config, parse_usage, read_transcript
from arbo_mcp.shared import TokenUsage
from tests.conftest import ROOT
from tests.server_fixtures import structured, wait_for_port
from tests.test_host_loop import GIT_AGENT, REFERENCE, SEARCH, arbo_run, assert_records_agree, observations

NPM_BIN = Path(os.environ.get("ARBO_AGENT_CLI_BIN", ROOT / ".tools" / "node_modules" / ".bin"))


def cli(name: str) -> str | None:
    return shutil.which(name) or (str(NPM_BIN / name) if (NPM_BIN / name).exists() else None)


@pytest.mark.e2e
@pytest.mark.mujoco
def test_a_command_agent_drives_a_search_through_the_server_command_it_is_given(tmp_path: Path):
    scripted = [sys.executable, "-m", "clients.scripted", "--seed", "0", "--seed-program", str(REFERENCE)]
    command = f'{shlex.join(scripted)} --run "$ARBO_RUN" --server-command "$ARBO_MCP_COMMAND"'
    done = arbo_run(*SEARCH, "--agent", f"command:{command}", "--runs-dir", str(tmp_path), "--run-id", "cmd")
    assert done.returncode == 0, done.stderr
    lines = observations(tmp_path / "cmd")
    assert lines[-1]["samples_used"] == 3
    assert all(o["decision"] != "no_commit" for o in lines)
    assert_records_agree(tmp_path / "cmd")


@pytest.mark.mujoco
def test_a_crashing_agent_costs_an_attempt_and_the_search_goes_on(tmp_path: Path):
    crash_then_commit = f'[ "$ARBO_ROUND" = 1 ] && exit 3; {GIT_AGENT.removeprefix("command:")} 1'
    done = arbo_run(
        *SEARCH[:-2], "--max-attempts", "2", "--agent", f"command:{crash_then_commit}",
        "--runs-dir", str(tmp_path), "--run-id", "crash",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    first, second = observations(tmp_path / "crash")
    assert (first["decision"], first["samples_used"], first["attempts_used"]) == ("no_commit", 0, 1)
    assert [e["kind"] for e in first["events"]] == ["agent_error"]
    assert (second["decision"], second["samples_used"]) == ("accepted", 1)
    assert_records_agree(tmp_path / "crash")


def test_the_agent_sees_only_the_host_variables_the_user_names(tmp_path: Path, monkeypatch):
    monkeypatch.setenv("ARBO_TEST_SECRET", "do-not-leak")
    monkeypatch.setenv("ARBO_TEST_NAMED", "visible")
    # The workspace is the one place of the run the agent may write (see test_hostile_agents.py).
    seen = tmp_path / "env" / "workspace" / "env.json"
    dump = f"{sys.executable} -c 'import json, os; print(json.dumps(dict(os.environ)))' > env.json"
    done = arbo_run(
        *SEARCH[:-2], "--max-attempts", "1", "--agent", f"command:{dump}", "--agent-env", "ARBO_TEST_NAMED",
        "--runs-dir", str(tmp_path), "--run-id", "env",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    env = json.loads(seen.read_text())
    assert "ARBO_TEST_SECRET" not in env
    assert env["ARBO_TEST_NAMED"] == "visible"
    assert env["ARBO_ROUND"] == "1"
    assert Path(env["ARBO_RUN"]) == tmp_path / "env"
    assert shlex.split(env["ARBO_MCP_COMMAND"])[-2:] == ["--run", str(tmp_path / "env")]
    assert set(env) <= {*agents_base_env(), "ARBO_TEST_NAMED", "ARBO_RUN", "ARBO_WORKSPACE", "ARBO_ROUND",
                        "ARBO_MCP_COMMAND", "ARBO_LAUNCH", "PWD", "SHLVL", "_", "OLDPWD"}  # fmt: skip


def agents_base_env() -> set[str]:
    from arbo_mcp.host.agents.launch import _BASE_ENV

    return set(_BASE_ENV)


def test_each_generated_client_config_parses_and_names_the_run():
    run = Path("/runs/r1")
    stdio, http = ServerSpec.stdio(run), ServerSpec(url="http://127.0.0.1:8765/mcp")
    for client in agents.CONFIG_CLIENTS:
        for spec in (stdio, http):
            text = mcp_config(client, spec)
            data = tomllib.loads(text)["mcp_servers"] if client == "codex" else json.loads(text)
            entry = (data if client == "codex" else data["servers" if client == "vscode" else "mcpServers"])[
                "arbo"
            ]
            if spec is stdio:
                assert entry["args"][-2:] == ["--run", str(run)]
            else:
                assert "8765/mcp" in (entry.get("url") or entry.get("httpUrl"))
                assert "ARBO_MCP_TOKEN" in json.dumps(entry)  # the token's variable, never a token


def test_the_cli_agents_get_the_arbo_server_alone_and_no_human_in_the_loop(tmp_path: Path):
    server = ServerSpec.stdio(tmp_path / "run")
    workspace = tmp_path / "run" / "workspace"
    claude = agents.prepare("claude", agents.CliRun("P", workspace, tmp_path / "c", server))
    assert Path(claude.argv[0]).name == "claude"
    assert claude.argv[1:3] == ["-p", "P"]
    assert {"--strict-mcp-config", "--no-session-persistence"} <= set(claude.argv)
    assert claude.argv[claude.argv.index("--permission-mode") + 1] == "dontAsk"
    assert claude.argv[claude.argv.index("--allowedTools") + 1] == "mcp__arbo"
    assert json.loads((tmp_path / "c" / "mcp.json").read_text())["mcpServers"]["arbo"]["args"][-1] == str(
        tmp_path / "run"
    )
    codex = agents.prepare("codex", agents.CliRun("P", workspace, tmp_path / "x", server))
    assert codex.prompt_on_stdin
    assert [Path(codex.argv[0]).name, codex.argv[1]] == ["codex", "exec"]
    assert codex.argv[codex.argv.index("--sandbox") + 1] == "workspace-write"
    config = tomllib.loads((Path(codex.env["CODEX_HOME"]) / "config.toml").read_text())
    assert config["mcp_servers"]["arbo"]["default_tools_approval_mode"] == "approve"
    assert config["mcp_servers"]["arbo"]["required"] is True
    gemini = agents.prepare("gemini", agents.CliRun("P", workspace, tmp_path / "g", server))
    assert gemini.argv[gemini.argv.index("--allowed-mcp-server-names") + 1] == "arbo"
    settings = json.loads((gemini.cwd / ".gemini" / "settings.json").read_text())
    assert settings["mcpServers"]["arbo"]["trust"] is True


def test_token_usage_is_read_from_each_agents_own_output():
    claude = json.dumps({"type": "result", "usage": {"input_tokens": 10, "cache_read_input_tokens": 5,
                                                     "cache_creation_input_tokens": 1, "output_tokens": 7}})  # fmt: skip
    assert parse_usage("claude", f"$ claude -p ...\n{claude}\n[arbo] agent exit status 0") == TokenUsage(
        prompt_tokens=16, completion_tokens=7
    )
    codex = "\n".join(
        json.dumps({"type": "turn.completed", "usage": {"input_tokens": n, "output_tokens": 2}})
        for n in (3, 4)
    )
    assert parse_usage("codex", codex) == TokenUsage(prompt_tokens=7, completion_tokens=4)
    gemini = json.dumps({"response": "ok", "stats": {"models": {"m": {"tokens": {"prompt": 9, "candidates": 2,
                                                                                 "thoughts": 1}}}}})  # fmt: skip
    assert parse_usage("gemini", gemini) == TokenUsage(prompt_tokens=9, completion_tokens=3)
    loop = (
        '{"arbo_agent_usage": {"prompt_tokens": 4, "completion_tokens": 5, "turns": 2, "stop": "committed"}}'
    )
    assert parse_usage("openai", loop) == TokenUsage(prompt_tokens=4, completion_tokens=5)
    assert parse_usage("claude", "Traceback (most recent call last):\n  boom") is None


def test_only_the_end_of_an_agents_output_is_read_back_for_its_tokens(tmp_path: Path):
    # An agent writes its output without limit: the host reads its end, where the totals are.
    result = json.dumps({"type": "result", "usage": {"input_tokens": 3, "output_tokens": 2}})
    log = tmp_path / "round_001.log"
    end = "\n" + result + "\n[arbo] agent exit status 0\n"
    log.write_text("x" * 100 + end)
    tail = read_transcript(log, tail=len(end))
    assert tail == end
    assert parse_usage("claude", tail) == TokenUsage(prompt_tokens=3, completion_tokens=2)
    assert read_transcript(log) == log.read_text()
    assert len(read_transcript(log, tail=10).encode()) == 10


@pytest.mark.mujoco
@pytest.mark.skipif(
    cli("claude") is None, reason="Claude Code is not installed (npm @anthropic-ai/claude-code)"
)
def test_arbo_run_launches_the_real_claude_cli_per_round_and_records_its_failure(tmp_path: Path):
    # No credentials here: Claude Code starts, is refused by the API, and the round is a no_commit.
    env = {**os.environ, "PATH": f"{Path(cli('claude')).parent}:{os.environ['PATH']}"}
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "run", *SEARCH[:-2], "--max-attempts", "1",
         "--round-timeout", "120", "--agent", "claude", "--runs-dir", str(tmp_path), "--run-id", "claude"],
        capture_output=True, text=True, timeout=240, cwd=ROOT, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (line,) = observations(tmp_path / "claude")
    assert line["decision"] == "no_commit"
    log = (tmp_path / "claude" / "host" / "logs" / "round_001.log").read_text()
    assert "--mcp-config" in log.splitlines()[0]
    assert '"$(cat ' in log.splitlines()[0]
    assert '"type":"result"' in log


@pytest.mark.parametrize("client", ["claude", "gemini"])
def test_the_agent_clis_report_the_generated_server_as_connected(tmp_path: Path, client: str):
    binary = cli(client)
    if binary is None:
        pytest.skip(f"{client} CLI is not installed")
    sys.path.insert(0, str(ROOT / "tests"))
    from server_fixtures import build_run

    run = build_run(tmp_path / "run")
    home = tmp_path / "home"
    (home / "project").mkdir(parents=True)
    entry = json.loads(mcp_config(client, ServerSpec.stdio(run.root)))["mcpServers"]["arbo"]
    env = {"PATH": os.environ["PATH"], "HOME": str(home)}
    if client == "claude":
        subprocess.run([binary, "mcp", "add-json", "--scope", "user", "arbo", json.dumps(entry)],
                       env=env, cwd=home / "project", check=True, capture_output=True, timeout=60)  # fmt: skip
        # `claude mcp list` checks servers only in a folder the user has trusted (as its first run asks).
        state = json.loads((home / ".claude.json").read_text())
        state.setdefault("projects", {}).setdefault(str(home / "project"), {})["hasTrustDialogAccepted"] = (
            True
        )
        (home / ".claude.json").write_text(json.dumps(state))
    else:
        launch = agents.prepare(
            "gemini", agents.CliRun("P", run.root / "workspace", home / "project", ServerSpec.stdio(run.root))
        )
        env.update(launch.env)
    listed = subprocess.run(
        [binary, "mcp", "list"], env=env, cwd=home / "project", capture_output=True, text=True, timeout=120
    )
    out = listed.stdout + listed.stderr
    assert "arbo" in out, out
    assert "Connected" in out, out


@contextlib.asynccontextmanager
async def authed(url: str, token: str):
    async with (
        create_mcp_http_client(headers={"Authorization": f"Bearer {token}"}) as http,
        streamable_http_client(url, http_client=http) as streams,
    ):
        yield streams


@pytest.mark.e2e
@pytest.mark.mujoco
@pytest.mark.anyio
async def test_a_persistent_agent_over_http_plays_every_round_of_an_agent_none_run(tmp_path: Path):
    from tests.test_server_transports import free_port

    good = REFERENCE.read_text()
    host = subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.cli", "run", *SEARCH[:-4], "--budget", "2", "--n-max", "1",
         "--max-attempts", "2", "--agent", "none", "--round-timeout", "200", "--runs-dir", str(tmp_path),
         "--run-id", "persist"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    run = tmp_path / "persist"
    port = free_port()
    with anyio.fail_after(120):
        while not (run / "workspace" / ".arbo" / "round.json").exists():
            await anyio.sleep(0.2)
    server = subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.cli", "serve", "--run", str(run), "--http", f"127.0.0.1:{port}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "ARBO_MCP_TOKEN": "t0ken-for-tests"},  # never on a command line (issue 23 F9)
    )  # fmt: skip
    try:
        await wait_for_port("127.0.0.1", port)
        async with Client(authed(f"http://127.0.0.1:{port}/mcp", "t0ken-for-tests")) as client:
            state = structured(await client.call_tool("get_round", {}))
            for n in (1, 2):
                assert (state["round"], state["mode"]) == (n, "explore")
                structured(await client.call_tool("checkout", {"branch": f"explore/p{n}"}))
                weighted = good.replace("-1.0 * float(", f"-{0.5 * n} * float(")
                structured(await client.call_tool("write_candidate", {"index": 1, "code": weighted}))
                structured(await client.call_tool("write_analysis", {"text": f"Round {n}: control weight."}))
                structured(await client.call_tool("commit_round", {"message": f"Round {n} probe"}))
                if n == 1:
                    waited = structured(
                        await client.call_tool(
                            "wait_for_next_round", {"after_round": 1, "timeout_seconds": 170}
                        )
                    )
                    assert (waited["advanced"], waited["round"]) == (True, 2)
                    state = structured(await client.call_tool("get_round", {}))
        _, err = host.communicate(timeout=200)
        assert host.returncode == 0, err
    finally:
        for proc in (host, server):
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    lines = observations(run)
    assert [(o["decision"] != "no_commit", o["samples_used"]) for o in lines] == [(True, 1), (True, 2)]
    assert_records_agree(run)


@pytest.mark.mujoco
def test_arbo_run_with_the_openai_agent_records_each_rounds_tokens(tmp_path: Path, chat_server, monkeypatch):
    from tests.test_openai_agent import KEY, KEY_VAR, MODEL

    server = chat_server()
    monkeypatch.setenv(KEY_VAR, KEY)
    done = arbo_run(
        *SEARCH[:-4], "--budget", "2", "--n-max", "1", "--max-attempts", "2", "--agent", "openai",
        "--base-url", server.url, "--model", MODEL, "--api-key-env", KEY_VAR,
        "--runs-dir", str(tmp_path), "--run-id", "openai",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = observations(tmp_path / "openai")
    assert [o["decision"] != "no_commit" for o in lines] == [True, True]
    prompt, completion = server.usage_sums()
    assert sum(o["tokens"]["prompt_tokens"] for o in lines) == prompt
    assert sum(o["tokens"]["completion_tokens"] for o in lines) == completion
    assert "per attempted candidate" in done.stdout
    assert_records_agree(tmp_path / "openai")
