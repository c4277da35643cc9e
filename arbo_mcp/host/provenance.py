"""Whether a run's observation log is its host's: the rule, and a reader for processes beside the host.

The rule is the one `arbo run --resume` applies before it trusts a log: the host journals (signed, with
the run's key) the SHA-256 of each observation line before it appends the line, so every line must
hash to the `observation_prepared` entry of its round, and the log may lack at most the last announced
line (a crash between the journal entry and the append). The key-less hash chain is checked too, but
only the journal makes a line the host's: anyone can append a line that chains.

`verified_observations` is that check for a reader beside the host (`arbo report`): it never writes
to the run (opening a `Journal` or an `ObservationLog` drops a torn last line from its file, so both
are opened on private copies), and it copies the log before the journal: the host journals a line
before it appends it, so every line of the copy has its entry in the later copy of the journal, even
while the host runs.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from arbo_mcp.host.errors import UntrustedRecordError
from arbo_mcp.host.journal import Journal, ObservationPrepared
from arbo_mcp.host.key import load_key
from arbo_mcp.workspace import ChainBrokenError, Observation, ObservationLog, RunLayout


def check_log_against_journal(log: Path, hashes: list[str], journal: Journal) -> None:
    """Raise `UntrustedRecordError` naming the first of the log's lines (their `hashes`, in order) that
    the signed journal did not announce, or if lines were removed."""
    announced = {e.round: e.head for e in journal.all(ObservationPrepared)}
    for number, digest in enumerate(hashes, start=1):
        if announced.get(number) == digest:
            continue
        what = (
            "is not the line the host wrote there (its SHA-256 differs from the one the signed journal recorded)"
            if number in announced
            else "was not written by this run's host (the signed journal announced no such line)"
        )
        good = f"lines 1-{number - 1} verify" if number > 1 else "no line verifies"
        raise UntrustedRecordError(
            f"{log} line {number} {what}. Nothing was changed and {good}: restore the file from a "
            f"backup, or remove line {number} and every later one, and resume again."
        )
    expected = max(announced, default=0)
    if len(hashes) < expected - 1:  # the last announced line may be missing: a crash before its append
        raise UntrustedRecordError(
            f"{log} holds {len(hashes)} lines but the signed journal recorded {expected}: lines "
            "were removed; restore the file from a backup and resume again."
        )


def verified_observations(layout: RunLayout) -> list[Observation]:
    """The run's observations, each checked against its signed journal; the run's files are only read.

    Raises `HostKeyError` (no key), `UntrustedRecordError` (the journal does not verify, or a line is
    not the host's) or `ChainBrokenError` (a line does not parse or link), each naming the run's file.
    """
    key = load_key(layout.key)
    log_bytes = _read(layout.observations)
    journal_bytes = _read(layout.journal)
    with tempfile.TemporaryDirectory(prefix="arbo-provenance-") as scratch:
        log_copy, journal_copy = Path(scratch) / "observations.jsonl", Path(scratch) / "journal.jsonl"
        log_copy.write_bytes(log_bytes)
        journal_copy.write_bytes(journal_bytes)
        names = {str(log_copy): str(layout.observations), str(journal_copy): str(layout.journal)}
        try:
            journal = Journal(journal_copy, key)
            log = ObservationLog(log_copy)
            check_log_against_journal(layout.observations, log.line_hashes(), journal)
            log.verify()
            return log.read()
        except (UntrustedRecordError, ChainBrokenError) as error:
            raise type(error)(_renamed(str(error), names)) from None


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return b""


def _renamed(message: str, names: dict[str, str]) -> str:
    # The checks name the private copies; the reader must see the run's own files.
    for copy, real in names.items():
        message = message.replace(copy, real)
    return message
