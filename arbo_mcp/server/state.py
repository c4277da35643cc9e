"""The server's shared state (its lifespan object) and the watcher that announces a new round.

Change notifications reach clients of both protocol eras from one watcher task:

- 2026-07-28 clients open `subscriptions/listen`, which the SDK serves from a subscription bus; the
  watcher publishes `ResourceUpdated` events on that bus.
- 2025-11-25 clients send `resources/subscribe`; the server records the connection's session and the
  watcher sends each one `notifications/resources/updated` itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import AsyncIterator, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import anyio
from mcp.server.session import ServerSession
from mcp.server.subscriptions import InMemorySubscriptionBus, ResourceUpdated

from arbo_mcp.server.history import HistoryIndex
from arbo_mcp.server.search_pool import SearchWorkers
from arbo_mcp.workspace import RunLayout, WorkspaceRepo
from arbo_mcp.workspace.variants import Variant

logger = logging.getLogger(__name__)

ROUND_URI = "arbo://round/current"
OBSERVATIONS_URI = "arbo://observations"
SEND_SECONDS = 5.0
SLOW_CALLS = 2


@dataclass(frozen=True)
class ServerSettings:
    """How one server serves one run."""

    run: Path
    """The run directory, `runs/<run-id>/`; only its `workspace/` is ever read or written."""
    poll_seconds: float = 0.1
    """How often the watcher and `wait_for_next_round` look at round.json."""
    max_wait_seconds: float = 3600.0
    """The longest `wait_for_next_round` may block in one call."""
    variant: Variant = field(default_factory=Variant)
    """The run's history and schedule switches: which tools, resources and prompt texts are served.
    Set by whoever starts the server from what the host wrote (its command line, or run.toml), never
    from a workspace file."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "run", Path(self.run).resolve())


@dataclass
class RunState:
    """Everything the tools share: the run's paths, the history index, git, the write lock, subscribers."""

    settings: ServerSettings
    bus: InMemorySubscriptionBus
    history: HistoryIndex
    """Shared by every session of the server, so the index is parsed once."""
    layout: RunLayout = field(init=False)
    write_lock: anyio.Lock = field(default_factory=anyio.Lock)
    slow_calls: anyio.CapacityLimiter = field(default_factory=lambda: anyio.CapacityLimiter(SLOW_CALLS))
    """Reads and diffs, whose cost the agent's input sets, run in worker threads, this many at once: a
    flood of them queues, and never holds the event loop."""
    searches: SearchWorkers = field(default_factory=SearchWorkers)
    """The worker processes `search_files` runs in, each killed at its deadline."""
    committed: set[int] = field(default_factory=set)
    """Rounds this server committed, so a second `commit_round` is refused even before round.json shows it."""
    _subscribers: dict[int, tuple[ServerSession, set[str]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.layout = RunLayout(self.settings.run)

    @property
    def workspace(self) -> Path:
        return self.layout.workspace

    def repo(self) -> WorkspaceRepo:
        return WorkspaceRepo(self.layout)

    def subscribe(self, session: ServerSession, uri: str) -> None:
        key = _connection_key(session)
        _, uris = self._subscribers.setdefault(key, (session, set()))
        uris.add(uri)

    def unsubscribe(self, session: ServerSession, uri: str) -> None:
        entry = self._subscribers.get(_connection_key(session))
        if entry is not None:
            entry[1].discard(uri)

    async def announce(self, uri: str) -> None:
        """Tell every listener of both eras that `uri` changed."""
        await self.bus.publish(ResourceUpdated(uri=uri))
        for key, (session, uris) in list(self._subscribers.items()):
            if uri not in uris:
                continue
            sent = False
            # A connection that went away may fail or hang on send; either way the watcher moves on.
            with anyio.move_on_after(SEND_SECONDS), contextlib.suppress(Exception):
                await session.send_resource_updated(uri)
                sent = True
            if not sent:
                logger.info("dropping a resources/subscribe subscriber whose connection is gone")
                self._subscribers.pop(key, None)

    async def watch(self) -> None:
        """Poll round.json and the observations mirror (where it is served); announce each change."""
        watched = {ROUND_URI: self.layout.round_json}
        if self.settings.variant.history_tools:
            watched[OBSERVATIONS_URI] = self.layout.mirror
        seen = {uri: _stamp(path) for uri, path in watched.items()}
        while True:
            await anyio.sleep(self.settings.poll_seconds)
            for uri, path in watched.items():
                stamp = _stamp(path)
                if stamp != seen[uri]:
                    seen[uri] = stamp
                    await self.announce(uri)


def _stamp(path: Path) -> tuple[int, int, int] | None:
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return None
    return info.st_size, info.st_mtime_ns, info.st_ino


def _connection_key(session: ServerSession) -> int:
    # A ServerSession is built per request; the connection behind it is what a subscription belongs to.
    return id(getattr(session, "_connection", session))


def session_key(ctx: Any) -> Hashable:
    """Which client session a tool call of the SDK `Context` comes from, for sharing the search workers
    fairly between sessions: the transport's session id (2025-11-25 streamable HTTP), else the
    connection (stdio, where one server process serves one client). A 2026-07-28 client over HTTP is
    stateless: each request is a connection of its own, so its searches wait in arrival order."""
    connection = getattr(ctx.request_context.session, "_connection", None)
    session_id = getattr(connection, "session_id", None)
    return ("session", session_id) if session_id else _connection_key(ctx.request_context.session)


@contextlib.asynccontextmanager
async def run_state(
    settings: ServerSettings, bus: InMemorySubscriptionBus, history: HistoryIndex
) -> AsyncIterator[RunState]:
    """The lifespan: build the state and run the watcher for as long as the server serves."""
    state = RunState(settings, bus, history)
    async with anyio.create_task_group() as tasks:
        tasks.start_soon(state.watch)
        try:
            yield state
        finally:
            await state.searches.aclose()
            tasks.cancel_scope.cancel()


def lifespan_state(ctx: Any) -> RunState:
    """The `RunState` of the request behind an SDK `Context`."""
    return ctx.request_context.lifespan_context
