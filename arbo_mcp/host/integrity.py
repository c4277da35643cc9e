"""The host's records, checked against what it signed and put back when something else changed them.

```
 host/journal.jsonl  (signed, one writer)     announces each line's SHA-256 before it is appended
        │ observation_prepared(round, head)
        ▼
 host/observations.jsonl  (hash-chained)      every line must be the one its round announced
        │ mirror_to
        ▼
 workspace/.arbo_history/observations.jsonl   the agent's read-only copy, byte for byte the log
```

- On resume, `check_log_against_journal` refuses a log holding a line the journal did not announce (or
  not that line), or missing lines the journal announced (all but the last: a crash may fall between
  the announcement and the append). It changes nothing and says what to restore.
- While the host runs it keeps its own copy of both files: before it appends a round's line it puts
  back whichever was changed under it (`journal.restore`, `log.restore`) and records the event
  (`JOURNAL_RESTORED`, `LOG_RESTORED`) in that round's line.
- The mirror is the agent's to read, not to trust: `restore_mirror` rewrites it when it is not the log
  byte for byte (an agent with a shell may have edited it), and says so. `mirror_is_stale_prefix` tells a
  mirror a crash left one line behind (its last append was not yet mirrored) from one an agent changed.
"""

from __future__ import annotations

from arbo_mcp.host import provenance
from arbo_mcp.host.journal import Journal
from arbo_mcp.workspace import HostEvent, ObservationLog, RunLayout
from arbo_mcp.workspace.errors import UntrustedFileError
from arbo_mcp.workspace.untrusted import read_file


def _restored(kind: str, what: str) -> HostEvent:
    message = f"The host's {what} was changed by another process; the host put its own copy back."
    return HostEvent(kind=kind, message=message)


JOURNAL_RESTORED = _restored("journal_restored", "journal")
LOG_RESTORED = _restored("log_restored", "observation log")


def check_log_against_journal(log: ObservationLog, journal: Journal) -> None:
    """Every line of `log` must be the one the host announced in its signed `journal` before appending
    it (the rule of `provenance`, which `arbo report` applies too), and the log's chain must hold;
    raises `UntrustedRecordError` naming the first line that is not, or the lines that went missing."""
    provenance.check_log_against_journal(log.path, log.line_hashes(), journal)
    log.verify()


def restore_mirror(log: ObservationLog, layout: RunLayout) -> HostEvent | None:
    """Rewrite the workspace mirror if it is not `log` byte for byte; the event to record if it had to."""
    if not log.restore_mirror(layout.mirror):
        return None
    return HostEvent(
        kind="mirror_restored",
        message="The workspace copy of the observations did not match the host's log and was restored.",
        file=str(layout.mirror.relative_to(layout.workspace)),
    )


def mirror_is_stale_prefix(log: ObservationLog, layout: RunLayout) -> bool:
    """Whether the workspace mirror is a whole-line prefix of the log, shorter than it: what a crash
    between an append and its mirroring leaves (read as hostile ground: a link, a FIFO, a file larger
    than the log are edits, never followed, waited on or read whole)."""
    if log.check_mirror(layout.mirror):
        return False
    whole = log.path.read_bytes() if log.path.exists() else b""
    try:
        copy = read_file(layout.workspace, layout.mirror.relative_to(layout.workspace), len(whole))
    except (FileNotFoundError, UntrustedFileError):
        return False
    return len(copy) < len(whole) and whole.startswith(copy) and (not copy or copy.endswith(b"\n"))
