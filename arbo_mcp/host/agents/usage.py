"""Tokens an agent run spent, read back from its saved output (the round's log) after it exits: one
reader per output format. Which agent kind uses which reader is the registry's (`kinds.py`).

The CLI agents print their own JSON (Claude's and Codex's one object a line, Gemini's one indented
object); the built-in proposers print the shared usage line (`arbo_mcp.shared.usage_line`), which the
host reads without importing them. Each reader returns None when the output reports nothing (a crash,
a kill).

An agent writes its output without limit, so the host reads only its last `TRANSCRIPT_TAIL` bytes
(`read_transcript`): where the CLIs put their totals (Claude's last `result`, Gemini's closing stats).
Codex's per-turn counts are summed over the turns in that tail.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path

from arbo_mcp.shared.usage_line import BASELINE_USAGE_KEY, LOOP_USAGE_KEY, TokenUsage, read_tokens

UsageReader = Callable[[str], TokenUsage | None]
"""A transcript in, the tokens it reports out (None if it reports none)."""

TRANSCRIPT_TAIL = 4 << 20
"""The most of an agent run's saved output the host reads back (its end), in bytes."""


def read_transcript(path: Path, tail: int = TRANSCRIPT_TAIL) -> str:
    """The last `tail` bytes of the agent output saved at `path` (the host's own log file), as text."""
    with open(path, "rb") as log:
        size = log.seek(0, os.SEEK_END)
        log.seek(max(0, size - tail))
        return log.read(tail).decode(errors="replace")


def claude_usage(transcript: str) -> TokenUsage | None:
    """`claude -p --output-format json`: the last `result` object's usage, cache reads and writes counted
    as prompt tokens."""
    objects = _json_objects(transcript)
    results = [o for o in objects if o.get("type") == "result" and isinstance(o.get("usage"), dict)]
    if not results:
        return None
    u = results[-1]["usage"]
    prompt = sum(
        _int(u, k) for k in ("input_tokens", "cache_creation_input_tokens", "cache_read_input_tokens")
    )
    return _usage(prompt, _int(u, "output_tokens"))


def codex_usage(transcript: str) -> TokenUsage | None:
    """`codex exec --json`: the sum over its `turn.completed` events."""
    turns = [
        o["usage"] for o in _json_objects(transcript) if o.get("type") == "turn.completed" and "usage" in o
    ]
    if not turns:
        return None
    return _usage(sum(_int(u, "input_tokens") for u in turns), sum(_int(u, "output_tokens") for u in turns))


def gemini_usage(transcript: str) -> TokenUsage | None:
    """`gemini -o json`: the last stats object, summed over its models, thoughts counted as output."""
    models = [
        o["stats"].get("models", {}) for o in _json_objects(transcript) if isinstance(o.get("stats"), dict)
    ]
    if not models:
        return None
    tokens = [m.get("tokens", {}) for m in models[-1].values() if isinstance(m, dict)]
    return _usage(
        sum(_int(t, "prompt") for t in tokens),
        sum(_int(t, "candidates") + _int(t, "thoughts") for t in tokens),
    )


def loop_usage(transcript: str) -> TokenUsage | None:
    """The OpenAI-compatible loop's usage line."""
    return read_tokens(transcript, LOOP_USAGE_KEY)


def baseline_usage(transcript: str) -> TokenUsage | None:
    """A baseline proposer's usage line."""
    return read_tokens(transcript, BASELINE_USAGE_KEY)


def no_usage(transcript: str) -> TokenUsage | None:
    """For agents that report no tokens (the scripted proposer, a `command:`)."""
    return None


def _usage(prompt: int, completion: int) -> TokenUsage:
    return TokenUsage(prompt_tokens=prompt, completion_tokens=completion)


# Where a JSON object may begin: a line's first non-blank character.
_OBJECT_START = re.compile(r"^[ \t]*(?=\{)", re.MULTILINE)


def _json_objects(text: str) -> list[dict]:
    return list(_each_json_object(text))


def _each_json_object(text: str) -> Iterator[dict]:
    """The JSON objects that begin a line of `text`, on one line or over many.

    Claude and Codex print one object per line; Gemini's `-o json` is one indented object over many
    lines, after the warnings the CLI writes to stderr (which the round log holds too).
    """
    decoder = json.JSONDecoder()
    resume = 0
    for match in _OBJECT_START.finditer(text):
        if match.end() < resume:
            continue  # a line inside the object just read
        try:
            value, resume = decoder.raw_decode(text, match.end())
        except ValueError:
            continue
        if isinstance(value, dict):
            yield value


def _int(mapping: dict, key: str) -> int:
    value = mapping.get(key)
    return value if isinstance(value, int) and value >= 0 else 0
