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
@click.option(
    "--token-file",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Read the bearer token HTTP clients must send from this file (its first line; readable by you "
    f"alone) [default: ${TOKEN_ENV}, else a new one, printed once].",
)
@click.option(
    "--token-env",
    metavar="NAME",
    help=f"Read the bearer token from the environment variable NAME [default: {TOKEN_ENV}].",
)
@click.option(
    "--token", "argv_token", hidden=True, help="Refused: the token would show in /proc/PID/cmdline."
)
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
    token_file: Path | None,
    token_env: str | None,
    argv_token: str | None,
    allowed_origin: tuple[str, ...],
    allow_remote: bool,
    choice: str,
):
    """Serve a run's workspace over MCP; pair with `arbo run --agent none` for a persistent agent.

    Over HTTP the bearer token is read from a file (--token-file) or the environment (--token-env,
    default $ARBO_MCP_TOKEN) and handed to the server in its environment: never on a command line,
    which every local user can read (/proc/PID/cmdline).
    """
    root = run.resolve()
    if argv_token is not None:
        raise click.BadParameter(
            "a token on the command line is readable by every user of this machine (ps, /proc/PID/cmdline): "
            f"put it in a file only you can read and give --token-file FILE, or set ${TOKEN_ENV} (or "
            "--token-env NAME)",
            param_hint="--token",
        )
    # What any program needs and the token's variable; nothing else of your environment.
    env = agent_env(dict(os.environ), [TOKEN_ENV], {})
    token = _token(token_file, token_env)
    if token is not None:
        env[TOKEN_ENV] = token  # the server reads it there (arbo_mcp/server/cli.py)
    argv = [*_server(root).command]
    if address:
        argv += ["--http", address]
    for origin in allowed_origin:
        argv += ["--allowed-origin", origin]
    if allow_remote:
        argv.append("--allow-remote")
    try:
        found = agent_sandbox.resolve(choice)
    except agent_sandbox.SandboxError as exc:
        raise click.BadParameter(str(exc), param_hint="--sandbox") from None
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


TOKEN_FILE_MAX = 4096


def _token(token_file: Path | None, token_env: str | None) -> str | None:
    """The token from --token-file or --token-env, or None to let the server take $ARBO_MCP_TOKEN or make one."""
    if token_file is not None and token_env is not None:
        raise click.BadParameter("give --token-file or --token-env, not both", param_hint="--token-file")
    if token_env is not None:
        token = os.environ.get(token_env)
        if not token:
            raise click.BadParameter(
                f"${token_env} is not set (or empty): export the token in it first", param_hint="--token-env"
            )
        return _checked(token.strip(), f"${token_env}", "--token-env")
    if token_file is None:
        return None
    try:
        info = token_file.stat()
        with token_file.open("rb") as f:
            data = f.read(TOKEN_FILE_MAX + 1)
    except OSError as exc:
        raise click.BadParameter(
            f"cannot read {token_file}: {exc.strerror or exc}", param_hint="--token-file"
        ) from None
    if info.st_mode & 0o077:
        raise click.BadParameter(
            f"{token_file} can be read by other users (mode {info.st_mode & 0o777:o}): `chmod 600 {token_file}`",
            param_hint="--token-file",
        )
    if len(data) > TOKEN_FILE_MAX:
        raise click.BadParameter(
            f"{token_file} is larger than {TOKEN_FILE_MAX} bytes: it holds the token alone, on its first line",
            param_hint="--token-file",
        )
    try:
        first = data.decode().splitlines()[0] if data.strip() else ""
    except UnicodeDecodeError:
        raise click.BadParameter(f"{token_file} is not text", param_hint="--token-file") from None
    return _checked(first.strip(), str(token_file), "--token-file")


def _checked(token: str, where: str, hint: str) -> str:
    if not token or not token.isprintable() or any(c.isspace() for c in token):
        raise click.BadParameter(
            f"{where} holds no usable token: one line of printable characters, no spaces", param_hint=hint
        )
    return token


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
