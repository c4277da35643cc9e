"""Agent launch, host side: which program plays a round, its flags and config files, its sandbox, and
the tokens it reports; every kind of `--agent` and what it needs is one registry (`kinds`). The
proposers themselves (MCP clients) live in `clients/`."""

from arbo_mcp.host.agents.agent_sandbox import Isolation, Probe, SandboxError
from arbo_mcp.host.agents.agent_view import CONFIG_HOMES, AgentView
from arbo_mcp.host.agents.clis import VERIFIED, CliRun, find_cli, missing_cli_message, prepare
from arbo_mcp.host.agents.kinds import (
    AGENTS,
    AgentKind,
    AgentOptions,
    build_launch,
    kind_of,
    own_n_max,
    parse_usage,
    refusal_without_sandbox,
    shell_capable,
)
from arbo_mcp.host.agents.launch import AgentOutcome, Launch, agent_env, kill_group, run_agent, view_for
from arbo_mcp.host.agents.mcp_config import CONFIG_CLIENTS, TOKEN_ENV, ServerSpec, mcp_config
from arbo_mcp.host.agents.names import CLI_AGENTS, COMMAND_PREFIX, NONE, SCRIPTED
from arbo_mcp.host.agents.usage import read_transcript

__all__ = [
    "AGENTS",
    "CLI_AGENTS",
    "COMMAND_PREFIX",
    "CONFIG_CLIENTS",
    "CONFIG_HOMES",
    "NONE",
    "SCRIPTED",
    "TOKEN_ENV",
    "VERIFIED",
    "AgentKind",
    "AgentOptions",
    "AgentOutcome",
    "AgentView",
    "CliRun",
    "Isolation",
    "Launch",
    "Probe",
    "SandboxError",
    "ServerSpec",
    "agent_env",
    "build_launch",
    "find_cli",
    "kill_group",
    "kind_of",
    "mcp_config",
    "missing_cli_message",
    "own_n_max",
    "parse_usage",
    "prepare",
    "read_transcript",
    "refusal_without_sandbox",
    "run_agent",
    "shell_capable",
    "view_for",
]
