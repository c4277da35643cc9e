"""Why the scripted proposer stopped without committing a round."""

from __future__ import annotations


class ProposerError(Exception):
    """The round could not be proposed; the message says what to fix."""


class ToolRefused(ProposerError):
    """An MCP tool refused a call; the message is the tool's own."""


class NothingToPropose(ProposerError):
    """The round is not proposing, its budget is spent, or no program could be varied."""


class NoSeedProgram(ProposerError):
    """Neither the host, the workspace nor the history offers a program to start from."""
