"""Per-round launch of the proposer: one agent run per round, in its own process group, with a timeout."""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from arbo_mcp.host.runconfig import COMMAND_PREFIX, SCRIPTED


@dataclass(frozen=True)
class AgentOutcome:
    """How one agent run ended."""

    returncode: int | None
    """Exit status; None if the host killed it at the timeout."""
    timed_out: bool
    seconds: float


def agent_argv(agent: str, run_root: Path, seed: int, seed_program: Path) -> list[str]:
    """The command line of one agent run: the scripted proposer, or the user's command via the shell.

    The scripted proposer searches over the task's reference reward, which the workspace does not hold
    (the agents must design their own): the host hands it the file.
    """
    if agent == SCRIPTED:
        return [
            sys.executable,
            "-m",
            "clients.scripted",
            "--run",
            str(run_root),
            "--seed",
            str(seed),
            "--seed-program",
            str(seed_program),
        ]
    if agent.startswith(COMMAND_PREFIX):
        return ["/bin/sh", "-c", agent[len(COMMAND_PREFIX) :]]
    raise ValueError(f"unknown agent {agent!r}")


def run_agent(
    argv: list[str],
    *,
    cwd: Path,
    prompt_file: Path,
    log_file: Path,
    timeout: float,
    env: dict[str, str],
    on_start: Callable[[int], None] = lambda pid: None,
) -> AgentOutcome:
    """Run `argv` with the round prompt on stdin and stdout/stderr in `log_file`; kill its group at `timeout`.

    The agent leads a new session, so everything it starts (an MCP server over stdio, a shell's
    children) is in its process group and dies with it.
    """
    started = time.monotonic()
    log_file.parent.mkdir(parents=True, exist_ok=True)
    with open(prompt_file, "rb") as stdin, open(log_file, "ab") as log:
        log.write(f"$ {shlex.join(argv)}\n".encode())
        log.flush()
        proc = subprocess.Popen(
            argv, cwd=cwd, stdin=stdin, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        on_start(proc.pid)
        try:
            returncode: int | None = proc.wait(timeout=timeout)
            timed_out = False
        except subprocess.TimeoutExpired:
            kill_group(proc.pid)
            proc.wait()
            returncode, timed_out = None, True
        except BaseException:
            kill_group(proc.pid)  # Ctrl-C on the host: the agent's own session would not get it
            raise
        # Whatever the agent left running in its group (a server it spawned) must not outlive the round.
        kill_group(proc.pid)
        seconds = time.monotonic() - started
        how = f"killed after {timeout:g} s (round timeout)" if timed_out else f"exit status {returncode}"
        log.write(f"\n[arbo] agent {how}, {seconds:.1f} s\n".encode())
    return AgentOutcome(returncode=returncode, timed_out=timed_out, seconds=seconds)


def kill_group(pgid: int) -> None:
    """SIGKILL the process group `pgid` if it still exists."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)
