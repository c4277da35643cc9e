"""Subscribers of both protocol eras hear when the host publishes a new round."""

from __future__ import annotations

import json

import anyio
import pytest
from mcp import Client
from mcp.shared.exceptions import MCPDeprecationWarning
from mcp.shared.subscriptions import ResourceUpdated
from server_fixtures import resource_text

from arbo_mcp.server.app import OBSERVATIONS_URI, ROUND_URI, build_server

pytestmark = pytest.mark.anyio


class Updates:
    """Collects `notifications/resources/updated` URIs from a client's message handler."""

    def __init__(self) -> None:
        self.send, self.receive = anyio.create_memory_object_stream[str](100)

    async def __call__(self, message) -> None:
        notification = getattr(message, "root", message)
        if getattr(notification, "method", None) == "notifications/resources/updated":
            await self.send.send(str(notification.params.uri))

    async def next(self, seconds: float = 10.0) -> str:
        with anyio.fail_after(seconds):
            return await self.receive.receive()

    def close(self) -> None:
        self.send.close()
        self.receive.close()


@pytest.fixture
def updates():
    collected = Updates()
    yield collected
    collected.close()


async def test_a_2025_client_subscribed_with_resources_subscribe_hears_of_the_next_round(run, updates):
    server = build_server(run.root)
    async with Client(server, mode="legacy", message_handler=updates) as client:
        assert client.protocol_version == "2025-11-25"
        assert client.server_capabilities.resources.subscribe is True
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(ROUND_URI)
        run.publish_next_round()
        assert await updates.next() == ROUND_URI
        assert json.loads(resource_text(await client.read_resource(ROUND_URI)))["round"] == 4


async def test_a_2025_client_hears_only_what_it_still_subscribes_to(run, updates):
    async with Client(build_server(run.root), mode="legacy", message_handler=updates) as client:
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(ROUND_URI)
        with pytest.warns(MCPDeprecationWarning):
            await client.subscribe_resource(OBSERVATIONS_URI)
        with pytest.warns(MCPDeprecationWarning):
            await client.unsubscribe_resource(ROUND_URI)
        # The round changes first, so a notification for it would arrive before the observations'.
        run.publish_next_round()
        run.record_no_commit_round()
        assert await updates.next() == OBSERVATIONS_URI


async def test_a_2026_client_listening_with_subscriptions_listen_hears_of_the_next_round(run):
    async with Client(build_server(run.root)) as client:
        assert client.protocol_version == "2026-07-28"
        async with client.listen(resource_subscriptions=[ROUND_URI]) as subscription:
            run.publish_next_round()
            with anyio.fail_after(10):
                event = await subscription.__anext__()
        assert event == ResourceUpdated(uri=ROUND_URI)
        assert json.loads(resource_text(await client.read_resource(ROUND_URI)))["round"] == 4
