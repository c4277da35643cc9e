"""The agent sandbox: an agent run sees the run's workspace, its own HOME and the network, never `host/`.

Every process the host starts on the agent's behalf (a CLI agent, a `command:` agent, the built-in
proposers, the MCP server a persistent agent talks to) runs under bubblewrap (`bwrap`, Debian's and most
distributions' `bubblewrap` package). bwrap needs no root: it builds the view in a user namespace where
unprivileged user namespaces are allowed, and works as root too. The view, in the order it is built,
each step overriding the ones before it below its path:

1. the whole file system, read-only; a fresh /dev and /proc (a PID namespace of its own: the agent sees
   no process of the host, not its memory, its environment nor its HMAC key);
2. empty private temp folders over /tmp, /var/tmp and the host's TMPDIR (the oracle trains there);
3. the agent's HOME, writable (its config, credentials and session files), and so the files and folders
   that the variables named with `--agent-env` point to (a config home of its own, a key file);
4. the host's own code, read-only again even where it lies under HOME (the project, the interpreter and
   every folder on `sys.path`), so no agent can change what the host runs next;
5. an empty read-only folder over the run directory (and over the runs folder that holds it, when that
   hides nothing of 3-4), so `host/`, `recording.rrd` and other runs do not exist in the view;
6. the workspace, writable, at its own path; and any scratch folder of this launch (its config files).

Capabilities are dropped, so nothing inside can unmount a mask; the sandbox dies with its launcher, and
everything started inside dies with it, including processes that left its session. The network is
shared: agents reach their model, and loopback services (a persistent server, a Rerun viewer) stay
reachable.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

Isolation = Literal["bwrap", "none"]
"""How agent runs are isolated: `bwrap` (the view above) or `none` (as the host's user, no isolation)."""

SandboxChoice = Literal["auto", "bwrap", "none"]
INSTALL_HINT = (
    "install bubblewrap (Debian/Ubuntu: `apt-get install bubblewrap`; Fedora: `dnf install bubblewrap`)"
)
_PROJECT = Path(__file__).resolve().parents[3]
_BASE = [
    "--die-with-parent",
    "--new-session",
    "--unshare-pid",
    "--unshare-ipc",
    "--cap-drop",
    "ALL",
    "--ro-bind",
    "/",
    "/",
    "--dev",
    "/dev",
    "--proc",
    "/proc",
]


class SandboxError(RuntimeError):
    """The sandbox that was asked for cannot be had here; the message says what to do."""


@dataclass(frozen=True)
class Probe:
    """What this machine offers: the isolation the host can give agents, and why not better."""

    isolation: Isolation
    reason: str
    """Why isolation is `none` (empty for `bwrap`)."""


@functools.cache
def probe() -> Probe:
    """Start one sandboxed `true` to learn whether bwrap works here (cached for the process)."""
    binary = shutil.which("bwrap")
    if binary is None:
        return Probe("none", f"bwrap is not installed: {INSTALL_HINT}")
    try:
        done = subprocess.run([binary, *_BASE, "--", "/bin/true"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as error:
        return Probe("none", f"bwrap could not start a sandbox: {error}")
    if done.returncode != 0:
        said = done.stderr.strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
        return Probe(
            "none",
            f"bwrap cannot make a sandbox here ({said[0]}): unprivileged user namespaces may be "
            "disabled (sysctl kernel.unprivileged_userns_clone=1, or an AppArmor profile for bwrap)",
        )
    return Probe("bwrap", "")


def resolve(choice: SandboxChoice) -> Probe:
    """The isolation for `--agent-sandbox choice`; raises `SandboxError` if `bwrap` was asked for and fails."""
    if choice == "none":
        return Probe("none", "--agent-sandbox none was given")
    found = probe()
    if choice == "bwrap" and found.isolation != "bwrap":
        raise SandboxError(f"--agent-sandbox bwrap: {found.reason}")
    return found


def host_code_paths() -> list[Path]:
    """The folders the host runs code from: the project, the interpreter's prefixes, `sys.path`."""
    found = [_PROJECT, Path(sys.prefix), Path(sys.base_prefix), Path(sys.exec_prefix)]
    found += [Path(sys.executable).resolve().parent]
    found += [Path(entry) for entry in sys.path if entry and Path(entry).is_dir()]
    return _distinct(found)


@dataclass(frozen=True)
class AgentView:
    """What one sandboxed launch may see and write, besides the read-only system."""

    run_root: Path
    """The run directory: masked, then only its workspace shown."""
    workspace: Path
    """Writable."""
    home: Path | None = None
    """The agent's HOME, writable (None: no HOME is shown writable)."""
    own: tuple[Path, ...] = ()
    """Other files and folders of the agent's own (named by `--agent-env` variables), writable like HOME."""
    scratch: tuple[Path, ...] = ()
    """Folders of this launch's own (config files the host wrote for it), writable."""
    protected: tuple[Path, ...] = field(default_factory=lambda: tuple(host_code_paths()))
    """Shown read-only even under HOME: the host's code."""


def wrap(argv: list[str], view: AgentView, cwd: Path) -> list[str]:
    """`argv` run inside bwrap with `view` as its file system, starting in `cwd`."""
    binary = shutil.which("bwrap")
    if binary is None:
        raise SandboxError(f"bwrap is not installed: {INSTALL_HINT}")
    run_root = _real(view.run_root)
    workspace = _real(view.workspace)
    home = _real(view.home) if view.home is not None and Path(view.home).is_dir() else None
    if home == Path("/"):
        home = None
    if home is not None and _within(home, run_root):
        raise SandboxError(
            f"the run directory {run_root} holds the agent's HOME: keep run directories in a folder of their "
            "own (--runs-dir)"
        )
    # A run directory holds no code of the host's (`python -m` from inside one puts it on sys.path).
    protected = [_real(p) for p in view.protected if Path(p).exists() and not _within(_real(p), run_root)]
    # Never a folder that holds the run (or everything): the run must stay masked below it.
    own = [_real(p) for p in view.own if Path(p).exists() and not _within(run_root, _real(p))]
    exposed = [p for p in (home, *own, *protected) if p is not None]
    args = [binary, *_BASE]
    # Masks before HOME and the code: those are shown again below them, should they lie in a temp dir.
    for temp in _distinct([Path("/tmp"), Path("/var/tmp"), Path(tempfile.gettempdir())]):
        if temp.is_dir():
            args += ["--tmpfs", str(temp)]
    for path in ([home] if home is not None else []) + own:
        args += ["--bind", str(path), str(path)]
    for path in protected:
        args += ["--ro-bind", str(path), str(path)]
    # Masks after HOME and the code, so neither can show the run again; the runs folder only if hiding
    # it hides neither.
    runs = run_root.parent
    hide_runs = runs != Path("/") and not any(_within(p, runs) for p in exposed)
    mask = runs if hide_runs else run_root
    args += ["--tmpfs", str(mask), "--bind", str(workspace), str(workspace)]
    for folder in view.scratch:
        args += ["--bind", str(_real(folder)), str(_real(folder))]
    # The mask itself read-only, once the workspace is mounted in it: nothing of the run but the workspace
    # can be written, not even a file beside it that would vanish with the sandbox.
    args += ["--remount-ro", str(mask)]
    return [*args, "--chdir", str(_real(cwd)), "--", *argv]


def _real(path: Path | str) -> Path:
    return Path(os.path.realpath(path))


def _within(path: Path, folder: Path) -> bool:
    return path == folder or path.is_relative_to(folder)


def _distinct(paths: list[Path]) -> list[Path]:
    return list(dict.fromkeys(_real(p) for p in paths))
