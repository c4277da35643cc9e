"""The registry of `--agent` kinds: for each, what it needs and how the host plays a round with it.

Every question the host asks about an agent is one lookup, `kind_of(agent)`, answered by its
`AgentKind`: is the name valid; does it need an endpoint (`--base-url`, `--model`, the API key
variable); may it run commands of its own (then it needs the sandbox, or `--unsafe-agent`); does it fix
N_max itself (a baseline's batch); how is one run launched (None: `none`, the host launches nothing and
whoever is connected proposes); and which reader gets its tokens back from its transcript.

The kinds: the named agents (`scripted`, `none`, the CLIs `claude`, `codex`, `gemini`, and `openai`),
and two families named by a prefix: `baseline:<method>` (a method of `clients/baselines`) and
`command:<shell command>`. An agent that is not known to be one of this repository's MCP-only proposers
counts as shell-capable.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from arbo_mcp.host.agents import clis
from arbo_mcp.host.agents.agent_sandbox import INSTALL_HINT
from arbo_mcp.host.agents.launch import Launch
from arbo_mcp.host.agents.mcp_config import ServerSpec
from arbo_mcp.host.agents.names import CLAUDE, CODEX, COMMAND_PREFIX, GEMINI, NONE, OPENAI, SCRIPTED
from arbo_mcp.host.agents.usage import (
    UsageReader,
    baseline_usage,
    claude_usage,
    codex_usage,
    gemini_usage,
    loop_usage,
    no_usage,
)
from arbo_mcp.shared.usage_line import TokenUsage
from arbo_mcp.workspace.variants import Variant
from clients import baselines


class AgentOptions(Protocol):
    """The run options an agent's launch reads (the run's config has them all)."""

    @property
    def agent(self) -> str: ...
    @property
    def seed(self) -> int: ...
    @property
    def agent_args(self) -> list[str]: ...
    @property
    def model(self) -> str | None: ...
    @property
    def base_url(self) -> str | None: ...
    @property
    def api_key_env(self) -> str: ...
    @property
    def isolation(self) -> str: ...
    @property
    def unsafe_agent(self) -> bool: ...
    @property
    def variant(self) -> Variant: ...


@dataclass(frozen=True)
class LaunchSite:
    """Where one agent run happens: the run, its workspace, the round prompt, the folder for its config
    files, and the program the scripted proposer starts its search from."""

    run_root: Path
    workspace: Path
    prompt: str
    scratch: Path
    seed_program: Path


Launcher = Callable[[AgentOptions, LaunchSite], Launch]


@dataclass(frozen=True)
class AgentKind:
    """What one kind of `--agent` needs, and how the host launches it and reads its tokens."""

    name: str
    """The `--agent` value, or the prefix of a family (`baseline:`, `command:`)."""
    launcher: Launcher | None
    """How the host starts one run of it; None for `none` (the host launches nothing)."""
    usage: UsageReader = no_usage
    """Reads the tokens it spent from its saved transcript."""
    endpoint: bool = False
    """A client of a Chat Completions endpoint: it needs --base-url, --model and its API key variable."""
    shell: bool = True
    """It may run commands of its own choosing (a CLI agent's tools, a `command:`), so it needs the sandbox."""
    batch: Callable[[str, list[str]], int] | None = None
    """Its own N_max from its settings (a baseline's batch size), if it fixes one."""


def kind_of(agent: str, called: str = "agent") -> AgentKind:
    """The kind of `--agent agent`; if it has none, a ValueError whose sentence names the option as
    `called` (`--agent`, an experiment's `agent` key) and lists the valid names."""
    kind = _find(agent)
    if kind is None or not _is_member(agent):
        raise ValueError(
            f"{called} {agent!r}: use one of {', '.join(AGENTS)} or '{COMMAND_PREFIX}<shell command>'"
        )
    return kind


def shell_capable(agent: str) -> bool:
    """Whether `agent` may run commands of its own choosing (a CLI agent's tools, a `command:`).

    Anything not known to be a built-in MCP-only proposer counts as shell-capable: an agent added later
    is refused without a sandbox until its kind here says otherwise.
    """
    kind = _find(agent)
    return kind is None or kind.shell


def own_n_max(agent: str, settings: list[str]) -> int | None:
    """The N_max `agent` fixes itself with `settings` (a baseline's batch size), or None."""
    kind = _find(agent)
    return None if kind is None or kind.batch is None else kind.batch(agent, settings)


def parse_usage(agent: str, transcript: str) -> TokenUsage | None:
    """The tokens in an agent run's saved output; None when it reported none (a crash, a kill)."""
    kind = _find(agent)
    return None if kind is None else kind.usage(transcript)


def refusal_without_sandbox(config: AgentOptions, why: str = "") -> str | None:
    """Why `config` may not run, if its agent has a shell, no sandbox, and the user did not accept that.

    `why` says why there is no sandbox (the probe's reason), when known.
    """
    if config.isolation != "none" or config.unsafe_agent or not shell_capable(config.agent):
        return None
    why = why or f"this run was made without one; {INSTALL_HINT}"
    return (
        f"--agent {config.agent} can run commands of its own, and without a sandbox ({why}) nothing keeps "
        "them away from host/, where the results, the cache and the journal live: it could forge its own "
        "scores. Give it the sandbox, or pass --unsafe-agent to run it with your access anyway."
    )


def build_launch(
    config: AgentOptions, run_root: Path, workspace: Path, prompt: str, scratch: Path, seed_program: Path
) -> Launch:
    """The launch of one agent run for the run's `--agent`: one round's, or the whole search's under
    the schedule `none`.

    The scripted proposer searches over the task's reference reward, which the workspace does not hold
    (the agents must design their own): the host hands it the file. Every launch starts the MCP server
    with the run's switches on its command line.
    """
    launcher = kind_of(config.agent).launcher
    if launcher is None:
        raise ValueError(f"agent {config.agent!r} is not launched per round")
    return launcher(config, LaunchSite(run_root, workspace, prompt, scratch, seed_program))


# The launchers, one per kind.


def _server_command(config: AgentOptions) -> str:
    # Our proposers start the server themselves (appending --run): the command carries the switches.
    return shlex.join([sys.executable, "-m", "arbo_mcp.server.cli", *config.variant.server_flags()])


def _our_server(config: AgentOptions) -> list[str]:
    return ["--server-command", _server_command(config), *(["--session"] if config.variant.session else [])]


def _scripted(config: AgentOptions, site: LaunchSite) -> Launch:
    argv = [sys.executable, "-m", "clients.scripted", "--run", str(site.run_root), "--seed", str(config.seed)]
    argv += ["--seed-program", str(site.seed_program), *_our_server(config), *config.agent_args]
    return Launch(argv=argv, cwd=site.workspace)


def _openai(config: AgentOptions, site: LaunchSite) -> Launch:
    argv = [sys.executable, "-m", "clients.openai_agent", "--run", str(site.run_root)]
    argv += ["--base-url", str(config.base_url), "--model", str(config.model)]
    argv += ["--api-key-env", config.api_key_env, *_our_server(config), *config.agent_args]
    return Launch(argv=argv, cwd=site.workspace, prompt_on_stdin=True)


def _baseline(config: AgentOptions, site: LaunchSite) -> Launch:
    # One launch per round even under the schedule `none` (its session ends at each commit and the host
    # launches the next), so no --session: the method's rounds are its iterations.
    # A baseline's memory (its conversation, tree, archive...) must outlive the round and the host, so it
    # lives in runs/<id>/proposer/, beside workspace/ and host/: not in the workspace, where the agents
    # and the commit check would see it, and not in host/, which the sandbox hides. The host creates it
    # and the sandbox shows it writable, as the launch's own folder.
    state = site.run_root / baselines.STATE_DIR
    state.mkdir(exist_ok=True)
    argv = baselines.launch_argv(
        config.agent,
        site.run_root,
        base_url=str(config.base_url),
        model=str(config.model),
        api_key_env=config.api_key_env,
        seed=config.seed,
        settings=config.agent_args,
        server_command=_server_command(config),
    )
    return Launch(argv=argv, cwd=site.workspace, scratch=(state,))


def _baseline_batch(agent: str, settings: list[str]) -> int:
    return baselines.parse_settings(agent[len(baselines.PREFIX) :], settings).batch_size


def _cli(config: AgentOptions, site: LaunchSite) -> Launch:
    server = ServerSpec.stdio(site.run_root, flags=config.variant.server_flags())
    extra = (*(["--model", config.model] if config.model else []), *config.agent_args)
    return clis.prepare(config.agent, clis.CliRun(site.prompt, site.workspace, site.scratch, server, extra))


def _command(config: AgentOptions, site: LaunchSite) -> Launch:
    shell = config.agent[len(COMMAND_PREFIX) :]
    return Launch(argv=["/bin/sh", "-c", shell], cwd=site.workspace, prompt_on_stdin=True)


# The registry: named kinds in the order `--help` and the error sentence list them, then the families.

_NAMED = {
    kind.name: kind
    for kind in (
        AgentKind(SCRIPTED, _scripted, shell=False),
        AgentKind(NONE, None, shell=False),
        AgentKind(CLAUDE, _cli, usage=claude_usage),
        AgentKind(CODEX, _cli, usage=codex_usage),
        AgentKind(GEMINI, _cli, usage=gemini_usage),
        AgentKind(OPENAI, _openai, usage=loop_usage, endpoint=True, shell=False),
    )
}
_FAMILIES = {
    kind.name: kind
    for kind in (
        AgentKind(
            baselines.PREFIX,
            _baseline,
            usage=baseline_usage,
            endpoint=True,
            shell=False,
            batch=_baseline_batch,
        ),
        AgentKind(COMMAND_PREFIX, _command),
    )
}
AGENTS = (*_NAMED, *(baselines.PREFIX + method for method in baselines.METHODS))
"""Every valid `--agent` value but `command:<shell command>`."""


def _find(agent: str) -> AgentKind | None:
    # The kind by name or by family prefix, the rest of the name unchecked (see `_is_member`).
    if agent in _NAMED:
        return _NAMED[agent]
    return next((kind for prefix, kind in _FAMILIES.items() if agent.startswith(prefix)), None)


def _is_member(agent: str) -> bool:
    if agent.startswith(COMMAND_PREFIX):
        return bool(agent[len(COMMAND_PREFIX) :].strip())
    return agent in AGENTS
