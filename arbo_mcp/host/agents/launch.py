"""One agent run: in the sandbox, in its own process group, with its output saved and a timeout; and
the spawn that the schedule `none`'s session launch (host/session.py) shares with it."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shlex
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from arbo_mcp.host.agents.agent_sandbox import wrap
from arbo_mcp.host.agents.agent_view import AgentView
from arbo_mcp.shared.usage_line import TokenUsage


@dataclass(frozen=True)
class Launch:
    """One agent run: its command line, working directory, extra environment, and where the prompt goes."""

    argv: list[str]
    cwd: Path
    env: dict[str, str] = field(default_factory=dict)
    prompt_on_stdin: bool = False
    scratch: tuple[Path, ...] = ()
    """Folders the host wrote for this run (its config files); writable inside the sandbox."""


@dataclass(frozen=True)
class AgentOutcome:
    """How one agent run ended."""

    returncode: int | None
    """Exit status; None if the host killed it at the timeout."""
    timed_out: bool
    seconds: float
    usage: TokenUsage | None = None
    """Tokens the agent reported spending, when its output says."""


# What any program needs to run at all; every other variable of the host (API keys, tokens, cloud
# credentials) reaches the agent only when the user names it with --agent-env.
_BASE_ENV = ("PATH", "HOME", "USER", "LOGNAME", "LANG", "LC_ALL", "LC_CTYPE", "TERM", "TZ", "TMPDIR", "SHELL")


def agent_env(host_env: dict[str, str], names: list[str], extra: dict[str, str]) -> dict[str, str]:
    """The agent's environment: the basics, the variables the user named, and the run's own."""
    env = {k: host_env[k] for k in (*_BASE_ENV, *names) if k in host_env}
    return {**env, **extra}


def view_for(agent: str, run_root: Path, workspace: Path, env: dict[str, str], named: list[str]) -> AgentView:
    """What a sandboxed launch of `agent` sees (agent_view.py): the workspace; a fresh HOME at the path
    `env` gives, holding `agent`'s CLI config; and the files and folders that the variables the user
    `named` (--agent-env) point to, the agent's own."""
    home = env.get("HOME")
    own = tuple(Path(env[v]) for v in named if v in env and os.path.isabs(env[v]))
    return AgentView(
        run_root=run_root, workspace=workspace, home=Path(home) if home else None, agent=agent, own=own
    )


def run_agent(
    launch: Launch,
    *,
    prompt_file: Path,
    log_file: Path,
    timeout: float,
    env: dict[str, str],
    view: AgentView | None,
    on_start: Callable[[int], None] = lambda pid: None,
) -> AgentOutcome:
    """Run `launch` with its output in `log_file`; kill its whole process group at `timeout`.

    `view` is what the agent may see (see `sandbox`); None runs it unsandboxed, as the host's user. The
    round prompt goes on stdin when the launch asks for it (else stdin is empty). The agent leads a new
    session, so everything it starts (an MCP server over stdio, a shell's children) is in its process
    group and dies with it; in the sandbox, everything dies with the sandbox, whatever its session.
    """
    started = time.monotonic()
    with spawn(launch, prompt_file, log_file, env, view) as (proc, log):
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


@contextlib.contextmanager
def spawn(launch: Launch, prompt_file: Path, log_file: Path, env: dict[str, str], view: AgentView | None):
    """Start `launch` (in the sandbox `view`, unless None) in a new session, its output appended to
    `log_file`: yields (process, open log)."""
    log_file.parent.mkdir(parents=True, exist_ok=True)
    stdin_path = prompt_file if launch.prompt_on_stdin else os.devnull
    argv = launch.argv
    if view is not None:
        view = dataclasses.replace(view, scratch=(*view.scratch, *launch.scratch))
        argv = wrap(launch.argv, view, launch.cwd)
    with open(stdin_path, "rb") as stdin, open(log_file, "ab") as log:
        sandboxed = (
            ""
            if view is None
            else "[arbo] in the bwrap sandbox (the workspace, a fresh HOME, code read-only, the network)\n"
        )
        log.write(f"$ {_command_line(launch, prompt_file)}\n{sandboxed}".encode())
        log.flush()
        proc = subprocess.Popen(
            argv,
            cwd=launch.cwd,
            stdin=stdin,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**env, **launch.env},
            start_new_session=True,
        )
        yield proc, log


def _command_line(launch: Launch, prompt_file: Path) -> str:
    # The exact command, as a shell would take it, with the (long) prompt argument shown as the file it is.
    prompt = prompt_file.read_text() if prompt_file.exists() else None
    words = [
        f'"$(cat {shlex.quote(str(prompt_file))})"' if w == prompt else shlex.quote(w) for w in launch.argv
    ]
    env = " ".join(f"{k}={shlex.quote(v)}" for k, v in launch.env.items())
    stdin = f" < {shlex.quote(str(prompt_file))}" if launch.prompt_on_stdin else " < /dev/null"
    return f"cd {shlex.quote(str(launch.cwd))} && {env + ' ' if env else ''}{' '.join(words)}{stdin}"


def kill_group(pgid: int) -> None:
    """SIGKILL the process group `pgid` if it still exists."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)
