"""`arbo view RUN`: open a run's Rerun recording in the viewer that ships in the rerun-sdk wheel."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click

from arbo_mcp.cli.run_dir import RunDir, runs_dir_option
from arbo_mcp.host.recording import fold, recording_file, segment_dir


def _fold_leftovers(root: Path) -> None:
    """A run that crashed (or is still running) has segments not yet in recording.rrd: fold them in."""
    if not any(segment_dir(root).glob("*.rrd")):
        return
    import tasks
    from arbo_mcp.host.errors import HostError
    from arbo_mcp.host.runconfig import read_run_toml
    from arbo_mcp.workspace import ObservationLog, RunLayout
    from tasks.rollout import view_of

    layout = RunLayout(root)
    try:
        config = read_run_toml(layout.run_toml)
    except HostError as exc:
        raise click.ClickException(str(exc)) from None
    task = tasks.make(config.task)
    fold(
        recording_file(root),
        segment_dir(root),
        config.run_id,
        ObservationLog(layout.observations).read(),
        task.spec.metric.key,
        view_of(task),
    )


def has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


@click.command("view")
@click.argument("run", type=RunDir(recording=True))
@runs_dir_option
@click.option(
    "--web",
    "web_port",
    type=click.IntRange(1, 65535),
    help="Serve the web viewer on 127.0.0.1:PORT instead of opening the native one (works without a display).",
)
def view(run: Path, runs_dir: Path, web_port: int | None) -> None:
    """Open RUN's recording (`RUN/recording.rrd`, or a .rrd file) in the Rerun viewer."""
    if run.suffix == ".rrd" and run.is_file():
        file = run
    else:
        root = run
        _fold_leftovers(root)
        file = recording_file(root)
        if not file.exists():
            raise click.ClickException(
                f"{root} has no {file.name}: it ran with --no-rerun or has not logged yet"
            )
    command = [sys.executable, "-m", "rerun", str(file)]
    if web_port is not None:
        command += ["--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port), "--port", "0"]
        click.echo(f"web viewer at http://127.0.0.1:{web_port} (Ctrl-C to stop)", err=True)
    elif not has_display():
        raise click.ClickException(
            "there is no display here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the native viewer "
            f"cannot open. Use `arbo view {run} --web 9090` and open http://127.0.0.1:9090 (through an SSH "
            f"tunnel from another machine), or copy {file} to a machine with a display and run "
            f"`rerun {file.name}` there (pip install 'rerun-sdk==0.41.*')."
        )
    sys.exit(subprocess.run(command, check=False).returncode)
