"""The host's authoritative observation log: append-only JSON lines, each hash-chained to the last.

Durability: an append writes the whole line (JSON has no raw newline, so one line is one record) with
a single O_APPEND write and fsyncs before it returns, so a returned append is on disk. A crash can
leave only the line being written torn, and a torn line is the bytes after the last newline: opening
the log truncates them (`repaired_bytes` says how many) and keeps every complete line. This keeps an
append O(1) however long the run; rewriting the whole file per round would not be. A failed write in
this process is truncated back at once, so a later append never follows a torn tail.

Integrity: line k's `prev_sha256` is the SHA-256 of line k-1's bytes (line 1 links to `GENESIS`), so
a changed or removed line breaks the link of the line after it. The last line has no successor: pass
the head that `append` returned (the host journals it) to `verify(expected_head=...)` to cover it.

One writer per log: the host. It keeps its own copy of the log's bytes: `intact()` tells whether the
file is still that copy, and `restore()` puts the copy back if anything else changed it. The workspace
mirror is a byte copy, read-only (0444), checked and restored by the host each round, since an agent
with a shell can still replace it. The mirror lies in ground the agent controls, so it is read and
written only through `untrusted`: a link, a FIFO or a hard link there is never followed or written
through, and a `.arbo_history` that is not a real folder is replaced by one.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

from pydantic import ValidationError

from arbo_mcp.shared.atomic import fsync_dir, write_atomic
from arbo_mcp.workspace.errors import ChainBrokenError, ObservationLogError, UntrustedFileError
from arbo_mcp.workspace.records import Observation
from arbo_mcp.workspace.untrusted import read_file, stat_file, write_file

GENESIS = "0" * 64
"""What line 1's `prev_sha256` links to."""

MIRROR_MODE = 0o444
_CHUNK = 1 << 16


def line_hash(line: bytes) -> str:
    """SHA-256 (hex) of one line's bytes, without its newline."""
    return hashlib.sha256(line).hexdigest()


class ObservationLog:
    """The hash-chained `host/observations.jsonl`; opening it repairs a torn last line."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.repaired_bytes = 0
        """Bytes of a torn last line that opening removed (0 if the file was whole)."""
        self._size = 0
        self._head = GENESIS
        self._rounds = 0
        self._data = bytearray()
        if self.path.exists():
            self._open_existing()

    @property
    def head(self) -> str:
        """Hash of the last line: what the next line will link to."""
        return self._head

    def __len__(self) -> int:
        return self._rounds

    def append(self, observation: Observation) -> str:
        """Write `observation` as the next line, durably; return that line's hash (the new head)."""
        if observation.round != self._rounds + 1:
            raise ObservationLogError(
                f"round {observation.round} cannot follow round {self._rounds}: "
                f"the log holds one line per round, in order, so the next is round {self._rounds + 1}"
            )
        line = self.line_for(observation)
        created = not self.path.exists()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size != self._size:
                raise ObservationLogError(
                    f"{self.path} changed size since it was opened: another process writes it; reopen the log"
                )
            try:
                _write_all(fd, line + b"\n")
                os.fsync(fd)
            except BaseException:
                os.ftruncate(fd, self._size)
                raise
        finally:
            os.close(fd)
        if created:
            fsync_dir(self.path.parent)
        self._size += len(line) + 1
        self._data += line + b"\n"
        self._head = line_hash(line)
        self._rounds += 1
        return self._head

    def line_for(self, observation: Observation) -> bytes:
        """The bytes `append(observation)` would write next, without the newline."""
        return observation.model_copy(update={"prev_sha256": self._head}).model_dump_json().encode()

    def read(self) -> list[Observation]:
        """Every observation, in round order."""
        return [_parse(number, line) for number, line in self._lines()]

    def verify(self, expected_head: str | None = None) -> str:
        """Check every link of the chain and the round order; return the head.

        Raises `ChainBrokenError` naming the first line that does not link, or if the last line's hash
        is not `expected_head` (when given).
        """
        _, previous = _checked(self.path, self._lines())
        if expected_head is not None and previous != expected_head:
            raise ChainBrokenError(
                f"{self.path} ends at {previous[:12]}... but the recorded head is {expected_head[:12]}...: "
                "the last line was changed, or lines were removed"
            )
        return previous

    def line_hashes(self) -> list[str]:
        """The SHA-256 of each line this log opened with or appended, in order."""
        return [line_hash(line) for line in bytes(self._data).splitlines()]

    def intact(self) -> bool:
        """True if the file is a regular file of its own holding exactly the bytes this log holds."""
        try:
            info = os.lstat(self.path)
        except FileNotFoundError:
            return not self._data
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1 or info.st_size != len(self._data):
            return False
        return self.path.read_bytes() == self._data

    def restore(self) -> bool:
        """Put this log's own bytes back if the file is not intact; True if it had to."""
        if self.intact():
            return False
        write_atomic(self.path, bytes(self._data), mode=0o644)
        return True

    def mirror_to(self, path: Path | str) -> None:
        """Write the read-only workspace copy (`workspace/.arbo_history/observations.jsonl`) atomically.

        `path` is `<workspace>/<folder>/<file>`: the workspace is trusted, the folder the host's own (a
        link or a file in its place is replaced by a real folder), and whatever is at the file replaced.
        """
        root, inside = _mirror_place(Path(path))
        root.mkdir(parents=True, exist_ok=True)
        write_file(root, inside, self._bytes(), mode=MIRROR_MODE, reclaim=True)

    def check_mirror(self, path: Path | str) -> bool:
        """True if the mirror is a read-only regular file, in a real folder, byte for byte this log."""
        root, inside = _mirror_place(Path(path))
        try:
            if stat.S_IMODE(stat_file(root, inside).st_mode) != MIRROR_MODE:
                return False
            return read_file(root, inside, len(self._data)) == self._data
        except (FileNotFoundError, UntrustedFileError):
            return False

    def restore_mirror(self, path: Path | str) -> bool:
        """Rewrite the mirror if it is not intact; True if it had to be restored (record the event)."""
        if self.check_mirror(path):
            return False
        self.mirror_to(path)
        return True

    def _open_existing(self) -> None:
        with open(self.path, "r+b") as f:
            size = f.seek(0, os.SEEK_END)
            last_newline = _rfind_newline(f, size)
            whole = last_newline + 1
            if whole < size:
                f.truncate(whole)
                f.flush()
                os.fsync(f.fileno())
                self.repaired_bytes = size - whole
            self._size = whole
            if whole == 0:
                return
            f.seek(0)
            self._data = bytearray(f.read(whole))
            start = _rfind_newline(f, last_newline) + 1
            line = bytes(self._data[start:last_newline])
        # The last line's round is its line number in a sound log; verify() checks that claim.
        self._rounds = _parse(None, line).round
        self._head = line_hash(line)

    def _lines(self) -> Iterator[tuple[int, bytes]]:
        # The log's own copy: what it opened with (torn tail removed) and appended since.
        yield from enumerate(bytes(self._data).splitlines(), start=1)

    def _bytes(self) -> bytes:
        return bytes(self._data)


