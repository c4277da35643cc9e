"""The oracle's own child processes (learner, scorer): their environment and their event pipe.

A child is `python -m <module>` with one job (JSON) as the first line of its stdin, more lines after it
where its protocol has them, and one event (JSON) per line on its stdout, parsed with the child's event
type (oracle/messages.py); its stderr goes to a log file. Its CPU time is read when it is reaped
(`os.wait4`): its own and that of the descendants it reaped itself.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel, TypeAdapter, ValidationError

TRUSTED_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "PYTHONHASHSEED": "0",
}
_PROJECT_ROOT = str(Path(__file__).resolve().parent.parent)


def child_env() -> dict[str, str]:
    """This process's environment with one thread per numeric library and the project importable."""
    env = {**os.environ, **TRUSTED_ENV}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_PROJECT_ROOT, env.get("PYTHONPATH")) if p)
    return env


class MalformedEvent(Exception):
    """A child wrote a line that is not one of its events (oracle/messages.py): the two sides disagree."""


class Child:
    """A running oracle child: its first line written, its events read line by line, its stdin kept
    open for more lines when `keep_stdin` (a gated learner's answers, the scorer's artefacts)."""

    def __init__(self, module: str, first: BaseModel, events: TypeAdapter, log_path: Path, keep_stdin: bool):
        self.module, self._events = module, events
        with log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", module],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                env=child_env(),
                text=True,
            )
        self.status: int | None = None
        self.cpu_seconds = 0.0
        """User + system CPU of the child and of the descendants it reaped, once it is reaped."""
        self.send(first)
        if not keep_stdin:
            self.end_input()

    def send(self, message: BaseModel) -> None:
        """One line on the child's stdin; a child that is gone is found out by its status."""
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.proc.stdin.write(message.model_dump_json() + "\n")
            self.proc.stdin.flush()

    def end_input(self) -> None:
        with contextlib.suppress(BrokenPipeError):
            self.proc.stdin.close()

    def __iter__(self) -> Iterator[Any]:
        for line in self.proc.stdout:
            try:
                yield self._events.validate_json(line)
            except ValidationError as exc:
                raise MalformedEvent(f"{self.module} wrote a malformed event: {exc}") from None

    def kill(self) -> None:
        if self.status is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()

    def reap(self) -> int:
        """Wait for the child to end; its exit status (negative: the signal that ended it)."""
        if self.status is None:
            self.end_input()
            self.proc.stdout.close()
            _, status, usage = os.wait4(self.proc.pid, 0)
            self.status = self.proc.returncode = os.waitstatus_to_exitcode(status)
            self.cpu_seconds = usage.ru_utime + usage.ru_stime
        return self.status


def pin_tree(pid: int, cpu: int) -> None:
    """Move every thread of `pid` and of its descendants to `cpu` (a candidate that changes CPU)."""
    for process in (pid, *_descendants(pid)):
        for thread in _entries(f"/proc/{process}/task"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(thread), {cpu})


def _entries(folder: str) -> list[str]:
    try:
        return [e for e in os.listdir(folder) if e.isdigit()]
    except OSError:
        return []


def _descendants(root: int) -> list[int]:
    parents: dict[int, int] = {}
    for entry in _entries("/proc"):
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        parents[int(entry)] = int(stat[stat.rindex(")") + 2 :].split()[1])
    found, frontier = [], [root]
    while frontier:
        children = [pid for pid, parent in parents.items() if parent in frontier]
        found += children
        frontier = children
    return found


def run_child(
    module: str, job: BaseModel, events: TypeAdapter, log_path: Path, on_event: Callable[[Any], None]
) -> int:
    """Run `python -m module` on `job`, handing each event line, parsed as `events`, to `on_event`;
    returns its exit status."""
    child = Child(module, job, events, log_path, keep_stdin=False)
    try:
        for event in child:
            on_event(event)
    except BaseException:
        child.kill()
        raise
    finally:
        status = child.reap()
    return status


def tail(path: Path, lines: int = 30) -> str:
    """The last lines of a child's log, or nothing if it cannot be read."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
