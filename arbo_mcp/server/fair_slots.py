"""A fixed number of slots shared fairly between owners (the server's sessions): each waits behind its own.

First come, first served lets one session that sends many slow calls at once hold every slot and queue
every other session behind all of them (eight hostile searches of one session delayed another's plain
search by 11.6 s on two workers). Here a freed slot goes to the waiting owner that holds the fewest
slots, the one waiting longest among equals; an owner's own calls keep their order. So a session that
floods the pool waits for its own calls, and any other session's next call gets the next free slot:
no later than one call's deadline, whatever the flood.

Everything runs on one event loop (anyio), so no lock is needed; a waiter cancelled after it was
handed a slot hands it on.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import AsyncIterator, Hashable

import anyio

__all__ = ["FairSlots"]


class FairSlots:
    """At most `size` holders at once, handed out fairly between owners."""

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"a pool needs at least one slot, not {size}")
        self._free = size
        self._held: dict[Hashable, int] = {}
        self._waiting: dict[Hashable, deque[anyio.Event]] = {}
        self._order: list[Hashable] = []
        """Owners with a waiting call, longest waiting first."""

    def waiting(self, owner: Hashable) -> int:
        """How many calls of `owner` wait for a slot."""
        return len(self._waiting.get(owner, ()))

    def held(self, owner: Hashable) -> int:
        """How many slots `owner` holds."""
        return self._held.get(owner, 0)

    @contextlib.asynccontextmanager
    async def slot(self, owner: Hashable) -> AsyncIterator[None]:
        """Hold one slot for the block, waiting behind `owner`'s own earlier calls and fairly with others."""
        if self._free > 0 and not self._order:
            self._free -= 1
            self._take(owner)
        else:
            await self._wait(owner)  # `_release` counted the slot as held when it handed it over
        try:
            yield
        finally:
            self._give_back(owner)

    def _take(self, owner: Hashable) -> None:
        self._held[owner] = self._held.get(owner, 0) + 1

    def _give_back(self, owner: Hashable) -> None:
        self._held[owner] -= 1
        if not self._held[owner]:
            del self._held[owner]
        self._release()

    async def _wait(self, owner: Hashable) -> None:
        granted = anyio.Event()
        queue = self._waiting.setdefault(owner, deque())
        if not queue:
            self._order.append(owner)
        queue.append(granted)
        try:
            await granted.wait()
        except BaseException:
            if granted.is_set():
                self._give_back(owner)  # handed a slot while being cancelled: pass it on
            else:
                queue.remove(granted)
                if not queue:
                    del self._waiting[owner]
                    self._order.remove(owner)
            raise

    def _release(self) -> None:
        if not self._order:
            self._free += 1
            return
        owner = min(self._order, key=lambda o: self._held.get(o, 0))  # min keeps the first of equals
        queue = self._waiting[owner]
        granted = queue.popleft()
        self._order.remove(owner)
        if queue:
            self._order.append(owner)  # its next call waits behind the others' again
        else:
            del self._waiting[owner]
        self._take(owner)
        granted.set()
