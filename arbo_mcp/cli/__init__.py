"""The `arbo` command line (trusted side): the command group and one module per command.

It sits above the packages it drives: it imports `arbo_mcp.host` and `arbo_mcp.experiments`, and
neither imports it. `arbo run`'s options are generated from the host's `RunOptions` (options.py); a run
argument is a `RunDir` (run_dir.py).
"""

from arbo_mcp.cli.main import main

__all__ = ["main"]
