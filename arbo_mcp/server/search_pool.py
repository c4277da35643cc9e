"""The server's search workers: `search_files` runs in a child process, killed at a wall-clock deadline.

A pattern is a program the agent writes, run by a backtracking engine over text the agent also wrote:
no check of the pattern alone can bound its time (`(a|a)+$` passes any lexical check and runs for ever
on a long line of `a`). So the scan runs in `search_worker.py`, a child interpreter with a memory limit; the
server waits for its answer off the event loop for at most `SEARCH_SECONDS`, and kills it past that.
The CPU it was burning stops at once, and no session waits on another's search.

Workers are reused (a search costs a round trip of a few hundred microseconds, not a ~50 ms start) and
at most `size` run at once. They are shared fairly between the server's sessions (`fair_slots.py`): a
session that floods the pool waits behind its own searches, and another session's search takes the
next free worker, within one search's deadline. A killed worker is replaced by the next search that
needs one. The pool belongs to the server's lifespan, which closes it.
"""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys
from collections.abc import Hashable
from pathlib import Path

import anyio
from anyio.abc import Process
from anyio.streams.buffered import BufferedByteReceiveStream

from arbo_mcp.server.fair_slots import FairSlots
from arbo_mcp.server.guard import GuardError
from arbo_mcp.server.search_worker import MAX_HIT_CHARS, MAX_HITS, Hit, Scan

SEARCH_SECONDS = 3.0
WORKERS = 2
_SCRIPT = Path(__file__).with_name("search_worker.py")
_MAX_LINE = 2 * MAX_HITS * (MAX_HIT_CHARS + 1024)  # the result line's most bytes, with room to spare


class _Worker:
    def __init__(self, process: Process):
        self.process = process
        self.replies = BufferedByteReceiveStream(process.stdout)

    async def ask(self, job: dict, reached: list[str]) -> dict:
        """The reply to `job`; `reached` holds the last file the worker named, should the wait be cut."""
        await self.process.stdin.send(json.dumps(job).encode() + b"\n")
        while True:
            message = json.loads(await self.replies.receive_until(b"\n", _MAX_LINE))
            if "file" not in message:
                return message
            reached[:] = [message["file"]]


class SearchWorkers:
    """At most `size` reusable scan processes, each doing one search at a time."""

    def __init__(self, size: int = WORKERS, seconds: float = SEARCH_SECONDS):
        self.seconds = seconds
        self.slots = FairSlots(size)
        self._idle: list[_Worker] = []

    async def search(
        self,
        root: Path,
        under: Path,
        pattern: re.Pattern[str],
        withheld: frozenset[str] = frozenset(),
        owner: Hashable = None,
    ) -> Scan:
        """Every line matching `pattern` below `under` (see `search_worker.search`; `withheld` names top-level
        entries it skips), or a refusal past the deadline. `owner` (the session) waits behind its own
        searches first."""
        job = {
            "root": str(root),
            "under": str(under),
            "pattern": pattern.pattern,
            "flags": pattern.flags,
            "withheld": sorted(withheld),
        }
        async with self.slots.slot(owner):
            worker = self._idle.pop() if self._idle else await self._start()
            reached: list[str] = []
            reply = None
            try:
                with anyio.move_on_after(self.seconds):
                    reply = await worker.ask(job, reached)
            except (anyio.EndOfStream, anyio.BrokenResourceError, anyio.DelimiterNotFound, ValueError):
                reply = {"error": "the worker stopped"}
            finally:
                if reply is not None and "result" in reply:
                    self._idle.append(worker)
                else:
                    await _kill(worker)  # past the deadline, or cancelled: its CPU stops now
        if reply is None:
            where = f"in {reached[0][:120]}" if reached else "while listing the files"
            raise GuardError(
                f"search_files stopped after {self.seconds:g} s {where}: the pattern {pattern.pattern[:60]!r} takes "
                "too long over this text (it backtracks, or there is too much text). Make it more specific: "
                "a literal word, an anchor, no nested or overlapping repeats such as '(a|a)+' or '(.*)*'; "
                "or narrow `under`."
            )
        if "result" not in reply:
            raise GuardError(
                "search_files could not finish (its worker ran out of memory or failed): make the pattern "
                "simpler or narrow `under`."
            )
        found = reply["result"]
        return Scan(
            hits=[Hit(path, line, text) for path, line, text in found["hits"]],
            scanned=found["scanned"],
            skipped=found["skipped"],
            capped=found["capped"],
        )

    async def aclose(self) -> None:
        """Stop every idle worker (the busy ones are stopped by their own searches)."""
        idle, self._idle = self._idle, []
        for worker in idle:
            await _kill(worker)

    async def _start(self) -> _Worker:
        process = await anyio.open_process(
            [sys.executable, "-I", "-S", str(_SCRIPT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        return _Worker(process)


async def _kill(worker: _Worker) -> None:
    with contextlib.suppress(ProcessLookupError):
        worker.process.kill()
    with anyio.CancelScope(shield=True):
        await worker.process.wait()
        await worker.process.aclose()
