"""The agent sandbox: every process the host starts on an agent's behalf runs in the view of
`agent_view.py` (an allow-list: the system and the code read-only, a fresh HOME with its CLI's login,
the workspace), never the host's file system with parts masked.

The processes: a CLI agent, a `command:` agent, the built-in proposers, and the MCP server that a
persistent agent talks to (`arbo serve`). The mechanism is bubblewrap (`bwrap`, Debian's and most
distributions' `bubblewrap` package): it needs no root (it builds the view in a user namespace where
unprivileged user namespaces are allowed) and works as root too. Beside the view:

- a PID namespace of its own and a fresh `/proc`, read-only: the agent sees no process of the host (not
  its memory, its environment nor its HMAC key), and, run by root, cannot write kernel settings
  (`/proc/sys`, `/proc/sysrq-trigger`), which `/proc`'s file modes alone would let uid 0 do;
- no capabilities, so nothing inside can unmount or remount a part of the view;
- it dies with its launcher, and everything started inside dies with it, including processes that
  left its session;
- the network is shared: agents reach their model, and loopback services (a persistent server, a
  Rerun viewer) stay reachable.

This module is the other `sandbox` of the project: the oracle's (oracle/sandbox.py) confines a
candidate's reward code; this one confines the agent.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from arbo_mcp.host.agents.agent_view import AgentView, Mount, plan, system_mounts

__all__ = ["INSTALL_HINT", "AgentView", "Isolation", "Probe", "SandboxError", "probe", "resolve", "wrap"]

Isolation = Literal["bwrap", "none"]
"""How agent runs are isolated: `bwrap` (the view) or `none` (as the host's user, no isolation)."""

SandboxChoice = Literal["auto", "bwrap", "none"]
INSTALL_HINT = (
    "install bubblewrap (Debian/Ubuntu: `apt-get install bubblewrap`; Fedora: `dnf install bubblewrap`)"
)
_BASE = ["--die-with-parent", "--new-session", "--unshare-pid", "--unshare-ipc", "--cap-drop", "ALL"]
_SEALED = ["--remount-ro", "/proc", "--remount-ro", "/"]
"""Last: the view's own root (the folders bwrap made to mount things in) and /proc, read-only."""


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
    argv = [binary, *_BASE, *_args([*system_mounts(), Mount("devices", Path("/dev"))]), *_SEALED]
    argv += ["--", "/bin/true"]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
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


def wrap(argv: list[str], view: AgentView, cwd: Path) -> list[str]:
    """`argv` run inside bwrap with `view` as its file system, starting in `cwd`."""
    binary = shutil.which("bwrap")
    if binary is None:
        raise SandboxError(f"bwrap is not installed: {INSTALL_HINT}")
    run_root = Path(os.path.realpath(view.run_root))
    if view.home is not None:
        home = Path(os.path.realpath(view.home))
        if home == run_root or home.is_relative_to(run_root):
            raise SandboxError(
                f"the run directory {run_root} holds the agent's HOME: keep run directories in a folder of "
                "their own (--runs-dir)"
            )
    args = [binary, *_BASE, *_args(plan(view, argv)), *_SEALED]
    return [*args, "--chdir", os.path.realpath(cwd), "--", *argv]


def _args(steps: list[Mount]) -> list[str]:
    args: list[str] = []
    for step in steps:
        path = str(step.path)
        if step.kind == "ro":
            args += ["--ro-bind", str(step.source), path]
        elif step.kind == "rw":
            args += ["--bind", str(step.source), path]
        elif step.kind == "tmpfs":
            args += ["--tmpfs", path]
        elif step.kind == "ro-tmpfs":
            args += ["--tmpfs", path, "--remount-ro", path]
        elif step.kind == "seal":
            args += ["--remount-ro", path]
        elif step.kind == "devices":
            args += ["--dev", "/dev", "--proc", "/proc"]
        elif step.kind == "symlink":
            args += ["--symlink", str(step.source), path]
        else:  # null: an empty, unreadable file in the secret's place
            args += ["--ro-bind", "/dev/null", path]
    return args
