"""The agent-facing MCP server: tools, resources, prompts and the guard on agent input."""

__all__: list[str] = []
