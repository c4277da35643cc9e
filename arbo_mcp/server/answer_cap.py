"""A byte cap on every answer: a tool call or resource read whose answer would pass it is refused with a
sentence that says how to ask for less.

Each tool bounds its own answer by its arguments (pages, `max_points`, line ranges), but the bounds
multiply: twenty retrieved candidates of 64 KB code and 32 KB notes each are 2 MB, and their text copy
as much again. So the server measures what it is about to send, structured content and text together,
and refuses past `MAX_ANSWER_BYTES` (a context window holds far less than that anyway). The refusal
names the arguments that make the answer smaller and, where one number sets the size, a value that
fits. `AnswerCap` is a server middleware, so no tool can forget it.
"""

from __future__ import annotations

from typing import Any

import pydantic_core
from mcp.server.context import CallNext, HandlerResult, ServerRequestContext
from mcp.shared.exceptions import MCPError
from mcp_types import INVALID_REQUEST, CallToolResult, TextContent

__all__ = ["HOW_TO_ASK_FOR_LESS", "MAX_ANSWER_BYTES", "AnswerCap", "refusal"]

MAX_ANSWER_BYTES = 1024 * 1024
"""The most bytes of one answer, as JSON: a tool's structured content and its text form together."""

HOW_TO_ASK_FOR_LESS = {
    "get_round": "it holds the round and, under no-observations, the last round's line; read that round's "
    "files with read_file instead",
    "list_rounds": "ask for a smaller `limit` and page with `cursor`",
    "list_candidates": "ask for a smaller `limit` or fewer `fields` (metrics and curves are the large ones), "
    "and page with `cursor`",
    "get_candidate": "read its code with read_file and its curves with get_curves instead",
    "get_curves": "ask for fewer `names` or a smaller `max_points`",
    "get_traceback": "read the candidate's files with read_file instead",
    "get_trajectories": "ask for fewer `episodes`, fewer `fields` or a smaller `max_steps`",
    "retrieve_history": "ask for fewer observations with a smaller `k`",
    "read_file": "ask for a shorter line range with `start_line` and `end_line`",
    "search_files": "ask for a smaller `limit`, a narrower `under` or a more specific `pattern`",
    "list_files": "ask for a smaller `limit` or a narrower `under`, and page with `cursor`",
    "get_lineage": "ask for a smaller `limit` and page with `cursor`",
    "diff": "give a `path` to diff one file at a time",
}
"""Per tool: how to make its answer smaller (tests/test_server_answer_cap.py checks every tool has one)."""

_RESOURCES = {
    "arbo://observations": "read .arbo_history/observations.jsonl with read_file line ranges, or ask "
    "list_rounds and list_candidates",
    "arbo://candidates/": "ask get_curves for fewer curves or a smaller max_points, or read the code with "
    "read_file",
}
_SCALED = {"retrieve_history": ("k", 5), "list_rounds": ("limit", 50), "list_candidates": ("limit", 50)}
_SCALED |= {"get_lineage": ("limit", 200), "search_files": ("limit", 100), "list_files": ("limit", 200)}
_SCALED |= {"get_curves": ("max_points", 100), "get_trajectories": ("max_steps", 200)}
"""Tools whose answer grows with one number (and its default): the refusal proposes a value that fits."""


def _size(result: HandlerResult) -> int:
    if result is None:
        return 0
    if isinstance(result, dict):
        return len(pydantic_core.to_json(result))
    return len(result.model_dump_json(by_alias=True, exclude_none=True))


def refusal(tool: str, arguments: dict[str, Any], size: int, limit: int = MAX_ANSWER_BYTES) -> str:
    """The sentence that refuses `tool`'s answer of `size` bytes and says how to ask for less."""
    how = HOW_TO_ASK_FOR_LESS.get(tool, "ask for less")
    scaled = _SCALED.get(tool)
    if scaled is not None:
        name, default = scaled
        given = arguments.get(name, default)
        if isinstance(given, int) and not isinstance(given, bool) and given > 1:
            fits = max(1, int(given * limit / size * 0.9))
            how += f" ({name}={fits} would fit)"
    return (
        f"{tool}'s answer would be {size / 2**20:.1f} MB, over the {limit / 2**20:.0f} MB one answer may "
        f"hold: {how}."
    )


class AnswerCap:
    """Middleware: refuse a tool answer or a resource over `limit` bytes with how to ask for less."""

    def __init__(self, limit: int = MAX_ANSWER_BYTES):
        self.limit = limit

    async def __call__(self, ctx: ServerRequestContext[Any, Any], call_next: CallNext) -> HandlerResult:
        result = await call_next(ctx)
        if ctx.method not in ("tools/call", "resources/read") or not isinstance(ctx.params, dict):
            return result
        if isinstance(result, CallToolResult) and result.is_error:
            return result
        size = _size(result)
        if size <= self.limit:
            return result
        if ctx.method == "resources/read":
            uri = str(ctx.params.get("uri", ""))
            how = next((h for prefix, h in _RESOURCES.items() if uri.startswith(prefix)), "use the tools")
            raise MCPError(
                code=INVALID_REQUEST,
                message=f"{uri[:80]} would be {size / 2**20:.1f} MB, over the {self.limit / 2**20:.0f} MB one "
                f"answer may hold: {how}.",
            )
        arguments = ctx.params.get("arguments") or {}
        text = refusal(
            str(ctx.params.get("name")), arguments if isinstance(arguments, dict) else {}, size, self.limit
        )
        return CallToolResult(content=[TextContent(type="text", text=text)], is_error=True)
