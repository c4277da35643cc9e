"""`arbo serve` (the MCP server alone, for persistent agents) and `arbo mcp-config` (client snippets).

`arbo serve` runs the server in the agent sandbox: it sees the run's workspace and nothing else of the
run (it never needed `host/`), a fresh empty HOME, and of your environment only what any program needs
and the token's variable. The stdio entries `arbo mcp-config` prints start the server the same way.
"""

from __future__ import annotations

import os
from pathlib import Path

import click

from arbo_mcp.cli.run_dir import RunDir
from arbo_mcp.host.agents import (
    CONFIG_CLIENTS,
    TOKEN_ENV,
    AgentView,
    ServerSpec,
    agent_env,
    agent_sandbox,
    mcp_config,
)
from arbo_mcp.workspace import RunLayout
from arbo_mcp.workspace.variants import Variant, VariantError, read_variant

RUN_HELP = "The run's directory, or its id under runs/."


def _server(root: Path) -> ServerSpec:
    """The run's stdio server with the switches its run.toml records on its command line (in the
    sandbox the server cannot read run.toml: the host reads it here)."""
    try:
        variant = read_variant(RunLayout(root).run_toml) or Variant()
    except VariantError as exc:
        raise click.BadParameter(str(exc), param_hint="--run") from None
    return ServerSpec.stdio(root, flags=variant.server_flags())


@click.command("serve")
@click.option("--run", "run", required=True, type=RunDir(marker="workspace"), help=RUN_HELP)
@click.option("--http", "address", metavar="HOST:PORT", help="Serve streamable HTTP (else stdio).")
@click.option("--token", help=f"Bearer token for HTTP clients [default: ${TOKEN_ENV}, else generated].")
@click.option("--allowed-origin", multiple=True, metavar="ORIGIN", help="A browser Origin to accept; repeat.")
@click.option("--allow-remote", is_flag=True, help="Allow a non-loopback HTTP address.")
@click.option(
    "--sandbox",
    "choice",
    type=click.Choice(["auto", "bwrap", "none"]),
    default="auto",
    show_default=True,
    help="Run the server in the bubblewrap sandbox (the workspace only, never host/).",
)
def serve(
    run: Path,
    address: str | None,
    token: str | None,
    allowed_origin: tuple[str, ...],
    allow_remote: bool,
    choice: str,
):
    """Serve a run's workspace over MCP; pair with `arbo run --agent none` for a persistent agent."""
    root = run.resolve()
    argv = [*_server(root).command]
    if address:
        argv += ["--http", address]
    if token:
        argv += ["--token", token]
    for origin in allowed_origin:
        argv += ["--allowed-origin", origin]
    if allow_remote:
        argv.append("--allow-remote")
    try:
        found = agent_sandbox.resolve(choice)
    except agent_sandbox.SandboxError as exc:
        raise click.BadParameter(str(exc), param_hint="--sandbox") from None
    # What any program needs and the token's variable; nothing else of your environment.
    env = agent_env(dict(os.environ), [TOKEN_ENV], {})
    if found.isolation == "bwrap":
        workspace = root / "workspace"
        home = Path(env["HOME"]) if os.path.isabs(env.get("HOME", "")) else None  # fresh and empty
        view = AgentView(run_root=root, workspace=workspace, home=home)
        argv = agent_sandbox.wrap(argv, view, cwd=workspace)
    else:
        click.echo(
            f"arbo serve: no sandbox ({found.reason}): the server runs with your access to host/", err=True
        )
    # The server starts in a fresh interpreter: nothing the `arbo` command imported comes with it.
    os.execve(argv[0], argv, env)


@click.command("mcp-config")
@click.option("--client", required=True, type=click.Choice(CONFIG_CLIENTS))
@click.option("--run", "run", required=True, type=RunDir(marker="workspace"), help=RUN_HELP)
@click.option("--http", "url", metavar="URL", help="The URL of a running `arbo serve --http` (else stdio).")
@click.option(
    "--token-env",
    default=TOKEN_ENV,
    show_default=True,
    help="Variable the client reads the bearer token from (the token is never printed into the config).",
)
def mcp_config_command(client: str, run: Path, url: str | None, token_env: str) -> None:
    """Print the MCP server entry CLIENT expects for RUN, ready to paste (JSON, or TOML for codex)."""
    root = run.resolve()
    spec = ServerSpec(url=url, token_env=token_env) if url else ServerSpec.sandboxed(root)
    click.echo(mcp_config(client, spec), nl=False)
