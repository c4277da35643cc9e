"""The run's `--agent`, as a launch: which program plays a round's proposer, and whether it has a shell."""

from __future__ import annotations

import dataclasses
import shlex
import sys
from pathlib import Path

from arbo_mcp.host.agents import clis
from arbo_mcp.host.agents.agent_sandbox import INSTALL_HINT
from arbo_mcp.host.agents.launch import Launch
from arbo_mcp.host.agents.mcp_config import ServerSpec
from arbo_mcp.host.runconfig import COMMAND_PREFIX, NONE, SCRIPTED, RunConfig
from clients import baselines

BUILT_IN = (SCRIPTED, clis.OPENAI)
"""The proposers of this repository (clients/): they speak MCP and nothing else, and start no shell."""
BUILT_IN_PREFIXES = (baselines.PREFIX,)
"""Families of built-in proposers, named `<prefix><name>`."""


def shell_capable(agent: str) -> bool:
    """Whether `agent` may run commands of its own choosing (a CLI agent's tools, a `command:`).

    Anything not known to be a built-in MCP-only proposer counts as shell-capable: an agent added later
    is refused without a sandbox until someone says otherwise here.
    """
    return agent != NONE and agent not in BUILT_IN and not agent.startswith(BUILT_IN_PREFIXES)


def refusal_without_sandbox(config: RunConfig, why: str = "") -> str | None:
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
    config: RunConfig, run_root: Path, workspace: Path, prompt: str, scratch: Path, seed_program: Path
) -> Launch:
    """The launch of one agent run for the run's `--agent`: one round's, or the whole search's under
    the schedule `none`.

    The scripted proposer searches over the task's reference reward, which the workspace does not hold
    (the agents must design their own): the host hands it the file. Every launch starts the MCP server
    with the run's switches on its command line.
    """
    variant = config.variant
    server = ServerSpec.stdio(run_root, flags=variant.server_flags())
    # Our proposers start the server themselves (appending --run): the command carries the switches.
    ours = [
        "--server-command",
        shlex.join([sys.executable, "-m", "arbo_mcp.server.cli", *variant.server_flags()]),
    ]
    ours += ["--session"] if variant.session else []
    agent = config.agent
    if agent == SCRIPTED:
        argv = [sys.executable, "-m", "clients.scripted", "--run", str(run_root), "--seed", str(config.seed)]
        argv += ["--seed-program", str(seed_program), *ours, *config.agent_args]
        return Launch(argv=argv, cwd=workspace)
    if agent == clis.OPENAI:
        argv = [sys.executable, "-m", "clients.openai_agent", "--run", str(run_root)]
        argv += ["--base-url", str(config.base_url), "--model", str(config.model)]
        argv += ["--api-key-env", config.api_key_env, *ours, *config.agent_args]
        return Launch(argv=argv, cwd=workspace, prompt_on_stdin=True)
    if baselines.method_of(agent) is not None:
        # One launch per round even under the schedule `none` (its session ends at each commit and the
        # host launches the next), so no --session: the method's rounds are its iterations.
        return _baseline_launch(config, run_root, workspace, server_command=ours[1])
    if agent in clis.CLI_AGENTS:
        launch = clis.prepare(agent, prompt=prompt, workspace=workspace, scratch=scratch, server=server)
        extra = [*(["--model", config.model] if config.model else []), *config.agent_args]
        if agent == clis.CODEX:  # its prompt is read from stdin ('-'), which must stay the last argument
            return dataclasses.replace(launch, argv=[*launch.argv[:-1], *extra, launch.argv[-1]])
        return dataclasses.replace(launch, argv=[*launch.argv, *extra])
    if agent.startswith(COMMAND_PREFIX):
        return Launch(
            argv=["/bin/sh", "-c", agent[len(COMMAND_PREFIX) :]], cwd=workspace, prompt_on_stdin=True
        )
    raise ValueError(f"agent {agent!r} is not launched per round")


def _baseline_launch(config: RunConfig, run_root: Path, workspace: Path, server_command: str) -> Launch:
    # A baseline's memory (its conversation, tree, archive...) must outlive the round and the host, so it
    # lives in runs/<id>/proposer/, beside workspace/ and host/: not in the workspace, where the agents
    # and the commit check would see it, and not in host/, which the sandbox hides. The host creates it
    # and the sandbox shows it writable, as the launch's own folder.
    state = run_root / baselines.STATE_DIR
    state.mkdir(exist_ok=True)
    argv = baselines.launch_argv(
        config.agent,
        run_root,
        base_url=str(config.base_url),
        model=str(config.model),
        api_key_env=config.api_key_env,
        seed=config.seed,
        settings=config.agent_args,
        server_command=server_command,
    )
    return Launch(argv=argv, cwd=workspace, scratch=(state,))
