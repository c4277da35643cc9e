"""Workspace files for the agent: line ranges, listings, candidate checks, atomic writes, diffs.

Every function takes paths the guard has already resolved; what it refuses itself (a folder where a file
was asked for, binary data, a broken candidate) it refuses with `GuardError`, so the server reports it the
same way as the guard's own refusals.

Each one's cost is bounded whatever the workspace holds (an agent with a shell can put anything there):
reads take files up to `MAX_READ_FILE_BYTES` in pieces, so a line of any length costs no more memory
than a piece; a search runs in a worker process killed at its deadline (`search_pool.py`); git runs with a time limit and its output is read up to a cap. The server runs these off its event
loop, so their cost falls on the caller alone.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import selectors
import signal
import stat
import subprocess
import tempfile
import time
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

from arbo_mcp.server.guard import GuardError
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace.reward_contract import ContractViolation, check_source

MAX_READ_LINES = 2000
MAX_READ_BYTES = 256 * 1024
MAX_DIFF_BYTES = 200 * 1024
MAX_READ_FILE_BYTES = 64 * 1024 * 1024
MAX_LIST_ENTRIES = 20_000
GIT_SECONDS = 5.0
_PIECE_CHARS = 64 * 1024


@dataclass(frozen=True)
class Slice:
    start: int
    end: int
    total: int
    text: str
    truncated: bool
    line_cut: bool = False
    """The last line returned is longer than the read limit and is cut at it."""


def read_lines(path: Path, start: int, end: int | None) -> Slice:
    """Lines `start`..`end` (1-based, inclusive) of a text file, capped in lines and bytes.

    The file is streamed in pieces, so a long file (the observations mirror) costs one pass, and a long
    line no more memory than the cap. A first line longer than the cap is returned cut at it.
    """
    if path.is_dir():
        raise GuardError("read_file reads files; this is a folder: list it with list_files(under=...).")
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise GuardError(
            "read_file reads files that exist; this path does not: see what there is with list_files."
        ) from None
    if size > MAX_READ_FILE_BYTES:
        raise GuardError(
            f"read_file reads text files up to {MAX_READ_FILE_BYTES // 2**20} MB; this one is "
            f"{size / 2**20:,.0f} MB, which no tool of this server serves: leave it out of your reading."
        )
    picked: list[str] = []
    line: list[str] | None = []  # the line being read, while it is wanted and fits
    used, number, ended = 0, 1, True
    full = cut = False
    try:
        with open(path, encoding="utf-8", newline="") as f:
            for piece, ends in _pieces(f):
                ended = ends
                wanted = number >= start and (end is None or number <= end) and not full
                if wanted and line is not None:
                    size = len(piece.encode("utf-8"))
                    if used + size <= MAX_READ_BYTES:
                        line.append(piece)
                        used += size
                    else:
                        if not picked:  # the first line asked for: as much of it as fits
                            line.append(
                                piece.encode("utf-8")[: MAX_READ_BYTES - used].decode("utf-8", "ignore")
                            )
                            picked.append("".join(line))
                            cut = True
                        full, line = True, None
                if ends:
                    if wanted and line is not None:
                        if len(picked) < MAX_READ_LINES:
                            picked.append("".join(line))
                        else:
                            full = True
                    line, number = [], number + 1
    except UnicodeDecodeError:
        raise GuardError("read_file reads UTF-8 text files; this file is binary.") from None
    total = number - 1 if ended else number
    last = start - 1 + len(picked)
    stop = total if end is None else min(end, total)
    return Slice(start, last, total, "".join(picked), last < stop or cut, cut)


def _pieces(f) -> Iterator[tuple[str, bool]]:
    """(piece, whether it ends a line) over the text file `f`: every line in pieces of at most
    `_PIECE_CHARS` characters, line endings as Python reads them with newline="" (kept, not translated)."""
    piece = f.readline(_PIECE_CHARS)
    while piece:
        following = f.readline(_PIECE_CHARS)
        if piece.endswith("\r") and following.startswith("\n"):  # a piece boundary split a "\r\n"
            piece, following = piece + "\n", following[1:] or f.readline(_PIECE_CHARS)
        yield piece, piece.endswith(("\n", "\r"))
        piece = following


def check_candidate(code: str, state_fields: Collection[str] | None = None) -> None:
    """Refuse code that breaks the reward contract (`arbo_mcp.workspace.reward_contract`), reading a
    state field outside `state_fields` included where the task's fields are known.

    Only `ast` looks at it; nothing is imported or run.
    """
    try:
        check_source(code, filename="candidate.py", state_fields=state_fields)
    except SyntaxError as error:
        where = f"line {error.lineno}: " if error.lineno else ""
        raise GuardError(
            f"Candidate code must be valid Python; {where}{error.msg}. Fix it and write it again."
        ) from None
    except ContractViolation as error:
        raise GuardError(f"{error} Then write it again.") from None


def write_file(target: Path, text: str) -> bool:
    """Write `text` to `target` atomically (temp file, then `os.replace`); True if it replaced a file."""
    target.parent.mkdir(exist_ok=True)
    existed = target.exists()
    write_atomic(target, text.encode("utf-8"), mode=0o644)
    return existed


_GIT_ENV = {"GIT_CONFIG_GLOBAL": os.devnull, "GIT_CONFIG_NOSYSTEM": "1", "GIT_TERMINAL_PROMPT": "0"}
_GIT_OPTIONS = ["-c", "core.hooksPath=/dev/null", "-c", "core.fsmonitor=false", "-c", "core.quotePath=false"]


def git_diff(
    workspace: Path,
    base: str,
    head: str | None,
    path: str | None,
    seconds: float = GIT_SECONDS,
    exclude: tuple[str, ...] = (),
) -> tuple[str, list[str], bool]:
    """`git diff base [head] [-- path]`: (text, changed paths, truncated). No external diff or textconv.

    Without `head` the working tree is compared, new files included: git runs on a private index made
    from HEAD plus an intent-to-add entry for every untracked, not ignored file (no object is written and
    the workspace's own index is never touched). `exclude` names top-level folders left out. Every git
    call shares `seconds` and its output is read up to a cap, so huge or many files cost a bounded time
    and memory; past the deadline the diff is refused with what to do instead.
    """
    revs = [base] if head is None else [base, head]
    pathspec = ["--", path or ".", *(f":(exclude,top){name}" for name in exclude)]
    common = ["git", *_GIT_OPTIONS, "diff", "--no-color", "--no-ext-diff", "--no-textconv", *revs]
    deadline = time.monotonic() + seconds
    too_long = GuardError(
        f"diff stopped after {seconds:g} s: these versions differ in files too large or too many to "
        "compare in time. Narrow it with `path` to one candidate file, or compare two commits."
    )
    with tempfile.TemporaryDirectory(prefix="arbo-diff-") as scratch:
        env = {**os.environ, **_GIT_ENV}
        if head is None:
            env["GIT_INDEX_FILE"] = str(Path(scratch) / "index")
            for step in (["read-tree", "HEAD"], ["add", "--intent-to-add", "--all", *pathspec]):
                done = _run_capped(["git", *_GIT_OPTIONS, *step], workspace, env, MAX_DIFF_BYTES, deadline)
                if done.timed_out:
                    raise too_long
                if done.code not in (0, None):
                    raise GuardError(
                        f"diff could not list the working tree: {done.err.decode('utf-8', 'replace').strip()[:200]}"
                    )
        names = _run_capped([*common, "--name-only", *pathspec], workspace, env, MAX_DIFF_BYTES, deadline)
        if names.timed_out:
            raise too_long
        if names.code not in (0, None):
            raise GuardError(
                "diff compares 'HEAD', commits (full or abbreviated hashes) or branches that exist; "
                f"git says: {names.err.decode('utf-8', 'replace').strip()[:200]}"
            )
        body = _run_capped([*common, *pathspec], workspace, env, MAX_DIFF_BYTES, deadline)
    if body.timed_out:
        raise too_long
    if body.code not in (0, None):
        raise GuardError(f"git diff failed: {body.err.decode('utf-8', 'replace').strip()[:200]}")
    changed = names.out.decode("utf-8", "replace").splitlines()
    if names.capped:
        changed = changed[:-1]  # the last name may be cut
    text = body.out[:MAX_DIFF_BYTES].decode("utf-8", errors="replace")
    return text, changed, body.capped or names.capped


@dataclass(frozen=True)
class Listing:
    files: list[tuple[str, int]]
    """(workspace path, bytes) of every regular file that matched, sorted by path."""
    links: int
    """Symbolic links left out."""
    capped: bool
    """The walk stopped after `MAX_LIST_ENTRIES` entries."""


_UNLISTED_DIRS = frozenset({".git", "__pycache__"})


def list_workspace(
    root: Path, under: Path, pattern: str | None, withheld: frozenset[str] = frozenset()
) -> Listing:
    """The regular files below `under` (a folder or one file the guard resolved inside `root`) whose path
    matches the glob `pattern`: against the workspace path when it holds a `/`, else against the file
    name. `.git` at any depth, a top-level `host` and the top-level folders in `withheld` (lower case)
    are left out; so are symbolic links, which are never followed (counted in `links`)."""
    found: list[tuple[str, int]] = []
    links = seen = 0

    def keep(path: Path, info: os.stat_result) -> None:
        relative = path.relative_to(root).as_posix()
        subject = relative if pattern is not None and "/" in pattern else path.name
        if pattern is None or fnmatch.fnmatchcase(subject, pattern):
            found.append((relative, info.st_size))

    if under.is_file():
        keep(under, under.lstat())
        return Listing(found, 0, False)
    for here, dirs, names in os.walk(under, followlinks=False):
        top = Path(here) == root
        kept = []
        for name in sorted(dirs):
            folded = name.casefold()
            if (
                folded in _UNLISTED_DIRS
                or folded == ".git"
                or (top and (folded == "host" or folded in withheld))
            ):
                continue
            if (Path(here) / name).is_symlink():
                links += 1
                continue
            kept.append(name)
        dirs[:] = kept
        for name in sorted(names):
            seen += 1
            if seen > MAX_LIST_ENTRIES:
                return Listing(sorted(found), links, True)
            path = Path(here) / name
            try:
                info = path.lstat()
            except OSError:
                continue
            if stat.S_ISLNK(info.st_mode):
                links += 1
            elif stat.S_ISREG(info.st_mode):
                keep(path, info)
    return Listing(sorted(found), links, False)


@dataclass(frozen=True)
class _Output:
    out: bytes
    err: bytes
    code: int | None
    capped: bool
    """More than the cap was written; the process was stopped there."""
    timed_out: bool


def _run_capped(argv: list[str], cwd: Path, env: dict[str, str], cap: int, deadline: float) -> _Output:
    """Run `argv`, keeping at most `cap` + 1 bytes of its output; kill its group at `deadline`."""
    out, err = bytearray(), bytearray()
    capped = timed_out = False
    with subprocess.Popen(
        argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True,
    ) as proc, selectors.DefaultSelector() as selector:  # fmt: skip
        selector.register(proc.stdout, selectors.EVENT_READ, out)
        selector.register(proc.stderr, selectors.EVENT_READ, err)
        while selector.get_map() and not capped:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            for key, _ in selector.select(left):
                chunk = os.read(key.fd, 1 << 16)
                if not chunk:
                    selector.unregister(key.fileobj)
                    continue
                buffer = key.data
                buffer += chunk[: cap + 1 - len(buffer)]
                capped = capped or len(out) > cap
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        code = proc.wait()
    return _Output(bytes(out), bytes(err), None if capped or timed_out else code, capped, timed_out)
