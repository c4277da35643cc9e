"""The guard: every path, branch name, id and size an agent supplies passes here before the server acts.

Each check returns the value in the form the server should use, or raises `GuardError`, whose message
is one sentence saying what is allowed; the server re-raises it as a `ToolError` for the agent.

Decisions worth knowing:

- Paths are POSIX paths relative to the workspace root. `.` components and repeated `/` are dropped;
  `..` is refused outright, even where it would stay inside, so a path means what it says. Backslashes
  are refused rather than translated, so `..\\` cannot mean anything.
- Reads follow symbolic links and are judged by where they land (`os.path.realpath`): inside the
  workspace is fine, outside is refused, and so is a loop. A file with more than one hard link is
  refused too, as writes refuse it: a hard link is the one way to make a file outside the workspace
  look like one inside (the sandbox keeps agents from making one to a host file; this holds without it).
- `.git` (at any depth, in any case) is never served as files: history goes through the git tools.
- A listing (`list_files`) never passes through a symbolic link, neither to reach the folder it lists
  nor inside it (links are left out and counted): it shows the workspace's own files only.
- A top-level `host` is refused too, although the run layout never puts one inside the workspace: it
  is the trusted side's folder, and refusing the name keeps it unreachable should the server ever be
  pointed at the run directory instead of its workspace.
- A run whose history variant withholds a folder (`.arbo_history/` under the retrieval histories) has
  it refused by name, before and after links are followed, like `.git`.
- Under the schedule `none` branches may have any plain git name (`check_any_branch`): letters,
  digits, `.`, `_`, `-` and `/` between components, none of git's special spellings.
- Writes go only to plain file names directly inside this round's candidate folder and to the
  top-level `analysis.md`, never through a symbolic link or into a hard-linked file. The check cannot
  stop an agent with a shell from swapping in a link afterwards, so the writer replaces files
  atomically (`os.replace` of a temporary file), which never writes through a link at the target.
- The regex check is a lexical heuristic, not a proof: it refuses a repeated group that contains a
  quantifier (`(a+)+`, `(\\w+\\s?){2,}`), backreferences, conditionals and verbose mode. Overlapping
  alternatives such as `(a|a)+` pass; what stops them is the search's deadline: it runs in a worker
  process the server kills after a few seconds (`files.search`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

__all__ = [
    "ANALYSIS_FILE",
    "GuardError",
    "candidate_filename",
    "check_analysis_size",
    "check_any_branch",
    "check_branch",
    "check_code_size",
    "check_cursor",
    "check_glob",
    "check_limit",
    "check_line_range",
    "check_max_points",
    "check_regex",
    "check_revision",
    "check_round_id",
    "explore_branch",
    "make_cursor",
    "resolve_list_root",
    "resolve_read_path",
    "resolve_write_path",
]

ANALYSIS_FILE = "analysis.md"
MAX_PATH_CHARS = 1024
MAX_NAME_BYTES = 255
CODE_LIMIT_BYTES = 64 * 1024
ANALYSIS_LIMIT_BYTES = 32 * 1024
MAX_POINTS = 10_000
MAX_REGEX_CHARS = 200
MAX_GLOB_CHARS = 200

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_WRITE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
_PROBE_NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,39}")
_RESERVED_PROBES = frozenset({"main", "master", "head"})
_CURSOR = re.compile(r"0|[1-9][0-9]{0,17}")
_COMMIT = re.compile(r"[0-9a-f]{4,40}")
_ANY_BRANCH = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*")
MAX_BRANCH_CHARS = 100
_BRACES = re.compile(r"\{(\d*)(,?)(\d*)\}")
_FLAGS = re.compile(r"\(\?[aiLmsux]*(?:-[imsx]*)?[:)]")

_PROBE_RULE = (
    "Explore branches are 'explore/<name>' (or just <name>), where <name> is 1 to 40 lowercase letters, "
    "digits, '_' or '-' starting with a letter or digit, such as 'explore/sparse-distance'"
)


class GuardError(ValueError):
    """An agent-supplied value was refused; the message says what is allowed."""


def _show(value: object) -> str:
    """`value` quoted for a message, cut short so a huge input cannot bloat the refusal."""
    if not isinstance(value, str):
        return repr(value)[:60]
    return repr(value if len(value) <= 60 else value[:60] + "...")


def _whole(value: object, low: int, high: int | None) -> bool:
    if isinstance(value, bool) or not isinstance(value, int):
        return False
    return low <= value and (high is None or value <= high)


# Paths


def _parts(path: str) -> list[str]:
    """The components of a workspace-relative path, refusing every lexical trick."""
    if not isinstance(path, str) or not path:
        raise GuardError("Give a path relative to the workspace root, such as 'iteration_001/reward1.py'.")
    if _CONTROL.search(path):
        raise GuardError("Paths hold printable characters only, never NUL or another control character.")
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        raise GuardError("Paths are valid Unicode text; this one holds an unpaired surrogate.") from None
    if len(path) > MAX_PATH_CHARS:
        raise GuardError(f"Paths are at most {MAX_PATH_CHARS} characters; this one has {len(path)}.")
    if "\\" in path:
        raise GuardError(f"Separate path components with '/', never '\\': {_show(path)}.")
    if path.startswith("/"):
        raise GuardError(f"Give a path relative to the workspace root, not the absolute {_show(path)}.")
    parts = [part for part in path.split("/") if part not in ("", ".")]
    for part in parts:
        if part == "..":
            raise GuardError("Paths stay inside the workspace: name files from its root, without '..'.")
        if part.startswith("-"):
            raise GuardError(f"Path components start with a character other than '-', unlike {_show(part)}.")
        if len(part.encode("utf-8")) > MAX_NAME_BYTES:
            raise GuardError(f"Path components are at most {MAX_NAME_BYTES} bytes, unlike {_show(part)}.")
    return parts


def _refuse_private(parts: list[str], path: str) -> None:
    if any(part.casefold() == ".git" for part in parts):
        raise GuardError(
            f"Git's own data (.git) is not served as files, so {_show(path)} is refused; "
            "read history with get_lineage and diff."
        )
    if parts and parts[0].casefold() == "host":
        raise GuardError(
            "'host/' belongs to the trusted side and is never served; "
            "the observations are readable at '.arbo_history/observations.jsonl'."
        )


def _refuse_withheld(parts: list[str], withheld: Mapping[str, str]) -> None:
    if parts and parts[0].casefold() in withheld:
        raise GuardError(withheld[parts[0].casefold()])


def _first_symlink(root: Path, parts: list[str]) -> str | None:
    here = root
    for part in parts:
        here = here / part
        if here.is_symlink():
            return here.relative_to(root).as_posix()
    return None


def resolve_read_path(workspace: Path, path: str, withheld: Mapping[str, str] | None = None) -> Path:
    """The real location of the workspace-relative `path`, for reading.

    Symbolic links are followed and the result must lie inside the workspace, outside `.git` and the
    top-level `host`, and outside the top-level folders `withheld` names (lower case, each with its
    refusal). `.` names the workspace root. Existence is not checked: the caller reports a missing file.
    """
    withheld = withheld or {}
    parts = _parts(path)
    _refuse_private(parts, path)
    _refuse_withheld(parts, withheld)
    root = Path(os.path.realpath(workspace))
    real = Path(os.path.realpath(root.joinpath(*parts)))
    if not real.is_relative_to(root):
        raise GuardError(
            f"Paths resolve inside the workspace, but {_show(path)} passes through a symbolic link "
            "that leads outside it."
        )
    inside = list(real.relative_to(root).parts)
    _refuse_private(inside, path)
    _refuse_withheld(inside, withheld)
    if _first_symlink(root, inside) is not None:
        raise GuardError(f"Name a file or folder in the workspace; {_show(path)} is a symbolic link loop.")
    try:
        info = os.stat(real)
    except OSError:
        return real
    if not os.path.isdir(real) and info.st_nlink > 1:
        raise GuardError(
            f"Reads serve files of the workspace's own; {_show(path)} has another hard link, which may lead "
            "anywhere, so it is refused: read a file written with write_candidate or by git."
        )
    return real


def resolve_list_root(workspace: Path, path: str, withheld: Mapping[str, str] | None = None) -> Path:
    """The folder (or file) `list_files` lists: as `resolve_read_path` judges it, and reached through no
    symbolic link at all, since a listing that followed one would show what lies elsewhere."""
    target = resolve_read_path(workspace, path, withheld)
    root = Path(os.path.realpath(workspace))
    link = _first_symlink(root, _parts(path))
    if link is not None:
        raise GuardError(
            f"list_files lists the workspace's own folders, never through a symbolic link such as "
            f"{_show(link)}: give the folder it points to, if it lies in the workspace."
        )
    if not target.exists():
        raise GuardError(f"list_files lists a folder or file that exists; {_show(path)} does not.")
    return target


def check_glob(pattern: str | None) -> str | None:
    """A `list_files` pattern: a shell glob of 1 to 200 printable characters (`*`, `?`, `[...]`), or None."""
    if pattern is None:
        return None
    if not isinstance(pattern, str) or not 1 <= len(pattern) <= MAX_GLOB_CHARS or _CONTROL.search(pattern):
        raise GuardError(
            f"Patterns are shell globs of 1 to {MAX_GLOB_CHARS} printable characters, such as '*.py' or "
            f"'iteration_*/reward*.py'; got {_show(pattern)}."
        )
    return pattern


def resolve_write_path(workspace: Path, candidate_dir: str, path: str) -> Path:
    """Where to write the workspace-relative `path`: a file directly in `candidate_dir`, or `analysis.md`.

    `candidate_dir` is this round's folder from `round.json` (such as `iteration_003`). Nothing on the
    way may be a symbolic link, and an existing target must be a regular file with no other hard link.
    """
    try:
        folder = _parts(candidate_dir)
    except GuardError:
        folder = []
    if len(folder) != 1 or not _WRITE_NAME.fullmatch(folder[0]) or folder[0].casefold() == "host":
        raise GuardError(
            "A round's candidate folder is one plain folder name such as 'iteration_001', "
            f"not {_show(candidate_dir)}."
        )
    name = folder[0]
    allowed = (
        f"Writes go only to files directly inside this round's candidate folder '{name}/' "
        f"(such as '{name}/reward1.py') and to the top-level '{ANALYSIS_FILE}'"
    )
    try:
        parts = _parts(path)
    except GuardError as refusal:
        raise GuardError(f"{refusal} {allowed}.") from None
    in_folder = len(parts) == 2 and parts[0] == name and _WRITE_NAME.fullmatch(parts[1]) is not None
    if parts != [ANALYSIS_FILE] and not in_folder:
        raise GuardError(f"{allowed}; {_show(path)} is neither.")
    root = Path(os.path.realpath(workspace))
    link = _first_symlink(root, parts)
    if link is not None:
        raise GuardError(f"{allowed}, and never through a symbolic link such as {_show(link)}.")
    target = root.joinpath(*parts)
    if in_folder and target.parent.exists() and not target.parent.is_dir():
        raise GuardError(f"{allowed}; '{name}' exists but is not a folder.")
    if target.exists():
        if not target.is_file():
            raise GuardError(f"{allowed}, as regular files; {_show(path)} is not one.")
        if os.stat(target).st_nlink > 1:
            raise GuardError(f"{allowed}, as files of their own; {_show(path)} has another hard link.")
    return target


def candidate_filename(index: int, n_max: int) -> str:
    """`reward<index>.py`, for a candidate index from 1 to `n_max`."""
    if not _whole(index, 1, n_max):
        raise GuardError(f"Candidate indices are whole numbers from 1 to N_max={n_max}; got {_show(index)}.")
    return f"reward{index}.py"


# Sizes


def _check_text(text: str | bytes, limit_bytes: int, what: str) -> str:
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise GuardError(f"{what} is UTF-8 text; these bytes are not valid UTF-8.") from None
    if not isinstance(text, str):
        raise GuardError(f"{what} is UTF-8 text, not {type(text).__name__}.")
    try:
        size = len(text.encode("utf-8"))
    except UnicodeEncodeError:
        raise GuardError(f"{what} is valid Unicode text; this holds an unpaired surrogate.") from None
    if "\x00" in text:
        raise GuardError(f"{what} is text without NUL bytes; this holds one.")
    if size > limit_bytes:
        raise GuardError(f"{what} is at most {limit_bytes:,} bytes of UTF-8; this is {size:,} bytes.")
    return text


def check_code_size(text: str | bytes, limit_bytes: int = CODE_LIMIT_BYTES) -> str:
    """The candidate code as text: non-blank UTF-8 without NUL bytes, at most `limit_bytes` encoded."""
    code = _check_text(text, limit_bytes, "Candidate code")
    if not code.strip():
        raise GuardError("Candidate code is a Python file defining the reward function; this one is blank.")
    return code


def check_analysis_size(text: str | bytes, limit_bytes: int = ANALYSIS_LIMIT_BYTES) -> str:
    """The analysis as text: UTF-8 without NUL bytes, at most `limit_bytes` encoded."""
    return _check_text(text, limit_bytes, "The analysis")


# Branches


def explore_branch(name: str) -> str:
    """The full branch `explore/<name>`, given `<name>` or `explore/<name>`."""
    if not isinstance(name, str):
        raise GuardError(f"{_PROBE_RULE}; got {_show(name)}.")
    probe = name.removeprefix("explore/")
    if probe in _RESERVED_PROBES:
        raise GuardError(f"{_PROBE_RULE}; {probe!r} is reserved (switch to the incumbent line as 'main').")
    if not _PROBE_NAME.fullmatch(probe):
        raise GuardError(f"{_PROBE_RULE}; got {_show(name)}.")
    return f"explore/{probe}"


def check_branch(name: str) -> str:
    """`main`, or the full name of a valid explore branch (given with or without `explore/`)."""
    if name == "main":
        return name
    try:
        return explore_branch(name)
    except GuardError:
        raise GuardError(
            "Branches are 'main' or 'explore/<name>' (<name>: 1 to 40 of a-z, 0-9, '_', '-'); "
            f"got {_show(name)}."
        ) from None


def check_any_branch(name: str) -> str:
    """Any plain branch name, for the schedule `none` (no branch discipline): `main`, `explore/x`,
    `try-2`, `alice/fix.v2`. Refused: git's special spellings (`..`, `@{`, `.lock`, a leading `-` or
    `.`), `HEAD`, names under `refs/`, and more than 100 characters."""
    rule = (
        "Branches are plain names of letters, digits, '.', '_' and '-', with '/' between parts, each "
        f"part starting with a letter or digit, at most {MAX_BRANCH_CHARS} characters, such as "
        "'main' or 'try/wider-bonus'"
    )
    if not isinstance(name, str) or len(name) > MAX_BRANCH_CHARS or not _ANY_BRANCH.fullmatch(name):
        raise GuardError(f"{rule}; got {_show(name)}.")
    parts = name.split("/")
    if ".." in name or name.endswith((".", ".lock")) or any(p.endswith(".lock") for p in parts):
        raise GuardError(f"{rule}, without '..' or a part ending in '.' or '.lock'; got {_show(name)}.")
    if name.upper() == "HEAD" or parts[0] == "refs":
        raise GuardError(f"{rule}; {_show(name)} is reserved by git.")
    return name


def check_revision(name: str, *, any_branch: bool = False) -> str:
    """A version to compare: `HEAD` (the checked-out branch's newest commit), a branch (`main`,
    `explore/<name>`, or any plain name when `any_branch`) or a commit hash of 4 to 40 hex digits."""
    if isinstance(name, str) and (name == "HEAD" or _COMMIT.fullmatch(name)):
        return name
    if any_branch:
        try:
            return check_any_branch(name)
        except GuardError:
            raise GuardError(
                "Versions are 'HEAD', branch names or commit hashes of 4 to 40 lowercase hex digits; "
                f"got {_show(name)}."
            ) from None
    try:
        return check_branch(name)
    except GuardError:
        raise GuardError(
            "Versions are 'HEAD', 'main', 'explore/<name>' or a commit hash of 4 to 40 lowercase hex "
            f"digits; got {_show(name)}."
        ) from None


# Ids, counts and ranges


def check_round_id(value: int, latest: int) -> int:
    """A round id from 1 to `latest`."""
    if latest < 1:
        raise GuardError(
            "No round has been recorded yet, so no round id is valid; get_round shows the current round."
        )
    if not _whole(value, 1, latest):
        raise GuardError(f"Round ids are whole numbers from 1 to {latest}; got {_show(value)}.")
    return value


def check_limit(limit: int, maximum: int) -> int:
    """A page size from 1 to `maximum`."""
    if not _whole(limit, 1, maximum):
        raise GuardError(f"The limit is a whole number from 1 to {maximum}; got {_show(limit)}.")
    return limit


def make_cursor(offset: int) -> str:
    """The cursor a listing returns for the page starting at `offset`."""
    if not _whole(offset, 0, None):
        raise ValueError(f"a cursor offset is a non-negative integer, not {offset!r}")
    return str(offset)


def check_cursor(cursor: str | None) -> int:
    """The offset a cursor from `make_cursor` stands for; `None` is the first page."""
    if cursor is None:
        return 0
    if not isinstance(cursor, str) or not _CURSOR.fullmatch(cursor):
        raise GuardError(
            "A cursor is the 'next_cursor' string of the previous page, passed back unchanged; "
            "omit it to start from the first item."
        )
    return int(cursor)


def check_max_points(n: int) -> int:
    """A curve resolution from 2 to 10,000 points."""
    if not _whole(n, 2, MAX_POINTS):
        raise GuardError(f"Curves take max_points from 2 to {MAX_POINTS:,}; got {_show(n)}.")
    return n


def check_line_range(start: int = 1, end: int | None = None) -> tuple[int, int | None]:
    """A 1-based inclusive line range; `end=None` reads to the end of the file."""
    if not (_whole(start, 1, None) and (end is None or _whole(end, start, None))):
        raise GuardError(
            "Line ranges are 1-based and inclusive: start is at least 1 and end, if given, at least start; "
            f"got start={_show(start)}, end={_show(end)}."
        )
    return start, end


# Regular expressions


def check_regex(pattern: str, *, ignore_case: bool = False) -> re.Pattern[str]:
    """`pattern` compiled, if it is short, valid and free of the constructs that backtrack badly."""
    if not isinstance(pattern, str) or not 1 <= len(pattern) <= MAX_REGEX_CHARS:
        length = len(pattern) if isinstance(pattern, str) else 0
        raise GuardError(
            f"Search patterns are regular expressions of 1 to {MAX_REGEX_CHARS} characters, "
            f"such as 'def reward'; got {length}."
        )
    risk = _backtracking_risk(pattern)
    if risk is not None:
        raise GuardError(
            f"Search patterns are regular expressions without {risk}; rewrite {_show(pattern)} without it."
        )
    try:
        return re.compile(pattern, re.IGNORECASE if ignore_case else 0)
    except (re.error, OverflowError) as error:
        raise GuardError(
            f"Search patterns are valid Python regular expressions, and {_show(pattern)} is not ({error})."
        ) from None


def _quantifier(p: str, i: int) -> tuple[int, bool] | None:
    """(length, repeats more than once) of the quantifier starting at p[i], if one does."""
    if p[i] in "*+":
        return 1, True
    if p[i] == "?":
        return 1, False
    braces = _BRACES.match(p, i) if p[i] == "{" else None
    if braces is None or not any(braces.groups()):
        return None  # "{}" and a lone "{" are literals
    high = braces[3] if braces[2] else braces[1]
    return braces.end() - i, not high or int(high) > 1


def _class_end(p: str, i: int) -> int:
    """Index just past the character class opening at p[i]; -1 for syntax `re` warns about."""
    j = i + 1
    if p[j : j + 1] == "[":
        return -1
    if p[j : j + 1] == "^":
        j += 1
    if p[j : j + 1] == "]":
        j += 1
    while j < len(p):
        if p[j] == "\\":
            j += 2
        elif p[j] == "]":
            return j + 1
        elif p[j] in "-&~|" and p[j + 1 : j + 2] == p[j]:
            return -1
        else:
            j += 1
    return j


def _backtracking_risk(p: str) -> str | None:
    """What in `p` risks catastrophic backtracking (a lexical heuristic), or None."""
    groups: list[bool] = []  # per open group: does it hold a quantifier?
    closed = False  # the item just before is a group holding a quantifier
    i = 0
    while i < len(p):
        c = p[i]
        if c == "\\":
            if p[i + 1 : i + 2] in tuple("123456789"):
                return "backreferences such as '\\1'"
            i, closed = i + 2, False
        elif c == "[":
            end = _class_end(p, i)
            if end < 0:
                return "'[[' or a doubled '--', '&&', '~~' or '||' inside a character class (escape them)"
            i, closed = end, False
        elif p.startswith("(?#", i):  # a comment: transparent to the quantifier after it
            end = p.find(")", i)
            i = len(p) if end < 0 else end + 1
        elif p.startswith(("(?P=", "(?("), i):
            return "backreferences or conditional groups"
        elif c == "(":
            flags = _FLAGS.match(p, i)
            if flags is not None and "x" in flags[0]:
                return "verbose mode (?x)"
            if flags is not None and flags[0].endswith(")"):
                i, closed = flags.end(), False  # global flags, not a group
                continue
            groups.append(False)
            if flags is not None:
                i = flags.end()
            else:
                i += 2 if p.startswith("(?", i) else 1  # past "(?" so its "?" is no quantifier
            closed = False
        elif c == ")":
            held = groups.pop() if groups else False
            if held and groups:
                groups[-1] = True
            i, closed = i + 1, held
        elif (quantifier := _quantifier(p, i)) is not None:
            length, repeats = quantifier
            if closed and repeats:
                return "a repeated group that itself holds a quantifier, such as '(a+)+'"
            if groups:
                groups[-1] = True
            i, closed = i + length, False  # a lazy "?" or possessive "+" after it changes nothing here
        else:
            i, closed = i + 1, False
    return None
