"""`arbo-mcp --run RUN` as a real subprocess, over stdio and over streamable HTTP on 127.0.0.1."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import anyio
import httpx2
import pytest
from mcp import Client, StdioServerParameters
from mcp.client.streamable_http import streamable_http_client
from mcp.shared._httpx_utils import create_mcp_http_client
from mcp.shared.exceptions import MCPDeprecationWarning, MCPError
from mcp.shared.subscriptions import ResourceUpdated
from server_fixtures import GOOD_REWARD, Run, resource_text, round_json, structured, wait_for_port

from arbo_mcp.server.app import ROUND_URI, TOOLS

pytestmark = pytest.mark.anyio
SERVER = [sys.executable, "-m", "arbo_mcp.server.cli"]


def stdio(run: Run) -> StdioServerParameters:
    return StdioServerParameters(command=SERVER[0], args=[*SERVER[1:], "--run", str(run.root)])


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


TOKEN = "test-token-0123456789"


@contextlib.asynccontextmanager
async def authed(url: str, token: str = TOKEN):
    """A streamable HTTP transport that sends the bearer token (and closes its HTTP client after)."""
    async with (
        create_mcp_http_client(headers={"Authorization": f"Bearer {token}"}) as http,
        streamable_http_client(url, http_client=http) as streams,
    ):
        yield streams


@pytest.fixture
async def http_server(run: Run, tmp_path: Path) -> AsyncIterator[str]:
    port = free_port()
    log = (tmp_path / "server.log").open("wb")
    process = subprocess.Popen(  # the token in the environment: a command line is public (/proc/PID/cmdline)
        [*SERVER, "--run", str(run.root), "--http", f"127.0.0.1:{port}"],
        stdout=log,
        stderr=log,
        env={**os.environ, "ARBO_MCP_TOKEN": TOKEN},
    )
    try:
        await wait_for_port("127.0.0.1", port)
        yield f"http://127.0.0.1:{port}/mcp"
    finally:
        os.kill(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait(timeout=10)
        log.close()


async def test_over_stdio_a_client_reads_tools_round_and_resources(run):
    async with Client(stdio(run)) as client:
        assert {t.name for t in (await client.list_tools()).tools} == TOOLS
        assert structured(await client.call_tool("get_round", {}))["round"] == 3
        assert "toy-reach" in resource_text(await client.read_resource("arbo://task"))


async def test_over_stdio_a_round_is_written_committed_and_announced(run):
    async with (
        Client(stdio(run)) as client,
        client.listen(resource_subscriptions=[ROUND_URI]) as subscription,
    ):
        structured(await client.call_tool("checkout", {"branch": "main"}))
        structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
        structured(await client.call_tool("commit_round", {}))
        with anyio.fail_after(10):
            assert await subscription.__anext__() == ResourceUpdated(uri=ROUND_URI)
    assert round_json(run)["state"] == "evaluating"


async def test_over_stdio_a_2025_client_is_notified_after_resources_subscribe(run):
    seen = anyio.Event()

    async def on_message(message) -> None:
        notification = getattr(message, "root", message)
        if getattr(notification, "method", None) == "notifications/resources/updated":
            seen.set()

    async with Client(stdio(run), mode="legacy", message_handler=on_message) as client:
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(ROUND_URI)
        run.publish_next_round()
        with anyio.fail_after(10):
            await seen.wait()


async def test_over_http_a_client_calls_tools_and_hears_the_next_round(run, http_server):
    async with Client(authed(http_server)) as client:
        assert {t.name for t in (await client.list_tools()).tools} == TOOLS
        page = structured(await client.call_tool("list_candidates", {"fields": ["file", "score"]}))
        assert page["total"] == 2
        async with client.listen(resource_subscriptions=[ROUND_URI]) as subscription:
            run.publish_next_round()
            with anyio.fail_after(10):
                assert await subscription.__anext__() == ResourceUpdated(uri=ROUND_URI)
        waited = structured(
            await client.call_tool("wait_for_next_round", {"after_round": 3, "timeout_seconds": 5})
        )
        assert (waited["advanced"], waited["round"]) == (True, 4)


async def test_over_http_a_2025_client_is_notified_after_resources_subscribe(run, http_server):
    seen = anyio.Event()

    async def on_message(message) -> None:
        notification = getattr(message, "root", message)
        if getattr(notification, "method", None) == "notifications/resources/updated":
            seen.set()

    async with Client(authed(http_server), mode="legacy", message_handler=on_message) as client:
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(ROUND_URI)
        run.publish_next_round()
        with anyio.fail_after(10):
            await seen.wait()


INITIALIZE = {
    "jsonrpc": "2.0",
    "id": 1,
    "method": "initialize",
    "params": {
        "protocolVersion": "2025-11-25",
        "capabilities": {},
        "clientInfo": {"name": "t", "version": "0"},
    },
}
MCP_HEADERS = {"Accept": "application/json, text/event-stream", "Content-Type": "application/json"}


async def post_initialize(url: str, **headers: str) -> httpx2.Response:
    async with httpx2.AsyncClient() as http:
        return await http.post(url, json=INITIALIZE, headers={**MCP_HEADERS, **headers})


async def test_over_http_a_request_without_the_token_is_refused(http_server):
    response = await post_initialize(http_server)
    assert response.status_code == 401
    assert response.headers["www-authenticate"].startswith("Bearer")
    assert (await post_initialize(http_server, Authorization="Bearer wrong")).status_code == 401
    assert (await post_initialize(http_server, Authorization=f"Bearer {TOKEN}")).status_code == 200


async def test_over_http_a_foreign_origin_is_refused_even_with_the_token(http_server):
    port = http_server.split(":")[2].split("/")[0]
    token = {"Authorization": f"Bearer {TOKEN}"}
    assert (await post_initialize(http_server, Origin="http://evil.example", **token)).status_code == 403
    assert (await post_initialize(http_server, Host="evil.example", **token)).status_code == 421
    own = await post_initialize(http_server, Origin=f"http://localhost:{port}", **token)
    assert own.status_code == 200


async def test_over_http_a_client_with_the_wrong_token_cannot_connect(http_server):
    # The SDK reports the 401 as an MCPError inside its task groups' exception groups.
    with pytest.RaisesGroup(pytest.RaisesExc(MCPError, match="error response"), flatten_subgroups=True):
        async with Client(authed(http_server, token="wrong")) as client:
            await client.list_tools()


async def test_without_a_token_the_server_makes_one_and_prints_it_once(run, tmp_path):
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "ARBO_MCP_TOKEN"}
    process = subprocess.Popen(
        [*SERVER, "--run", str(run.root), "--http", f"127.0.0.1:{port}"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        env=env,
    )
    try:
        line = process.stderr.readline().decode()
        token = line.split("Bearer ")[1].split("'")[0]
        assert len(token) >= 32
        await wait_for_port("127.0.0.1", port)
        url = f"http://127.0.0.1:{port}/mcp"
        async with Client(authed(url, token=token)) as client:
            assert structured(await client.call_tool("get_round", {}))["round"] == 3
    finally:
        os.kill(process.pid, signal.SIGTERM)
        process.wait(timeout=10)
        process.stderr.close()


def test_the_cli_refuses_a_non_loopback_address_without_allow_remote(run):
    result = subprocess.run(
        [*SERVER, "--run", str(run.root), "--http", "0.0.0.0:0"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "--allow-remote" in result.stderr


def test_the_cli_refuses_a_folder_that_is_not_a_run(tmp_path):
    result = subprocess.run([*SERVER, "--run", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "not a run directory" in result.stderr


# `arbo serve`: the token from a file or the environment, never on a command line (issue 23 F9).

ARBO_SERVE = [sys.executable, "-m", "arbo_mcp.cli", "serve"]


@contextlib.asynccontextmanager
async def arbo_serve(run: Run, tmp_path: Path, *token_args: str, env: dict[str, str] | None = None):
    """`arbo serve --http` on a free port (no sandbox: the token's path is what is tested), its URL."""
    port = free_port()
    log = (tmp_path / "serve.log").open("wb")
    clean = {k: v for k, v in os.environ.items() if k != "ARBO_MCP_TOKEN"}
    process = subprocess.Popen(
        [
            *ARBO_SERVE,
            "--run",
            str(run.root),
            "--http",
            f"127.0.0.1:{port}",
            "--sandbox",
            "none",
            *token_args,
        ],
        stdout=log,
        stderr=log,
        env={**clean, **(env or {})},
    )
    try:
        await wait_for_port("127.0.0.1", port)
        yield process, f"http://127.0.0.1:{port}/mcp"
    finally:
        os.kill(process.pid, signal.SIGTERM)
        process.wait(timeout=10)
        log.close()


def command_lines_with(secret: str) -> list[str]:
    """Every process command line on this machine that holds `secret`."""
    found = []
    for entry in os.listdir("/proc"):
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if secret.encode() in cmdline:
            found.append(cmdline.replace(b"\0", b" ").decode(errors="replace"))
    return found


async def test_arbo_serve_reads_the_token_from_a_file_and_no_command_line_holds_it(run, tmp_path):
    token = "file-token-" + os.urandom(8).hex()
    secret = tmp_path / "token"
    secret.write_text(token + "\n")
    secret.chmod(0o600)
    async with arbo_serve(run, tmp_path, "--token-file", str(secret)) as (process, url):
        async with Client(authed(url, token=token)) as client:
            assert structured(await client.call_tool("get_round", {}))["round"] == 3
        assert (await post_initialize(url, Authorization="Bearer wrong")).status_code == 401
        assert command_lines_with(token) == []
        assert b"--token" not in Path(f"/proc/{process.pid}/cmdline").read_bytes()


async def test_arbo_serve_reads_the_token_from_the_variable_it_is_told(run, tmp_path):
    token = "env-token-" + os.urandom(8).hex()
    async with arbo_serve(run, tmp_path, "--token-env", "MY_TOKEN", env={"MY_TOKEN": token}) as (_, url):
        async with Client(authed(url, token=token)) as client:
            assert structured(await client.call_tool("get_round", {}))["round"] == 3
        assert command_lines_with(token) == []


def serve_refusal(run: Run, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*ARBO_SERVE, "--run", str(run.root), "--http", "127.0.0.1:0", "--sandbox", "none", *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **(env or {})},
    )


def test_arbo_serve_refuses_a_token_on_its_command_line_saying_where_to_put_it(run):
    done = serve_refusal(run, "--token", "t0ken")
    assert done.returncode == 2
    assert "a token on the command line is readable by every user of this machine" in done.stderr
    assert "--token-file FILE" in done.stderr


def test_arbo_serve_refuses_a_token_file_others_can_read_an_empty_one_and_a_missing_variable(run, tmp_path):
    secret = tmp_path / "token"
    secret.write_text("t0ken\n")
    secret.chmod(0o644)
    done = serve_refusal(run, "--token-file", str(secret))
    assert done.returncode == 2
    assert f"chmod 600 {secret}" in done.stderr
    secret.write_text("\n")
    secret.chmod(0o600)
    assert "holds no usable token" in serve_refusal(run, "--token-file", str(secret)).stderr
    assert "cannot read" in serve_refusal(run, "--token-file", str(tmp_path / "none")).stderr
    missing = serve_refusal(run, "--token-env", "NO_SUCH_TOKEN_VARIABLE")
    assert missing.returncode == 2
    assert "$NO_SUCH_TOKEN_VARIABLE is not set" in missing.stderr
