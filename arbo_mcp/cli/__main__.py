"""`python -m arbo_mcp.cli`: the `arbo` command (what the experiment runner starts its children with)."""

from arbo_mcp.cli.main import main

main()
