"""Registering only the tools a run's variant serves: `Variant.tools` is the one list of names. Every tool
answers with its structured content and that content's compact JSON as its text (`schemas.as_result`)."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, TypeVar

from mcp.server.mcpserver import MCPServer
from mcp_types import ToolAnnotations

from arbo_mcp.server.schemas import as_result
from arbo_mcp.workspace.variants import Variant

_F = TypeVar("_F", bound=Callable[..., Any])


def summary(manual: str) -> str:
    """What `tools/list` says of a tool: the first paragraph of its manual (the docstring, or the
    description given), on one line. The rest is for docs/mcp-server.md, which prints the whole manual."""
    return " ".join(manual.split("\n\n", 1)[0].split())


def tool_registrar(server: MCPServer, variant: Variant) -> Callable[..., Callable[[_F], _F]]:
    """A stand-in for `server.tool` that registers a tool only if `variant` serves its name.

    `when=False` skips one of two implementations of the same tool (`name=` then gives the tool's
    name): the schedule `none` has its own `checkout` and `merge`, the history `no-belief` its own
    `commit_round`. The registered function's `__doc__` is the tool's whole manual (`summary` is what
    `tools/list` advertises).
    """

    def tool(
        *,
        annotations: ToolAnnotations,
        name: str | None = None,
        description: str | None = None,
        when: bool = True,
    ) -> Callable[[_F], _F]:
        def register(fn: _F) -> _F:
            tool_name = name or fn.__name__
            if when and tool_name in variant.tools:
                manual = description or inspect.getdoc(fn) or ""
                wrapped = as_result(fn)
                wrapped.__doc__ = manual
                server.tool(name=tool_name, description=summary(manual), annotations=annotations)(wrapped)
            return fn

        return register

    return tool
