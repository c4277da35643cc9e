"""The usage line of the OpenAI-compatible loop: what one run spent, printed as the last line of its
stdout and read back by the host from the round's saved transcript (the line's format, and why it
cannot be forged, are `arbo_mcp.shared.usage_line`'s).

This module imports only the standard library, pydantic and that shared leaf, so reading a transcript
never loads the OpenAI client.
"""

from __future__ import annotations

from typing import Literal

from pydantic import ConfigDict, Field

from arbo_mcp.shared.usage_line import LOOP_USAGE_KEY, UsageLine

__all__ = ["USAGE_KEY", "Stop", "Usage", "parse_usage"]

USAGE_KEY = LOOP_USAGE_KEY

Stop = Literal["committed", "max_turns", "no_tool_call", "api_error", "mcp_error"]
"""Why the loop ended: `commit_round` succeeded; the turn budget ran out; the model answered twice in a
row without a tool call; the Chat Completions endpoint failed past its retries; the MCP session broke."""


class Usage(UsageLine):
    """Tokens and turns one agent run spent on its round."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    key = USAGE_KEY

    turns: int = Field(ge=0, description="Completions the endpoint returned.")
    stop: Stop = Field(description="Why the loop ended.")


def parse_usage(transcript: str) -> Usage | None:
    """The usage of the agent run whose stdout (and stderr) `transcript` holds, or None if it printed none."""
    return Usage.parse(transcript)
