"""The few definitions every process of a search shares, written once: the words of the records
(`vocabulary`), the token-usage line a built-in proposer prints for the host (`usage_line`), and the
whole-file write that a crash leaves old or new (`atomic`).

A leaf: it imports the standard library and pydantic, nothing else of ours, so the agent-facing server,
the oracle, the tasks and the proposers in `clients/` may all import it without pulling in one another
(tests/test_architecture.py holds every package to that).
"""

from arbo_mcp.shared.atomic import fsync_dir, write_atomic
from arbo_mcp.shared.usage_line import BASELINE_USAGE_KEY, LOOP_USAGE_KEY, TokenUsage, UsageLine, read_tokens
from arbo_mcp.shared.vocabulary import NO_STEERING, FailureKind, Mode, Steering

__all__ = [
    "BASELINE_USAGE_KEY",
    "LOOP_USAGE_KEY",
    "NO_STEERING",
    "FailureKind",
    "Mode",
    "Steering",
    "TokenUsage",
    "UsageLine",
    "fsync_dir",
    "read_tokens",
    "write_atomic",
]
