"""Advertised schemas and answers in as few bytes as say the same: every agent pays them again each round.

`tools/list` is what a fresh agent reads before its first call, and a per-round agent is fresh every
round, so its size is paid once per round of the search. Pydantic's schemas say a few things twice
(a `title` beside every property name, `anyOf: [{type: X}, {type: null}]` for an optional X, a null
default beside a property that is not required) and the docstrings carry their source indentation.
`compact_tools` rewrites every registered tool's schemas and description without those. An answer's
advertised schema is its shape (types, enums, bounds, nested types): what each field means is in the
tool's description where it is not in the field's name, and docs/mcp-server.md lists every field of
every type with its description, from the models themselves; `required` (every field of an answer is
always present) and `additionalProperties` go too. An argument keeps its description: it is what a
call is written from. The SDK reads both schemas live (`FuncMetadata.output_schema`,
`Tool.parameters`), validates arguments with the argument model and answers with the output model,
never with these dicts.

`as_result` is the other half: a tool's structured answer goes out with its text form (the MCP rule
for clients that read only text) as compact JSON rather than the SDK's indented copy, which doubles
the bytes of every answer once its newlines and quotes are escaped.
"""

from __future__ import annotations

import functools
from collections.abc import Awaitable, Callable
from typing import Any

from mcp.server.mcpserver import MCPServer
from mcp_types import CallToolResult, TextContent
from pydantic import BaseModel

__all__ = ["as_result", "compact", "compact_answer", "compact_tools"]


def compact(schema: Any, *, naming: bool = False) -> Any:
    """`schema` without titles, with optional scalars as type lists and descriptions on one line.

    `naming` is True for a mapping whose keys are names (`properties`, `$defs`), never keywords."""
    if isinstance(schema, list):
        return [compact(item) for item in schema]
    if not isinstance(schema, dict):
        return schema
    out: dict[str, Any] = {}
    for key, value in schema.items():
        if not naming and key == "title" and isinstance(value, str):
            continue
        if not naming and key == "description" and isinstance(value, str):
            out[key] = " ".join(value.split())
            continue
        out[key] = compact(value, naming=not naming and key in ("properties", "$defs"))
    options = out.get("anyOf")
    if not naming and isinstance(options, list) and len(options) == 2 and {"type": "null"} in options:
        (other,) = [o for o in options if o != {"type": "null"}]
        if isinstance(other.get("type"), str) and "$ref" not in other and "const" not in other:
            del out["anyOf"]
            out = {**other, **out, "type": [other["type"], "null"]}
            if "enum" in other:  # `enum` constrains every type: null joins the values
                out["enum"] = [*other["enum"], None]
    if not naming and "default" in out and out["default"] is None:
        del out["default"]  # an argument left out is null: not being required says so
    return out


def compact_answer(schema: dict[str, Any]) -> dict[str, Any]:
    """An answer's schema compacted to its shape."""
    return _without(compact(schema), ("description", "required", "additionalProperties"))


def _without(schema: Any, keys: tuple[str, ...], naming: bool = False) -> Any:
    if isinstance(schema, list):
        return [_without(item, keys) for item in schema]
    if not isinstance(schema, dict):
        return schema
    return {
        k: _without(v, keys, not naming and k in ("properties", "$defs"))
        for k, v in schema.items()
        if naming or k not in keys
    }


def compact_tools(server: MCPServer) -> None:
    """Rewrite every registered tool's schemas and description compactly (the same constraints)."""
    for tool in server._tool_manager.list_tools():
        tool.parameters = compact(tool.parameters)
        if tool.fn_metadata.output_schema is not None:
            tool.fn_metadata.output_schema = compact_answer(tool.fn_metadata.output_schema)
        if tool.description:
            tool.description = " ".join(tool.description.split())


def as_result(fn: Callable[..., Awaitable[BaseModel]]) -> Callable[..., Awaitable[CallToolResult]]:
    """Wrap a tool whose answer is a model: the same structured content, its text form compact JSON."""

    @functools.wraps(fn)
    async def call(*args: Any, **kwargs: Any) -> CallToolResult:
        answer = await fn(*args, **kwargs)
        # As the SDK dumps it (a NaN stays a float until the wire writes it as null), and its text as
        # the wire will hold it.
        content = answer.model_dump(mode="json")
        text = answer.model_dump_json()
        return CallToolResult(content=[TextContent(type="text", text=text)], structured_content=content)

    return call
