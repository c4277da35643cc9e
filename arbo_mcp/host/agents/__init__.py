"""Agent launch, host side: which program plays a round, its flags and config files, its sandbox, and
the tokens it reports. The proposers themselves (MCP clients) live in `clients/`."""

from arbo_mcp.host.agents.agent_sandbox import Isolation, Probe, SandboxError
from arbo_mcp.host.agents.agent_view import CONFIG_HOMES, AgentView
from arbo_mcp.host.agents.clis import CLI_AGENTS, VERIFIED, find_cli, missing_cli_message, prepare
from arbo_mcp.host.agents.kinds import build_launch, shell_capable
from arbo_mcp.host.agents.launch import AgentOutcome, Launch, agent_env, kill_group, run_agent
from arbo_mcp.host.agents.mcp_config import CONFIG_CLIENTS, TOKEN_ENV, ServerSpec, mcp_config
from arbo_mcp.host.agents.usage import Usage, parse_usage

__all__ = [
    "CLI_AGENTS",
    "CONFIG_CLIENTS",
    "CONFIG_HOMES",
    "TOKEN_ENV",
    "VERIFIED",
    "AgentOutcome",
    "AgentView",
    "Isolation",
    "Launch",
    "Probe",
    "SandboxError",
    "ServerSpec",
    "Usage",
    "agent_env",
    "build_launch",
    "find_cli",
    "kill_group",
    "mcp_config",
    "missing_cli_message",
    "parse_usage",
    "prepare",
    "run_agent",
    "shell_capable",
]
