"""Proposers: MCP clients that play the agent of a round (the offline scripted one among them)."""

__all__: list[str] = []
