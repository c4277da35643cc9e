"""The search worker: one `search_files` call, run as a child process the server kills at its deadline.

A regular expression is a program the agent writes, and a backtracking engine can take exponential time
on text the agent also wrote; no check of the pattern alone can tell. So the matching runs here, in a
fresh interpreter with limits on memory and CPU, and the server waits for it with a wall-clock deadline
and kills it past that: nothing the pattern does can hold the server, its event loop or another session.

Run as a script (`python -I -S search_worker.py`), it serves jobs one after the other (see `main`), so a search
costs a round trip, not a start; the server starts a fresh one after a kill. It imports the standard
library only, never the package.
"""

from __future__ import annotations

import json
import os
import re
import resource
import stat
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

MAX_SCAN_BYTES = 16 * 1024 * 1024
MAX_FILE_SCAN_BYTES = 2 * 1024 * 1024
MAX_HITS = 10_000
MAX_HIT_CHARS = 300
MEMORY_BYTES = 512 * 1024 * 1024
_SKIP_DIRS = frozenset({".git", "__pycache__"})


@dataclass(frozen=True)
class Hit:
    path: str
    line: int
    text: str


@dataclass(frozen=True)
class Scan:
    hits: list[Hit]
    scanned: int
    skipped: int
    capped: bool
    """The scan stopped at `MAX_SCAN_BYTES` or `MAX_HITS`."""


def search(
    root: Path,
    under: Path,
    pattern: re.Pattern[str],
    on_file=lambda relative: None,
    withheld: frozenset[str] = frozenset(),
) -> Scan:
    """Every line matching `pattern` in the text files below `under` (at most `MAX_HITS`).

    Symbolic links are not followed, `.git` and the top-level entries named in `withheld` (lower case:
    what the run's variant withholds) are skipped, files over `MAX_FILE_SCAN_BYTES`, not UTF-8 or with
    another hard link are left out (counted as skipped), and the scan stops after `MAX_SCAN_BYTES`.
    """
    hits: list[Hit] = []
    scanned = skipped = budget = 0
    for path in [under] if under.is_file() else _walk(under):
        if withheld and path.relative_to(root).parts[0].casefold() in withheld:
            continue
        try:
            info = path.lstat()
        except OSError:
            continue
        if not stat.S_ISREG(info.st_mode):
            continue
        if info.st_size > MAX_FILE_SCAN_BYTES or info.st_nlink > 1:
            skipped += 1
            continue
        if budget + info.st_size > MAX_SCAN_BYTES:
            return Scan(hits, scanned, skipped, True)
        budget += info.st_size
        relative = path.relative_to(root).as_posix()
        on_file(relative)
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            skipped += 1
            continue
        scanned += 1
        for number, line in enumerate(text.splitlines(), start=1):
            if pattern.search(line):
                if len(hits) == MAX_HITS:
                    return Scan(hits, scanned, skipped, True)
                hits.append(Hit(relative, number, line[:MAX_HIT_CHARS]))
    return Scan(hits, scanned, skipped, False)


def _walk(folder: Path) -> Iterator[Path]:
    for here, dirs, names in os.walk(folder, followlinks=False):
        dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and d.casefold() != ".git")
        for name in sorted(names):
            yield Path(here) / name


def main() -> None:
    """Serve jobs, one JSON line each on stdin, until stdin closes: for each, a line naming each file as
    it starts (`{"file": ...}`), then one result line (`{"result": ...}` or `{"error": ...}`)."""
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))
    out = sys.stdout

    def on_file(relative: str) -> None:
        out.write(json.dumps({"file": relative}) + "\n")
        out.flush()

    for line in sys.stdin:
        try:
            job = json.loads(line)
            pattern = re.compile(job["pattern"], job["flags"])
            withheld = frozenset(job.get("withheld", ()))
            scan = search(Path(job["root"]), Path(job["under"]), pattern, on_file, withheld)
            reply = {
                "result": {
                    "hits": [[h.path, h.line, h.text] for h in scan.hits],
                    "scanned": scan.scanned,
                    "skipped": scan.skipped,
                    "capped": scan.capped,
                }
            }
        except (MemoryError, RecursionError, OSError, ValueError, KeyError, re.error) as error:
            reply = {"error": f"{type(error).__name__}: {error}"[:300]}
        out.write(json.dumps(reply) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
