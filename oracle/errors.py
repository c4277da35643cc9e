"""Errors of the oracle."""

from __future__ import annotations

from arbo_mcp.shared.vocabulary import FailureKind

CACHEABLE_FAILURES: frozenset[str] = frozenset({"syntax", "contract", "exception", "nan_reward", "memory"})
"""Failures that the same code and seed reproduce; the others may depend on the machine's load."""


class OracleError(Exception):
    """Base class of oracle errors."""


class CandidateFailure(OracleError):
    """A candidate failed in a named way; the oracle records it and goes on."""

    def __init__(self, kind: FailureKind, message: str, traceback: str = "", row: int | None = None):
        super().__init__(f"{kind}: {message}")
        self.kind, self.message, self.traceback = kind, message, traceback
        self.row = row
        """The state of the reward batch it happened on, where known (the learner names it)."""


class ExecutorUnavailable(OracleError):
    """The executor's cluster stayed out of reach; the round's evaluation was left to a resume."""
