"""The host's journal: round state transitions, typed, signed and append-only, for an exact resume.

Entries, per round, in the order the host writes them (one model each below):

- `round_opened`: the mode, and the branch heads the round's commits are counted from;
- `host_event`: something to record in the next observation line (a restored mirror, a dropped file);
- `agent_started` / `agent_done`: the proposer's process group, and how its round's proposing ended;
- `session_ended`: under the schedule `none`, the agent session (launched once for many rounds) has
  ended, and the tokens it reported after its last round's `agent_done`;
- `commit_validated`: the round's commit (or none) and the candidate files the host will score;
- `evaluation_interrupted`: the executor lost its cluster mid-round (why); the round goes on when the
  cluster is back, or on `resume`;
- `evaluation_done`: every candidate's result, so a crash before the append retrains nothing;
- `observation_prepared`: the SHA-256 of the observation line the host is about to append. Written
  before the append, it is what makes the observation log the host's: on resume every line must hash
  to the latest prepared entry of its round, and a line no entry announced was not written by the host.

Each line is the entry's JSON with a `mac` field appended: HMAC-SHA256, under the run's key, of the
previous line's mac and this entry's bytes. So a line cannot be added, changed, removed or reordered
without the key: opening the journal checks every line and names the first that does not verify
(and changes nothing). One line is one O_APPEND write, fsynced; opening drops a torn last line (the
one entry a crash can leave half-written). The running host keeps its own copy of every line: if the
file is changed under it, the next append puts the host's copy back first and says so.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from arbo_mcp.host.errors import UntrustedRecordError
from arbo_mcp.host.key import ZERO_MAC, sign, verify
from arbo_mcp.shared.atomic import fsync_dir, write_atomic
from arbo_mcp.workspace import CandidateRecord, HostEvent, Mode, TokenUsage

_ENTRY = ConfigDict(frozen=True, extra="forbid", ser_json_inf_nan="strings")
_MAC = re.compile(rb',"mac":"([0-9a-f]{64})"\}$')


class _Entry(BaseModel):
    model_config = _ENTRY

    round: int = Field(ge=1, description="The round this entry belongs to.")


class RoundOpened(_Entry):
    """The round's mode is fixed and its commits will be counted from these branch heads."""

    event: Literal["round_opened"] = "round_opened"
    mode: Mode
    base_heads: dict[str, str]


class HostEventRecorded(_Entry):
    """Something the round's observation line will report."""

    event: Literal["host_event"] = "host_event"
    host_event: HostEvent


class AgentStarted(_Entry):
    """The proposer's process group (killed on resume if the host died while it ran)."""

    event: Literal["agent_started"] = "agent_started"
    pgid: int
    session: bool = False
    """The schedule `none`'s session, launched once for many rounds: it lives until a `session_ended`."""


class AgentDone(_Entry):
    """How the proposer ended; `resumed` when a commit from before a crash stood in for a new run."""

    event: Literal["agent_done"] = "agent_done"
    returncode: int | None
    timed_out: bool
    resumed: bool = False
    tokens: TokenUsage | None = None


class SessionEnded(_Entry):
    """The agent session started by the latest `agent_started` with `session` has ended (in this round)."""

    event: Literal["session_ended"] = "session_ended"
    pgid: int
    returncode: int | None
    """Its exit status; None if the host killed it (round timeout, end of the search, host stopping)."""
    tokens: TokenUsage | None = None
    """Tokens it reported after its last round's `agent_done` (its exit summary): counted in this round."""


class CommitValidated(_Entry):
    """The round's commit as the host checked it: what it will train, and what it dropped."""

    event: Literal["commit_validated"] = "commit_validated"
    commit: str | None
    branch: str | None = None
    parent: str | None = None
    files: list[str] = []
    events: list[HostEvent] = []


class EvaluationDone(_Entry):
    """Every candidate's result, in file order."""

    event: Literal["evaluation_done"] = "evaluation_done"
    results: list[CandidateRecord]


class EvaluationInterrupted(_Entry):
    """The executor lost its cluster mid-round; the round goes on when it is back, or on resume."""

    event: Literal["evaluation_interrupted"] = "evaluation_interrupted"
    reason: str


