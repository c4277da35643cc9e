"""`python -m clients.openai_agent --run RUN --base-url URL --model NAME [options]`: one round proposed by
any model behind a Chat Completions endpoint, over the run's MCP server.

The round prompt comes on stdin (the host renders it); with nothing on stdin the loop asks the server
for the one prompt it offers (`reward_design`), found with `list_prompts`: this client knows the server
by its MCP surface alone. The last line on stdout is the usage line (see usage.py). Exit status:
0 when the round was committed, 1 when the loop ended without a commit, 2 when it could not start.

With `--session` (the host's launch under the schedule `none`) it plays every round of the search in
one conversation, printing the usage line so far after each round, and exits 0 when the run is done.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import anyio
from mcp import Client

from clients.openai_agent import preflight
from clients.openai_agent.loop import Settings, TranscriptLog, chat_client, run_round, run_session
from clients.openai_agent.usage import Usage
from clients.stdio import SERVER_COMMAND_HELP, server_parameters

PROG = "clients.openai_agent"


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"python -m {PROG}",
        description="Propose one round with a tool-calling model behind any OpenAI-compatible "
        "Chat Completions endpoint, over the run's MCP server. The round prompt is read from stdin.",
    )
    parser.add_argument("--run", required=True, type=Path, help="the run directory, runs/<run-id>/")
    parser.add_argument(
        "--base-url", required=True, help="the endpoint's base URL, e.g. http://127.0.0.1:8000/v1"
    )
    parser.add_argument("--model", required=True, help="the model name the endpoint serves")
    parser.add_argument(
        "--api-key-env",
        default="OPENAI_API_KEY",
        metavar="VAR",
        help="the environment variable that holds the API key (default OPENAI_API_KEY); the key itself "
        "is never taken from the command line",
    )
    parser.add_argument("--temperature", type=float, default=0.7, help="sampling temperature (default 0.7)")
    parser.add_argument(
        "--max-turns", type=int, default=40, help="most completions in the round (default 40)"
    )
    parser.add_argument(
        "--write-by-turn",
        type=int,
        help="the turn by which a candidate must be written; the model is told, and reminded once if it "
        "has not (default: half of --max-turns)",
    )
    parser.add_argument(
        "--max-tokens", type=int, help="cap on each completion's tokens (default: the endpoint's)"
    )
    parser.add_argument(
        "--max-retries",
        type=int,
        default=5,
        help="retries of a request refused with 408, 409, 429 or 5xx or cut off, with exponential "
        "back-off from 0.5 s (capped at 8 s) or the server's Retry-After up to 2 minutes (default 5)",
    )
    parser.add_argument(
        "--request-timeout", type=float, default=600.0, help="seconds one completion may take (default 600)"
    )
    parser.add_argument("--server-command", help=SERVER_COMMAND_HELP)
    parser.add_argument(
        "--session",
        action="store_true",
        help="play every round of the search in one conversation, until the run is done",
    )
    return parser


def _settings(args: argparse.Namespace) -> Settings:
    return Settings(
        model=args.model,
        temperature=args.temperature,
        max_turns=args.max_turns,
        write_by_turn=args.write_by_turn,
        max_tokens=args.max_tokens,
    )


def _read_stdin() -> str:
    if sys.stdin is None or sys.stdin.isatty():
        return ""
    return sys.stdin.read()


async def _propose(args: argparse.Namespace, settings: Settings, key: str, prompt: str) -> Usage | None:
    log = TranscriptLog(sys.stderr)
    run = args.run.resolve()
    chat = chat_client(
        args.base_url, key, max_retries=args.max_retries, timeout=args.request_timeout, log=log
    )
    usage = None
    try:
        async with Client(server_parameters(run, args.server_command)) as mcp:
            if not prompt.strip():
                prompt = await _server_prompt(mcp, log)
            if args.session:
                usage = await run_session(mcp, chat, settings, prompt, log, _print_usage)
            else:
                usage = await run_round(mcp, chat, settings, prompt, log)
    except Exception as error:  # the server did not start, refused the prompt, or failed on shutdown
        log.note(f"could not work with the MCP server of {run}: {error!r}")
    finally:
        await chat.close()
    # Tokens already spent are reported even if the session broke on the way out.
    return usage


async def _server_prompt(mcp: Client, log: TranscriptLog) -> str:
    # The round prompt, from the server: the one prompt it offers.
    offered = [p.name for p in (await mcp.list_prompts()).prompts]
    if len(offered) != 1:
        raise RuntimeError(
            f"the server offers the prompts {offered}, not the one round prompt this client reads"
        )
    fetched = await mcp.get_prompt(offered[0])
    log.note(f"no prompt on stdin: using the server's {offered[0]} prompt")
    return "\n\n".join(getattr(m.content, "text", "") for m in fetched.messages)


def _print_usage(usage: Usage) -> None:
    print(usage.line(), flush=True)


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    try:
        settings = _settings(args)
    except ValueError as error:
        print(f"{PROG}: {error}", file=sys.stderr)
        return 2
    if args.max_retries < 0:
        print(f"{PROG}: --max-retries cannot be negative", file=sys.stderr)
        return 2
    key = preflight.api_key(PROG, args.api_key_env)
    if key is None or not preflight.is_run_dir(PROG, args.run):
        return 2
    preflight.log_sdk_retries("openai_agent")
    usage = anyio.run(_propose, args, settings, key, _read_stdin())
    sys.stderr.flush()
    if usage is None:
        return 2
    print(usage.line(), flush=True)
    return 0 if usage.stop == "committed" else 1


if __name__ == "__main__":
    sys.exit(main())
