"""A run argument: the run's directory, or its id under `--runs-dir`; one type, one error sentence."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import click

__all__ = ["RUNS_DIR", "RunDir", "runs_dir_option"]

RUNS_DIR = Path("runs")


class RunDir(click.ParamType):
    """A run's folder, given as its path or as its name under `--runs-dir` (the command's, else `runs/`).

    A run is a folder holding `marker`: its run.toml, or for the commands that serve only its workspace
    (`arbo serve`, `arbo mcp-config`) its `workspace/`. With `recording=True` a `.rrd` file is taken too.
    """

    name = "run"

    def __init__(self, marker: str = "run.toml", recording: bool = False):
        self.marker = marker
        self.recording = recording

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> Path:
        path = Path(str(value))
        if self.recording and path.suffix == ".rrd" and path.is_file():
            return path
        runs_dir = Path((ctx.params.get("runs_dir") if ctx else None) or RUNS_DIR)
        for candidate in (path, runs_dir / path):
            if (candidate / self.marker).exists():
                return candidate
        self.fail(
            f"{value} is not a run directory (no {self.marker} there or under {runs_dir}): give the run's folder "
            f"(runs/<run-id>) or its id under --runs-dir{', or a .rrd file' if self.recording else ''}",
            param,
            ctx,
        )


def runs_dir_option(command: Callable) -> Callable:
    """`--runs-dir`, read before the run arguments it resolves (eager)."""
    return click.option(
        "--runs-dir",
        type=click.Path(file_okay=False, path_type=Path),
        default=RUNS_DIR,
        show_default=True,
        is_eager=True,
        help="Folder that holds the run directories; a run given by its id is looked for here.",
    )(command)