class ObservationPrepared(_Entry):
    """The hash of the observation line about to be appended for the round."""

    event: Literal["observation_prepared"] = "observation_prepared"
    head: str = Field(pattern=r"^[0-9a-f]{64}$")


JournalEntry = Annotated[
    RoundOpened
    | HostEventRecorded
    | AgentStarted
    | AgentDone
    | SessionEnded
    | CommitValidated
    | EvaluationInterrupted
    | EvaluationDone
    | ObservationPrepared,
    Field(discriminator="event"),
]
_ADAPTER: TypeAdapter[JournalEntry] = TypeAdapter(JournalEntry)
E = TypeVar("E", bound=_Entry)


class Journal:
    """`host/journal.jsonl`, signed with the run's key. One writer: the host."""

    def __init__(self, path: Path | str, key: bytes):
        self.path = Path(path)
        self._key = key
        self.entries: list[JournalEntry] = []
        self.repaired_bytes = 0
        """Bytes of a torn last line that opening removed."""
        self._data = bytearray()
        self._mac = ZERO_MAC
        self.restored = False
        """Whether the last `append` found the file changed and put the host's copy back."""
        if self.path.exists():
            self._load()

    def append(self, entry: E) -> E:
        """Write one entry durably and return it.

        If the file is not the host's copy (someone changed it), the copy is put back first and
        `restored` is True until the next append.
        """
        body = entry.model_dump_json().encode()
        mac = sign(self._key, self._mac.encode(), body)
        line = body[:-1] + b',"mac":"' + mac.encode() + b'"}\n'
        self.restored = self.restore()
        created = not self.path.exists()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        if created:
            fsync_dir(self.path.parent)
        self._data += line
        self._mac = mac
        self.entries.append(entry)
        return entry

    def for_round(self, round: int) -> list[JournalEntry]:
        return [entry for entry in self.entries if entry.round == round]

    def last(self, kind: type[E], round: int) -> E | None:
        """The latest entry of type `kind` for `round`, or None."""
        found = [entry for entry in self.for_round(round) if isinstance(entry, kind)]
        return found[-1] if found else None

    def all(self, kind: type[E]) -> list[E]:
        """Every entry of type `kind`, in order."""
        return [entry for entry in self.entries if isinstance(entry, kind)]

    def restore(self) -> bool:
        """Put the host's copy back if the file is not exactly it; True if it had to."""
        try:
            info = os.lstat(self.path)
        except FileNotFoundError:
            if not self._data:
                return False
        else:
            if (
                info.st_size == len(self._data)
                and info.st_nlink == 1
                and self.path.read_bytes() == self._data
            ):
                return False
        write_atomic(self.path, bytes(self._data), mode=0o600)
        return True

    def _load(self) -> None:
        data = self.path.read_bytes()
        whole = data.rfind(b"\n") + 1
        if whole < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(whole)
                os.fsync(f.fileno())
            self.repaired_bytes = len(data) - whole
        mac = ZERO_MAC
        for number, line in enumerate(data[:whole].splitlines(), start=1):
            entry, mac = self._check(number, line, mac)
            self.entries.append(entry)
        self._data = bytearray(data[:whole])
        self._mac = mac

    def _check(self, number: int, line: bytes, previous: str) -> tuple[JournalEntry, str]:
        where = f"{self.path} line {number}"
        keep = "Nothing was changed" + (f"; lines 1-{number - 1} verify." if number > 1 else ".")
        fix = "Restore the file from a backup, or remove that line and resume again."
        found = _MAC.search(line)
        if found is None:
            raise UntrustedRecordError(
                f"{where} carries no host signature: it was not written by this run's host. {keep} {fix}"
            )
        body = line[: found.start()] + b"}"
        mac = found[1].decode()
        if not verify(self._key, mac, previous.encode(), body):
            raise UntrustedRecordError(
                f"{where} does not verify under the run's key: something other than this run's host wrote, "
                f"changed or moved it. {keep} {fix}"
            )
        try:
            return _ADAPTER.validate_json(body), mac
        except ValidationError as error:
            raise UntrustedRecordError(f"{where} is signed but is not a journal entry: {error}") from None
