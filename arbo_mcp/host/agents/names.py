"""The names of the `--agent` kinds, and nothing else: a leaf every module of the agent launch imports,
so none of them imports another for a name. What each kind needs is the registry's (`kinds.py`)."""

from __future__ import annotations

__all__ = ["CLAUDE", "CLI_AGENTS", "CODEX", "COMMAND_PREFIX", "GEMINI", "NONE", "OPENAI", "SCRIPTED"]

SCRIPTED = "scripted"
"""The offline proposer (`clients/scripted`)."""
NONE = "none"
"""No agent launched: whoever is connected to the server proposes (persistent mode)."""
OPENAI = "openai"
"""The built-in loop over an OpenAI-compatible endpoint (`clients/openai_agent`)."""
CLAUDE, CODEX, GEMINI = "claude", "codex", "gemini"
CLI_AGENTS = (CLAUDE, CODEX, GEMINI)
"""The coding-agent CLIs, launched once per round with a config of the run's server."""
COMMAND_PREFIX = "command:"
"""`command:<shell command>`: any program, the round prompt on its stdin."""
