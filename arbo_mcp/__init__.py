"""arbo-mcp: reward discovery with any MCP-capable agent as the optimiser."""

__version__ = "0.1.0"
