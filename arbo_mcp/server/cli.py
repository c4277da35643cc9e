"""`arbo-mcp --run RUN [--history H] [--schedule S] [--http HOST:PORT]`: serve one run to an agent over
stdio or streamable HTTP.

The variant (which tools, resources and prompt texts are served) comes from the flags the host puts on
this command line, else from the run's run.toml; never from the workspace. A flag that contradicts a
readable run.toml is refused rather than obeyed, so a server cannot be started with more than its run
allows by mistake.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import anyio

from arbo_mcp.server.app import build_server
from arbo_mcp.server.http import TOKEN_ENV, is_loopback, new_token, serve_http
from arbo_mcp.server.state import ServerSettings
from arbo_mcp.workspace import RunLayout
from arbo_mcp.workspace.variants import HISTORIES, SCHEDULES, Variant, VariantError, read_variant

DEFAULT_HOST = "127.0.0.1"


def parse_address(text: str) -> tuple[str, int]:
    """`HOST:PORT`, `:PORT` or `PORT` (host 127.0.0.1); `[::1]:PORT` for IPv6."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or DEFAULT_HOST
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with a port from 0 to 65535, got {text!r}")
    return host, int(port)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arbo-mcp", description="Serve one arbo run's workspace to an agent over MCP."
    )
    parser.add_argument("--run", required=True, type=Path, help="the run directory, runs/<run-id>/")
    parser.add_argument(
        "--history",
        choices=HISTORIES,
        help="the run's history variant (default: what run.toml says, else full)",
    )
    parser.add_argument(
        "--schedule",
        choices=SCHEDULES,
        help="the run's schedule variant (default: what run.toml says, else alternating)",
    )
    parser.add_argument(
        "--http",
        metavar="HOST:PORT",
        type=parse_address,
        help="serve streamable HTTP at http://HOST:PORT/mcp instead of stdio (host defaults to 127.0.0.1)",
    )
    parser.add_argument(
        "--token",
        help=f"refused: a command line is readable by every local user; the bearer token HTTP clients must "
        f"send is read from ${TOKEN_ENV} (else a new one is made and printed once)",
    )
    parser.add_argument(
        "--allowed-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="a browser Origin to accept besides the served address itself, e.g. http://localhost:6274; repeat",
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow --http on a non-loopback address (anyone who can reach it and has the token gets in)",
    )
    return parser


def served_variant(run: Path, history: str | None, schedule: str | None) -> Variant:
    """The variant to serve: the flags, else run.toml, else the full method; a flag must agree with a
    readable run.toml."""
    recorded = read_variant(RunLayout(run).run_toml)
    base = recorded or Variant()
    variant = Variant(history=history or base.history, schedule=schedule or base.schedule)
    if recorded is not None and variant != recorded:
        raise VariantError(
            f"{run}/run.toml records {recorded.label()}, but this server was asked for {variant.label()}: "
            "serve a run with the switches it was created with (omit --history and --schedule)"
        )
    return variant


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    run = args.run.resolve()
    if not (run / "workspace").is_dir():
        print(f"arbo-mcp: {run} is not a run directory (it has no workspace/)", file=sys.stderr)
        return 2
    try:
        variant = served_variant(run, args.history, args.schedule)
    except VariantError as error:
        print(f"arbo-mcp: {error}", file=sys.stderr)
        return 2
    server = build_server(ServerSettings(run=run, variant=variant))
    if args.http is None:
        anyio.run(server.run_stdio_async)
        return 0
    host, port = args.http
    if not is_loopback(host) and not args.allow_remote:
        print(
            f"arbo-mcp: refusing to serve on {host}, which is not a loopback address: the workspace would be "
            "open to the network behind one token; pass --allow-remote to do it anyway",
            file=sys.stderr,
        )
        return 2
    if args.token is not None:
        print(
            f"arbo-mcp: --token would leave the token in /proc/<pid>/cmdline, which every local user can "
            f"read: export it as ${TOKEN_ENV} instead (or use `arbo serve --token-file FILE`)",
            file=sys.stderr,
        )
        return 2
    token = os.environ.get(TOKEN_ENV)
    if not token:
        token = new_token()
        url_host = f"[{host}]" if ":" in host else host
        print(
            f"arbo-mcp: serving http://{url_host}:{port}/mcp; clients must send 'Authorization: Bearer "
            f"{token}' (set ${TOKEN_ENV} to choose the token)",
            file=sys.stderr,
            flush=True,
        )
    anyio.run(serve_http, server, host, port, token, args.allowed_origin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
