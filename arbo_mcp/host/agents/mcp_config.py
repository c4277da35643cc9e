"""The MCP client configs that point an agent at one run's server: JSON for most clients, TOML for Codex.

Each entry names the arbo server of that run only (never the user's other servers). Over HTTP the bearer
token stays out of the file: each client is told which environment variable to read it from.
"""

from __future__ import annotations

import json
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

SERVER_NAME = "arbo"
CONFIG_CLIENTS = ("claude", "codex", "gemini", "cursor", "vscode")
TOKEN_ENV = "ARBO_MCP_TOKEN"


@dataclass(frozen=True)
class ServerSpec:
    """How a client reaches one run's MCP server: a stdio command, or a streamable HTTP URL."""

    command: list[str] = field(default_factory=list)
    url: str | None = None
    token_env: str = TOKEN_ENV
    """Environment variable holding the HTTP bearer token (the value is never written into a config)."""

    @classmethod
    def stdio(cls, run: Path, python: str = sys.executable, flags: Sequence[str] = ()) -> ServerSpec:
        """The server itself: for agents the host already runs in the sandbox. `flags` are the run's
        switches (`--history H --schedule S`): the host always passes them, since a server in the
        sandbox cannot read run.toml."""
        return cls(command=[python, "-m", "arbo_mcp.server.cli", *flags, "--run", str(run)])

    @classmethod
    def sandboxed(cls, run: Path, python: str = sys.executable) -> ServerSpec:
        """`arbo serve`, which starts the server in the sandbox: for clients the host did not start."""
        return cls(command=[python, "-m", "arbo_mcp.cli", "serve", "--run", str(run)])

    @property
    def shell_command(self) -> str:
        return shlex.join(self.command)


def mcp_config(client: str, server: ServerSpec) -> str:
    """The snippet `client` expects, ready to paste: JSON for most, TOML for Codex."""
    if client not in CONFIG_CLIENTS:
        raise ValueError(f"unknown client {client!r}: choose one of {', '.join(CONFIG_CLIENTS)}")
    if client == "codex":
        return _codex_toml(server)
    if client == "vscode":
        return json.dumps({"servers": {SERVER_NAME: _vscode_entry(server)}}, indent=2) + "\n"
    return json.dumps({"mcpServers": {SERVER_NAME: _json_entry(client, server)}}, indent=2) + "\n"


def _json_entry(client: str, server: ServerSpec) -> dict:
    if server.url is None:
        entry: dict = {"command": server.command[0], "args": server.command[1:]}
        if client == "claude":
            entry = {"type": "stdio", **entry}
        if client == "gemini":
            entry["trust"] = True  # no confirmation per tool call: a headless run has nobody to ask
        return entry
    # Each client has its own way to read a variable inside a config; the token itself stays out of it.
    if client == "claude":
        header = f"Bearer ${{{server.token_env}}}"
        return {"type": "http", "url": server.url, "headers": {"Authorization": header}}
    if client == "gemini":
        header = f"Bearer ${server.token_env}"
        return {"httpUrl": server.url, "headers": {"Authorization": header}, "trust": True}
    header = f"Bearer ${{env:{server.token_env}}}"  # cursor
    return {"url": server.url, "headers": {"Authorization": header}}


def _vscode_entry(server: ServerSpec) -> dict:
    if server.url is None:
        return {"type": "stdio", "command": server.command[0], "args": server.command[1:]}
    header = f"Bearer ${{env:{server.token_env}}}"
    return {"type": "http", "url": server.url, "headers": {"Authorization": header}}


def _codex_toml(server: ServerSpec) -> str:
    lines = [f"[mcp_servers.{SERVER_NAME}]"]
    if server.url is None:
        lines += [f"command = {json.dumps(server.command[0])}", f"args = {json.dumps(server.command[1:])}"]
    else:
        lines += [f"url = {json.dumps(server.url)}", f"bearer_token_env_var = {json.dumps(server.token_env)}"]
    # A headless `codex exec` cancels every MCP call that would ask for approval.
    lines += ['default_tools_approval_mode = "approve"', "startup_timeout_sec = 60"]
    return "\n".join(lines) + "\n"
