"""Baseline proposers: Eureka, REvolve, RF-Agent, R* and ShinkaEvolve on one LLM core, each a fixed
selection rule and expansion operators over its own state, playing rounds through the MCP server like
any other agent (`arbo run --agent baseline:<name>`; `python -m clients.baselines` for one round).

The package root imports only what the host needs to register and launch a baseline (the method names,
their settings, the command line); the LLM client and the methods load in the proposer's own process.
The host reads a run's tokens from its usage line (`usage.py`) with the shared reader, not from here.
"""

from __future__ import annotations

import sys
from pathlib import Path

from clients.baselines.errors import SettingsError
from clients.baselines.settings import METHODS, MethodSettings, parse_settings

__all__ = [
    "METHODS",
    "PREFIX",
    "STATE_DIR",
    "MethodSettings",
    "SettingsError",
    "launch_argv",
    "method_of",
    "parse_settings",
]

PREFIX = "baseline:"
STATE_DIR = "proposer"
"""The baseline's private folder under the run directory: beside workspace/ and host/, in neither."""


def method_of(agent: str) -> str | None:
    """The method of an `--agent baseline:<name>`, or None for any other agent."""
    return agent[len(PREFIX) :] if agent.startswith(PREFIX) else None


def launch_argv(
    agent: str,
    run_root: Path,
    *,
    base_url: str,
    model: str,
    api_key_env: str,
    seed: int,
    settings: list[str],
    server_command: str | None = None,
) -> list[str]:
    """The command line of one round of `agent` (a `baseline:<name>`) on the run at `run_root`;
    `server_command` starts the run's MCP server (with the run's switches), else the default server."""
    method = method_of(agent)
    if method not in METHODS:
        raise ValueError(
            f"{agent!r} names no baseline: choose one of {', '.join(PREFIX + m for m in METHODS)}"
        )
    argv = [sys.executable, "-m", "clients.baselines", "--method", method, "--run", str(run_root)]
    argv += ["--state-dir", str(Path(run_root) / STATE_DIR), "--base-url", base_url, "--model", model]
    argv += ["--api-key-env", api_key_env, "--seed", str(seed)]
    for item in settings:
        argv += ["--set", item]
    if server_command is not None:
        argv += ["--server-command", server_command]
    return argv
