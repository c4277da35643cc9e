"""The agent-facing MCP server: tools, resources and the prompt over one run's workspace.

It imports the workspace package and the MCP SDK only: never the oracle, the tasks, the host or a
simulator (tests/test_architecture.py).
"""

from arbo_mcp.server.app import OBSERVATIONS_URI, ROUND_URI, TOOLS, ServerSettings, build_server

__all__ = ["OBSERVATIONS_URI", "ROUND_URI", "TOOLS", "ServerSettings", "build_server"]