def read_observations(path: Path | str) -> list[Observation]:
    """Every complete line of a log that its host may be appending to right now, chain checked.

    For readers beside the host (`arbo experiment status`, `arbo report`): unlike opening an
    `ObservationLog`, this never writes. A torn last line is the line being written, so it is left out
    and left alone; a broken link or an unparsable complete line raises `ChainBrokenError`.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    whole = data[: data.rfind(b"\n") + 1]
    observations, _ = _checked(path, enumerate(whole.splitlines(), start=1))
    return observations


def _checked(path: Path, lines: Iterable[tuple[int, bytes]]) -> tuple[list[Observation], str]:
    """The observations of numbered lines, each checked to link to the one before; and the head."""
    observations = []
    previous = GENESIS
    for number, line in lines:
        observation = _parse(number, line)
        if observation.prev_sha256 != previous:
            raise ChainBrokenError(
                f"{path} line {number} links to {observation.prev_sha256[:12]}... but line "
                f"{number - 1} hashes to {previous[:12]}...: line {number - 1} was changed, or lines "
                "were removed or reordered"
            )
        if observation.round != number:
            raise ChainBrokenError(f"{path} line {number} holds round {observation.round}")
        previous = line_hash(line)
        observations.append(observation)
    return observations, previous


def _parse(number: int | None, line: bytes) -> Observation:
    try:
        return Observation.model_validate_json(line)
    except ValidationError as exc:
        where = "the last line" if number is None else f"line {number}"
        raise ChainBrokenError(f"{where} of the observation log is not a valid observation: {exc}") from None


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _rfind_newline(f, before: int) -> int:
    """Offset of the last newline before offset `before`, or -1."""
    end = before
    while end > 0:
        start = max(0, end - _CHUNK)
        f.seek(start)
        found = f.read(end - start).rfind(b"\n")
        if found >= 0:
            return start + found
        end = start
    return -1


def _mirror_place(path: Path) -> tuple[Path, str]:
    # The trusted folder (the workspace) and the mirror's path inside it.
    return path.parent.parent, f"{path.parent.name}/{path.name}"
