"""What a baseline spends, counted by the role of each call, and the usage line it prints last.

Roles: `propose` (a new candidate from a selection), `repair` (another try after an output that could
not be used: no code, a patch that does not apply, a refused file, a crash), `align` (RF-Agent's
thought alignment), `verify` (RF-Agent's self-verification), `judge` (ShinkaEvolve's novelty judge),
`critic` (R*'s critic functions), `embed` (ShinkaEvolve's embeddings; a local embedding counts its
calls and spends no tokens).

The usage line's format, and why it cannot be forged, are `arbo_mcp.shared.usage_line`'s. This module
imports only the standard library, pydantic and that shared leaf, so reading a transcript never loads
the OpenAI client.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from arbo_mcp.shared.usage_line import BASELINE_USAGE_KEY, UsageLine

__all__ = ["ROLES", "USAGE_KEY", "Role", "RoleUsage", "Stop", "Usage", "parse_usage"]

USAGE_KEY = BASELINE_USAGE_KEY
ROLES = ("propose", "repair", "align", "verify", "judge", "critic", "embed")
Role = Literal["propose", "repair", "align", "verify", "judge", "critic", "embed"]

Stop = Literal["committed", "no_candidate", "refused", "api_error", "mcp_error"]
"""Why the round's run ended: committed; no usable candidate came out of the model; the server does not
serve what the method needs (or the round is not proposing); the endpoint failed past its retries; the
MCP session broke."""


class RoleUsage(BaseModel):
    """Calls and tokens of one role."""

    model_config = ConfigDict(extra="forbid")

    requests: int = Field(0, ge=0, description="HTTP requests answered (an `n`-sample request is one).")
    completions: int = Field(
        0, ge=0, description="Completions (or embedded texts) returned: the calls per candidate."
    )
    prompt_tokens: int | None = Field(
        0, ge=0, description="Prompt tokens; None if any answer left usage out."
    )
    completion_tokens: int | None = Field(0, ge=0, description="Completion tokens; None as above.")

    def add(self, completions: int, prompt: int | None, completion: int | None) -> None:
        self.requests += 1
        self.completions += completions
        self.prompt_tokens = (
            None if prompt is None or self.prompt_tokens is None else self.prompt_tokens + prompt
        )
        self.completion_tokens = (
            None
            if completion is None or self.completion_tokens is None
            else self.completion_tokens + completion
        )


class Usage(UsageLine):
    """One round's run of a baseline: tokens in all (over every role), calls by role, and why it ended."""

    model_config = ConfigDict(extra="forbid")
    key = USAGE_KEY

    candidates: int = Field(ge=0, description="Candidates committed this round.")
    roles: dict[Role, RoleUsage] = Field(description="Calls and tokens by role; roles never used are absent.")
    stop: Stop = Field(description="Why the run ended.")

    @classmethod
    def of(cls, roles: dict[Role, RoleUsage], candidates: int, stop: Stop) -> Usage:
        used = {role: tally for role, tally in roles.items() if tally.requests}
        return cls(
            prompt_tokens=_total(t.prompt_tokens for t in used.values()),
            completion_tokens=_total(t.completion_tokens for t in used.values()),
            candidates=candidates,
            roles=used,
            stop=stop,
        )


def _total(values) -> int | None:
    total = 0
    for value in values:
        if value is None:
            return None
        total += value
    return total


def parse_usage(transcript: str) -> Usage | None:
    """The usage of the run whose output `transcript` holds, or None if it printed none."""
    return Usage.parse(transcript)
