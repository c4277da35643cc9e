"""`arbo-mcp --run RUN` as a real subprocess, over stdio and over streamable HTTP on 127.0.0.1."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import anyio
import pytest
from mcp import Client, StdioServerParameters
from mcp.shared.exceptions import MCPDeprecationWarning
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


@pytest.fixture
async def http_server(run: Run, tmp_path: Path) -> AsyncIterator[str]:
    port = free_port()
    log = (tmp_path / "server.log").open("wb")
    process = subprocess.Popen(
        [*SERVER, "--run", str(run.root), "--http", f"127.0.0.1:{port}"], stdout=log, stderr=log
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
    async with Client(http_server) as client:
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
        assert waited["round"]["round"] == 4


async def test_over_http_a_2025_client_is_notified_after_resources_subscribe(run, http_server):
    seen = anyio.Event()

    async def on_message(message) -> None:
        notification = getattr(message, "root", message)
        if getattr(notification, "method", None) == "notifications/resources/updated":
            seen.set()

    async with Client(http_server, mode="legacy", message_handler=on_message) as client:
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(ROUND_URI)
        run.publish_next_round()
        with anyio.fail_after(10):
            await seen.wait()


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
