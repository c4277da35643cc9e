"""The token-usage line: what a built-in proposer spent, printed as the last line of its stdout, and read
back by the host from the round's saved transcript.

```
 proposer (clients/openai_agent, clients/baselines)          host (arbo_mcp/host/agents)
   print(Usage(...).line())  ──stdout──▶ host/logs/round_NNN.log ──▶ read_tokens(transcript, key)
   {"<key>": {"prompt_tokens": 1200, "completion_tokens": 340, ...}}        -> TokenUsage | None
```

A line is one JSON object with one key, the proposer's (`LOOP_USAGE_KEY`, `BASELINE_USAGE_KEY`), whose
value holds the tokens and whatever else that proposer reports (its turns, its calls by role, why it
stopped): each proposer subclasses `UsageLine` with its own fields. Only a line that starts with the
object at its first column counts, and only the last such line: a proposer indents everything it
echoes from its model, so no model output can pass for one, and an unreadable last line gives None
rather than an older figure. The host reads only the tokens (`read_tokens`), so it needs no proposer's
code to read a transcript.

`TokenUsage` is the tokens alone, as the records carry them (the journal, the observation line).
"""

from __future__ import annotations

import json
from typing import Any, ClassVar, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = ["BASELINE_USAGE_KEY", "LOOP_USAGE_KEY", "TokenUsage", "UsageLine", "read_tokens"]

_Line = TypeVar("_Line", bound="UsageLine")

LOOP_USAGE_KEY = "arbo_agent_usage"
"""The line of the OpenAI-compatible loop (`--agent openai`)."""
BASELINE_USAGE_KEY = "arbo_baseline_usage"
"""The line of a baseline proposer (`--agent baseline:<method>`)."""


class TokenUsage(BaseModel):
    """What the proposer's model spent this round, where the client reports it."""

    model_config = ConfigDict(frozen=True, extra="forbid", ser_json_inf_nan="strings")

    prompt_tokens: int | None = Field(None, ge=0, description="Input tokens, if known.")
    completion_tokens: int | None = Field(None, ge=0, description="Output tokens, if known.")


class UsageLine(BaseModel):
    """One proposer run's usage line; a proposer subclasses it with its `key` and its own fields."""

    key: ClassVar[str]

    prompt_tokens: int | None = Field(
        ge=0,
        description="Prompt (prefill) tokens summed over every completion; None if the endpoint left "
        "usage out of any completion, since a partial sum would understate the cost.",
    )
    completion_tokens: int | None = Field(
        ge=0, description="Completion (decode) tokens summed over every completion; None as above."
    )

    @property
    def tokens(self) -> TokenUsage:
        return TokenUsage(prompt_tokens=self.prompt_tokens, completion_tokens=self.completion_tokens)

    def line(self) -> str:
        """The one-line JSON object the proposer prints last on stdout."""
        return json.dumps({self.key: self.model_dump(mode="json")})

    @classmethod
    def parse(cls, transcript: str) -> Self | None:
        """The line of the run whose output `transcript` holds, or None if it printed none readable."""
        return _last(transcript, cls.key, cls)


class _Tokens(UsageLine):
    # What the host reads of any proposer's line: the tokens; the rest is the proposer's own.
    model_config = ConfigDict(extra="ignore")


def read_tokens(transcript: str, key: str) -> TokenUsage | None:
    """The tokens of the last usage line under `key` in `transcript`, or None if there is none readable."""
    found = _last(transcript, key, _Tokens)
    return None if found is None else found.tokens


def _last(transcript: str, key: str, model: type[_Line]) -> _Line | None:
    prefix = '{"' + key + '"'
    for line in reversed(transcript.splitlines()):
        if not line.startswith(prefix):
            continue
        try:
            payload: Any = json.loads(line)[key]
            return model.model_validate(payload)
        except (ValueError, ValidationError, TypeError, KeyError):
            return None
    return None
