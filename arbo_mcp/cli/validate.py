"""`arbo validate RUN`: retrain the run's incumbent with fresh seeds, one progress bar per seed."""

from __future__ import annotations

import sys
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import tasks
from arbo_mcp.cli.run_dir import RunDir, runs_dir_option
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.executor_options import ExecutorOptions, executor_options
from arbo_mcp.host.tables import listing, print_table, stdout_console
from arbo_mcp.host.validate import (
    NoIncumbentError,
    NotARunError,
    SeedsSpecError,
    ValidationError,
    ValidationResult,
    find_incumbent,
    parse_seeds,
    validate_run,
    validation_path,
)
from arbo_mcp.workspace import RunLayout, WorkspaceError


def _seeds(_ctx: click.Context, _param: click.Parameter, value: str) -> list[int]:
    try:
        return parse_seeds(value)
    except SeedsSpecError as exc:
        raise click.BadParameter(str(exc)) from None


@click.command("validate")
@click.argument("run_dir", metavar="RUN", type=RunDir())
@click.option(
    "--seeds",
    default="1-5",
    show_default=True,
    callback=_seeds,
    help="Training seeds: a range like 1-5 or a list like 1,3,7.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    help="Seeds trained at once [default: one per CPU, at most one per seed].",
)
@runs_dir_option
@click.option(
    "--json", "as_json", is_flag=True, help="Print the result (validation.json's content) on stdout."
)
@executor_options
def validate(
    run_dir: Path,
    seeds: list[int],
    workers: int | None,
    runs_dir: Path,
    as_json: bool,
    executor: ExecutorOptions,
) -> None:
    """Retrain the incumbent of RUN once per seed and report the score per seed, mean and spread.

    The search trains with the run's own seed; this checks how the chosen reward does with others.
    The code is read from the incumbent's commit. Results go to RUN/host/validation.json. A seed
    whose training fails is reported with its named failure and left out of the statistics. Each
    seed's result is kept in the run's result cache: asked again (after a stop, or with more seeds),
    only the seeds not trained yet train. With --executor ray the seeds train on the cluster.
    """
    layout = RunLayout(run_dir.resolve())
    try:
        incumbent, _ = find_incumbent(layout)
    except NoIncumbentError:
        raise click.ClickException(
            f"{run_dir} has no incumbent yet: no candidate has scored. Run `arbo run` first "
            f"(or `arbo run --resume {run_dir}` to continue it)."
        ) from None
    except (HostError, NotARunError, ValidationError, WorkspaceError) as exc:
        raise click.ClickException(str(exc)) from None
    err = Console(stderr=True)
    err.print(
        f"validating [bold]{incumbent.file}[/] at {incumbent.commit[:12]} "
        f"(search score {incumbent.search_score:.4f} with seed {incumbent.search_seed}) "
        f"on seeds {', '.join(map(str, seeds))}"
    )
    config_profile = _profile_timesteps(layout)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as bar:
        where = "" if executor.kind == "local" else " (on the Ray cluster)"
        jobs = {seed: bar.add_task(f"seed {seed}{where}", total=config_profile) for seed in seeds}
        try:
            result = validate_run(
                layout.root,
                seeds,
                workers=workers,
                progress=lambda seed, done, total: bar.update(jobs[seed], completed=done, total=total),
                executor=executor,
            )
        except (HostError, ValidationError, WorkspaceError) as exc:
            raise click.ClickException(str(exc)) from None
    if as_json:
        sys.stdout.write(result.model_dump_json(indent=2) + "\n")
        return
    out = stdout_console()
    print_table(result_table(result), out)
    out.print(summary_line(result))
    out.print(f"written to {validation_path(layout)}")


def _profile_timesteps(layout: RunLayout) -> int:
    from arbo_mcp.host.runconfig import read_run_toml

    config = read_run_toml(layout.run_toml)
    return tasks.make(config.task).spec.profile(config.profile).timesteps


def result_table(result: ValidationResult) -> Table:
    rows = [
        [
            str(s.seed),
            "-" if s.score is None else f"{s.score:.4f}",
            "-" if s.error is None else f"{s.error.kind}: {s.error.message}",
            f"{s.seconds:.1f}" + (" (cached)" if s.cached else ""),
        ]
        for s in result.seeds
    ]
    return listing("seed", result.metric, "failure", "seconds", rows=rows)


def summary_line(result: ValidationResult) -> str:
    n = len(result.seeds)
    if result.mean is None:
        return f"no seed scored (0/{n}): every training failed; see the failures above"
    failed = f", failed seeds {', '.join(map(str, result.failed))}" if result.failed else ""
    return (
        f"{result.metric}: mean {result.mean:.4f} ± {result.std:.4f} (sample std), "
        f"min {result.min:.4f}, max {result.max:.4f} over {result.scored}/{n} seeds{failed}; "
        f"search score {result.incumbent.search_score:.4f} with seed {result.incumbent.search_seed}"
    )
