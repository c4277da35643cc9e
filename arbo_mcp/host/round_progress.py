"""Training progress in round.json while a round evaluates, so an agent's `get_round` sees time pass.

The oracle calls `progress(file, done, total)` from the threads that wait on its candidates, once per
rollout or episode; `RoundProgress` keeps the latest numbers of each candidate and republishes the
evaluating round with them: atomically (`write_round`: temp file, fsync, rename, so the server reads
either the old file or the new one), and at most every `MIN_SECONDS`, so a fast learner cannot turn
round.json into a stream of writes (each one also notifies the server's subscribers). A write never
blocks the oracle's threads on one another beyond the lock around one small file. The host publishes
the next round over it when the evaluation is done; leaving the `with` block stops the writes first,
so a late call can never overwrite the round published after.

Under `--history none` nothing is published (`publish=False`): how far a candidate got tells whether it
failed, which that history keeps from the agent; the callback `also` still hears every call.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from arbo_mcp.workspace import CandidateProgress, RoundState, RunLayout, write_round

__all__ = ["MIN_SECONDS", "RoundProgress"]

MIN_SECONDS = 3.0
"""The fewest seconds between two progress writes of one round."""

Callback = Callable[[str, int, int], None]


class RoundProgress:
    """A progress callback for the oracle that publishes `evaluating` with each candidate's progress."""

    def __init__(
        self,
        layout: RunLayout,
        evaluating: RoundState,
        files: list[str],
        total: int,
        also: Callback | None = None,
        min_seconds: float = MIN_SECONDS,
        clock: Callable[[], float] = time.monotonic,
        publish: bool = True,
    ):
        self._layout, self._round, self._also = layout, evaluating, also
        self._min_seconds, self._clock = min_seconds, clock
        self._done = {file: CandidateProgress(file=file, done=0, total=max(1, total)) for file in files}
        self._lock = threading.Lock()
        self._last: float | None = None
        self._open = publish

    def __enter__(self) -> RoundProgress:
        return self

    def __exit__(self, *_: object) -> None:
        with self._lock:
            self._open = False

    def __call__(self, file: str, done: int, total: int) -> None:
        if self._also is not None:
            self._also(file, done, total)
        with self._lock:
            if not self._open or file not in self._done:
                return
            total = max(1, total)
            self._done[file] = CandidateProgress(file=file, done=max(0, min(done, total)), total=total)
            finished = all(p.done >= p.total for p in self._done.values())
            now = self._clock()
            if self._last is not None and now - self._last < self._min_seconds and not finished:
                return
            self._last = now
            write_round(self._layout, self._round.model_copy(update={"progress": list(self._done.values())}))
