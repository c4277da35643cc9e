"""What an agent run may see: the allow-list its sandbox is built from.

The view starts empty (bwrap's own root, read-only once built) and holds only, in the order it is
built, each step able to show something again below a folder an earlier step emptied:

1. the system, read-only: `/usr` and the `/bin`, `/lib*` links into it (and `/nix/store` where there
   is one), and `/etc` without what its permissions keep from other users (`/etc/shadow`, private
   keys, `/etc/ssl/private`, ...: every file or folder there that is not world-readable, found at each
   launch) nor `ETC_HIDDEN`; a file that a link in `/etc` points to outside it (`resolv.conf` into
   `/run`) is shown where it lies, when world-readable. A fresh `/dev` and `/proc` (agent_sandbox.py);
2. empty temp folders: `/tmp`, `/var/tmp` and the host's TMPDIR;
3. the agent's HOME, a fresh empty folder at the path of the user's, writable, and in it only the
   config files and folders its CLI needs (`CONFIG_HOMES`, by agent kind), writable: its login;
4. the files and folders the `--agent-env` variables name (`own`: a config home, a key file), writable;
5. code, read-only: the interpreter and the virtual environment (`sys.prefix`, `sys.base_prefix`), the
   project's packages (`PROJECT_PACKAGES`, found where Python imports them from, not from the cwd) and
   its `.tools` (the agent CLIs), the other folders on `sys.path` (not the entry Python prepends for
   the script or the cwd), the folders on PATH, and the launch's own programs (its executable, and for
   a `command:` agent the programs and scripts its command line names by absolute path);
6. the workspace, writable, at its own path, and the launch's scratch folders (its config files).

No folder that holds the run directory or the user's HOME is ever shown from steps 4-5 (showing it
would show every other run, or all of HOME), nor anything inside the run directory but the workspace
and the scratch folders. So another run, the experiment's folder, `host/`, `~/.ray` and the rest of
HOME do not exist in the view.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shlex
import stat
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

CONFIG_HOMES: dict[str, tuple[str, ...]] = {
    # Claude Code keeps its login, settings and session state in ~/.claude and ~/.claude.json.
    "claude": (".claude", ".claude.json"),
    # `codex exec` runs with CODEX_HOME set to the launch's scratch folder (clis.py), so it reads nothing
    # of ~/.codex: its login is a key named with --agent-env.
    "codex": (),
    # Gemini CLI keeps settings, OAuth credentials and its installation id in ~/.gemini.
    "gemini": (".gemini",),
}
"""Per agent kind (the `--agent` names of host/agents/clis.py): the entries of the user's HOME that its
CLI reads and writes, relative to HOME. Every other agent (the built-in proposers, `command:`) gets
none: what it needs from HOME it names with --agent-env."""

PROJECT_PACKAGES = ("arbo_mcp", "clients", "oracle", "tasks")
"""The top-level packages of this project (pyproject.toml's `packages.find`): shown read-only, each at
the folder Python imports it from."""

SYSTEM = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32", "/nix/store")
"""Shown read-only (a link among them, as on merged-/usr systems, as the same link)."""

ETC_HIDDEN = ("environment",)
"""World-readable, but where administrators put proxy credentials and tokens for every login."""

TEMP = ("/tmp", "/var/tmp")

MountKind = Literal["ro", "rw", "tmpfs", "ro-tmpfs", "symlink", "null", "devices", "seal"]


@dataclass(frozen=True)
class Mount:
    """One step of building the view: show `source` at `path` read-only (`ro`) or writable (`rw`), an
    empty folder (`tmpfs`, `ro-tmpfs`), a link to `source` (`symlink`), an empty file (`null`), a
    fresh /dev and /proc (`devices`), or make what is at `path` read-only, below it kept (`seal`)."""

    kind: MountKind
    path: Path
    source: Path | None = None


@dataclass(frozen=True)
class AgentView:
    """What one sandboxed launch may see and write, besides the read-only system."""

    run_root: Path
    """The run directory: of it, only the workspace (and the scratch folders inside it) is shown."""
    workspace: Path
    """Writable."""
    home: Path | None = None
    """The user's HOME: shown as a fresh, empty, writable folder at that path (None: no HOME)."""
    agent: str = ""
    """The `--agent` kind, whose `CONFIG_HOMES` entries are shown inside HOME, writable."""
    own: tuple[Path, ...] = ()
    """Files and folders the `--agent-env` variables name: the agent's own, writable."""
    scratch: tuple[Path, ...] = ()
    """Folders of this launch's own (config files the host wrote for it), writable."""
    code: tuple[Path, ...] = field(default_factory=lambda: tuple(host_code_paths()))
    """Shown read-only: the host's code and interpreter (with the PATH folders and the launch's program)."""


def plan(view: AgentView, argv: list[str]) -> list[Mount]:
    """The mounts, in order, that build `view` for a launch of `argv`."""
    run_root, home = _real(view.run_root), _home(view)
    steps = [*system_mounts(), Mount("devices", Path("/dev"))]
    steps += [Mount("tmpfs", p) for p in _distinct([*map(Path, TEMP), Path(_tempdir())])]
    if home is not None:
        steps.append(Mount("tmpfs", home))
        config = [home / name for name in CONFIG_HOMES.get(view.agent, ())]
        steps += [Mount("rw", p, p) for p in _shown(config, run_root, home, under_home=True)]
    steps += [Mount("rw", p, p) for p in _shown(view.own, run_root, home)]
    code = [*view.code, *path_folders(), *program_paths(argv, run_root, home)]
    steps += [Mount("ro", p, p) for p in _outermost(_shown(code, run_root, home))]
    # The run: an empty folder holding the workspace (and scratch folders), read-only once they are in,
    # also where it lies in a temp folder: nothing can be left beside the workspace.
    steps.append(Mount("tmpfs", run_root))
    steps.append(Mount("rw", _real(view.workspace), _real(view.workspace)))
    steps += [Mount("rw", _real(p), _real(p)) for p in view.scratch]
    steps.append(Mount("seal", run_root))
    return steps


def writable(view: AgentView) -> list[Path]:
    """What a launch of `view` could write that outlives it: the workspace, the scratch folders, the
    agent kind's config entries and the `--agent-env` paths it was shown. The host sweeps them when the
    agent is done (workspace/untrusted.py `clear_setid`: no setuid program left behind)."""
    run_root, home = _real(view.run_root), _home(view)
    found = [_real(view.workspace), *(_real(p) for p in view.scratch)]
    if home is not None:
        config = [home / name for name in CONFIG_HOMES.get(view.agent, ())]
        found += _shown(config, run_root, home, under_home=True)
    found += _shown(view.own, run_root, home)
    return [p for p in _distinct(found) if p.exists()]


def describe(agent: str, named: Iterable[str] = ()) -> str:
    """What a sandboxed run of `agent` sees, in words, for the user (`arbo run` prints it at start):
    its `CONFIG_HOMES` entries and the `--agent-env` variables `named`, whose paths it is shown."""
    config = CONFIG_HOMES.get(agent, ())
    home = (
        f"a fresh HOME holding only {' and '.join(f'~/{name}' for name in config)}"
        if config
        else "a fresh, empty HOME"
    )
    variables = [f"${name}" for name in named]
    own = f", what {' and '.join(variables)} point to" if variables else ""
    return (
        f"the workspace, {home}{own}, the system and the code read-only, and the network; never host/, "
        "another run or the rest of your HOME"
    )


def system_mounts(etc: Path = Path("/etc")) -> list[Mount]:
    """Step 1: the system folders, `/etc` without its secrets, and the files `/etc`'s links point to
    (and, after them in a view, /dev and /proc)."""
    steps = []
    for name in SYSTEM:
        path = Path(name)
        if path.is_symlink():
            steps.append(Mount("symlink", path, Path(os.readlink(path))))
        elif path.is_dir():
            steps.append(Mount("ro", path, path))
    if etc.is_dir():
        steps.append(Mount("ro", etc, etc))
        for hidden, is_dir in etc_secrets(etc):
            steps.append(Mount("ro-tmpfs" if is_dir else "null", hidden))
        steps += [Mount("ro", p, p) for p in _linked_from(etc)]
    return steps


def etc_secrets(etc: Path = Path("/etc")) -> list[tuple[Path, bool]]:
    """What of `etc` other users may not read (and `ETC_HIDDEN`): (path, is a folder), outermost only.

    A folder others cannot list or enter is hidden whole; below the others, every file others cannot
    read. Links are left alone: what they point to is judged where it lies.
    """
    found = [(etc / name, (etc / name).is_dir()) for name in ETC_HIDDEN if (etc / name).exists()]
    skip = {p for p, _ in found}
    found += [(p, d) for p, d in _unreadable(etc) if p not in skip]
    return found


def host_code_paths() -> list[Path]:
    """The folders the host's code runs from: the interpreter, the virtual environment, the project's
    packages and its agent CLIs (`.tools`), and `sys.path` without the script's or cwd's entry."""
    found = [Path(sys.prefix), Path(sys.base_prefix), Path(sys.exec_prefix)]
    found.append(Path(os.path.realpath(sys.executable)).parent)
    for name in PROJECT_PACKAGES:
        spec = importlib.util.find_spec(name)
        found += [Path(p) for p in (spec.submodule_search_locations or []) if spec is not None]
    project = Path(__file__).resolve().parents[3]
    if (project / ".tools").is_dir():
        found.append(project / ".tools")
    # Python puts the script's folder (or the cwd, for -m and -c) first: where the user happened to
    # run `arbo` from is no code of the host's. Neither is a folder that holds the project (its runs/)
    # nor one inside it (its tests/, which pytest puts on the path): the project's code is its
    # packages, found above, and the virtual environment, bound whole by sys.prefix.
    entries = sys.path if sys.flags.safe_path else sys.path[1:]
    found += [
        Path(e)
        for e in entries
        if os.path.isabs(e)
        and os.path.isdir(e)
        and not _within(project, _real(Path(e)))
        and not _within(_real(Path(e)), project)
    ]
    return _distinct(found)


def path_folders(path: str | None = None) -> list[Path]:
    """The absolute folders on PATH (and a `bin` folder's sibling `lib`, where its programs' modules
    live, as npm's global packages), read-only: where a CLI agent's program and interpreter are."""
    found = []
    for entry in (os.environ.get("PATH", "") if path is None else path).split(os.pathsep):
        folder = Path(entry)
        if folder.is_absolute() and folder.is_dir():
            found.append(folder)
            if folder.name == "bin" and (folder.parent / "lib").is_dir():
                found.append(folder.parent / "lib")
    return _distinct(found)


def program_paths(argv: list[str], run_root: Path, home: Path | None) -> list[Path]:
    """The launch's own programs, read-only: its executable's folder (where the name is, as a link in
    ~/.local/bin, and where it leads), and for a shell command line (`/bin/sh -c CMD`, a `command:`
    agent) the folder of each program or script CMD names by its absolute path (an executable file, or
    one of `SCRIPTS`): a data file named there is not shown (name it with --agent-env). A program whose
    folder holds the run, HOME or the project is shown alone."""
    named = [argv[0]] if argv else []
    if len(argv) >= 3 and argv[1] == "-c" and Path(argv[0]).name in ("sh", "bash", "dash"):
        with contextlib.suppress(ValueError):  # an unbalanced quote: the shell will say so
            named += [w for w in shlex.split(argv[2]) if _program(w)]
    broad = [run_root, *([home] if home is not None else []), Path(__file__).resolve().parents[3]]
    found = []
    for word in named:
        if not os.path.isabs(word) or not os.path.isfile(word):
            continue
        # Where the name is (a link's folder, as ~/.local/bin) and where it leads.
        where = _real(Path(word).parent) / Path(word).name
        for path in dict.fromkeys([where, _real(word)]):
            found.append(path if any(_within(b, path.parent) for b in broad) else path.parent)
    return _distinct(found)


SCRIPTS = (".py", ".sh", ".js", ".mjs", ".cjs", ".ts", ".rb", ".pl")
"""Files a command line hands an interpreter: shown like programs."""


def _program(word: str) -> bool:
    return (
        os.path.isabs(word) and os.path.isfile(word) and (os.access(word, os.X_OK) or word.endswith(SCRIPTS))
    )


def _shown(
    paths: Iterable[Path], run_root: Path, home: Path | None, under_home: bool = False
) -> Iterator[Path]:
    # Never a folder that holds the run (it would show every other run) or HOME (all of the user's
    # files), nor anything of the run but the workspace; `under_home` paths are HOME's own entries.
    for path in _distinct(list(paths)):
        if not os.path.lexists(path) or path == Path("/") or _system(path):
            continue
        if _within(run_root, path) or _within(path, run_root):
            continue
        if home is not None and _within(home, path) and not under_home:
            continue
        yield path


def _outermost(paths: Iterable[Path]) -> list[Path]:
    kept = list(paths)
    return [p for p in kept if not any(q != p and _within(p, q) for q in kept)]


def _unreadable(folder: Path) -> Iterator[tuple[Path, bool]]:
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        try:
            mode = entry.stat(follow_symlinks=False).st_mode
        except OSError:
            continue
        path = Path(entry.path)
        if stat.S_ISLNK(mode):
            continue
        if stat.S_ISDIR(mode):
            if mode & (stat.S_IROTH | stat.S_IXOTH) != stat.S_IROTH | stat.S_IXOTH:
                yield path, True
            else:
                yield from _unreadable(path)
        elif not mode & stat.S_IROTH:
            yield path, False


def _linked_from(etc: Path) -> list[Path]:
    # /etc/resolv.conf is often a link into /run: without its target, no name resolves.
    inside = [Path(p) for p in (*SYSTEM, str(etc), "/proc", "/dev")]
    found = []
    for entry in os.scandir(etc):
        if not entry.is_symlink():
            continue
        target = _real(Path(entry.path))
        if any(_within(target, p) for p in inside):
            continue
        try:
            info = target.stat()
        except OSError:
            continue
        if stat.S_ISREG(info.st_mode) and info.st_mode & stat.S_IROTH:
            found.append(target)
    return _distinct(found)


def _system(path: Path) -> bool:
    # Shown already, read-only, by step 1.
    return any(_within(path, _real(Path(p))) for p in (*SYSTEM, "/etc"))


def _home(view: AgentView) -> Path | None:
    if view.home is None:
        return None
    home = _real(view.home)
    return None if home == Path("/") else home


def _tempdir() -> str:
    import tempfile

    return tempfile.gettempdir()


def _real(path: Path | str) -> Path:
    return Path(os.path.realpath(path))


def _within(path: Path, folder: Path) -> bool:
    return path == folder or path.is_relative_to(folder)


def _distinct(paths: list[Path]) -> list[Path]:
    return list(dict.fromkeys(_real(p) for p in paths))
