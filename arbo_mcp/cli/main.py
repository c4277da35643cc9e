"""The `arbo` command group, `arbo tasks` and `arbo evaluate`; the other commands have a module each."""

from __future__ import annotations

import sys
from pathlib import Path

import click
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

import tasks
from arbo_mcp.cli.experiment import experiment, report
from arbo_mcp.cli.run import run
from arbo_mcp.cli.serve import mcp_config_command, serve
from arbo_mcp.cli.summary import summary
from arbo_mcp.cli.validate import validate
from arbo_mcp.cli.view import view
from arbo_mcp.host.executor_options import ExecutorOptions, executor_options
from arbo_mcp.host.recording import evaluation_recording
from arbo_mcp.host.rerun_options import RerunOptions, rerun_options
from arbo_mcp.host.tables import listing, print_json, print_table, stdout_console
from tasks.rollout import view_of

err = Console(stderr=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """arbo: discover RL reward functions with an agent as the optimiser."""


main.add_command(run)
main.add_command(validate)
main.add_command(serve)
main.add_command(mcp_config_command)
main.add_command(view)
main.add_command(experiment)
main.add_command(report)
main.add_command(summary)


def _task(task_id: str) -> tasks.Task:
    try:
        return tasks.make(task_id)
    except tasks.UnknownTaskError as exc:
        raise click.BadParameter(str(exc), param_hint="--task") from None


@main.command("tasks")
@click.option("--json", "as_json", is_flag=True, help="Print the tasks as a JSON list instead of a table.")
def list_tasks(as_json: bool) -> None:
    """List the registered tasks with their metric and budget profiles."""
    specs = [_task(task_id).spec for task_id in tasks.registered()]
    if as_json:
        print_json([_task_json(spec) for spec in specs])
        return
    rows = []
    for spec in specs:
        unit = _budget_unit(spec)
        profiles = ", ".join(
            f"{name} {p.episodes if unit == 'episodes' else p.timesteps:,}"
            for name, p in spec.profiles.items()
        )
        seconds = spec.profiles["standard"].seconds if "standard" in spec.profiles else None
        rows.append(
            [
                spec.id,
                spec.metric.key,
                f"[{spec.metric.range[0]:g}, {spec.metric.range[1]:g}]",
                unit,
                profiles,
                f"{seconds / 60:.1f} min" if seconds else "not measured",
            ]
        )
    columns = ("task", "metric", "range", "budget unit", "profiles", "per candidate (standard)")
    print_table(listing(*columns, rows=rows))


def _budget_unit(spec: tasks.TaskSpec) -> str:
    return "episodes" if all(p.episodes for p in spec.profiles.values()) else "timesteps"


def _task_json(spec: tasks.TaskSpec) -> dict:
    return {
        "id": spec.id,
        "title": spec.title,
        "metric": spec.metric.model_dump(mode="json", include={"key", "kind", "range", "aggregation"}),
        "algorithm": spec.training.algorithm,
        "budget_unit": _budget_unit(spec),
        "profiles": {name: p.model_dump(mode="json") for name, p in spec.profiles.items()},
    }


@main.command()
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--task", "task_id", required=True, help="Registered task id (see `arbo tasks`).")
@click.option("--profile", default="standard", show_default=True, help="Budget profile of the task.")
@click.option("--seed", default=0, show_default=True, help="Training seed.")
@click.option("--timesteps", type=click.IntRange(min=1), help="Override the profile's training timesteps.")
@click.option(
    "--cache", type=click.Path(file_okay=False, path_type=Path), help="Result cache directory (dedupe)."
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the CandidateResult as one JSON object on stdout."
)
@click.option(
    "--recording",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write a Rerun recording of this candidate (curves, rollout) to this .rrd file.",
)
@executor_options
@rerun_options
def evaluate(
    file: Path,
    task_id: str,
    profile: str,
    seed: int,
    timesteps: int | None,
    cache: Path | None,
    as_json: bool,
    recording: Path | None,
    executor: ExecutorOptions,
    rerun: RerunOptions,
) -> None:
    """Train the task's fixed configuration on the reward in FILE and score it.

    A candidate that fails (syntax, contract, exception, nan_reward, timeout, memory, killed) still
    exits 0: the oracle worked and reports the named failure. With --executor ray it trains on a node
    of the Ray cluster (docs/cluster.md); the record's `executor` says which.
    """
    import oracle

    the_task = _task(task_id)
    spec = the_task.spec
    if profile not in spec.profiles:
        raise click.BadParameter(
            f"task {task_id!r} has profiles {', '.join(spec.profiles)}", param_hint="--profile"
        )
    code = _read_candidate(file)
    total = timesteps or spec.profiles[profile].timesteps
    with (
        evaluation_recording(
            recording, rerun, file.name, spec.metric.key, view_of(the_task)
        ) as spec_of_recording,
        Progress(*_progress_columns(), console=err, transient=True) as bar,
    ):
        training = bar.add_task(f"training {file.name}", total=total)
        candidate = oracle.CandidateJob(
            task_id=task_id,
            code=code,
            file=file.name,
            seed=seed,
            profile=profile,
            timesteps=timesteps,
            recording=spec_of_recording,
        )
        result = _evaluate_on(
            executor,
            candidate,
            cache=oracle.ResultCache(cache) if cache else None,
            progress=lambda _, done, _total: bar.update(training, completed=done),
        )
    if as_json:
        sys.stdout.write(result.model_dump_json() + "\n")
        return
    _print_result(result, spec.metric.key)


def _read_candidate(file: Path) -> str:
    try:
        return file.read_text()
    except UnicodeDecodeError:
        raise click.BadParameter(f"{file} is not a UTF-8 text file", param_hint="FILE") from None


def _progress_columns() -> tuple:
    return (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )


def _evaluate_on(executor: ExecutorOptions, candidate, *, cache, progress):
    """The candidate's result: trained here, or as a batch of one on the executor `executor` names."""
    import oracle
    from oracle.errors import ExecutorUnavailable
    from oracle.executors import evaluate_batch, make_executor

    if executor.kind == "local":
        return oracle.evaluate(candidate, cache=cache, progress=progress)
    try:
        [result] = evaluate_batch(
            [candidate],
            executor=make_executor(
                executor.kind, address=executor.ray_address, reconnect_timeout=executor.reconnect_timeout
            ),
            cache=cache,
            progress=progress,
        )
    except ExecutorUnavailable as exc:
        raise click.ClickException(
            f"{exc}; nothing was recorded: run the same command once a cluster answers"
        ) from None
    return result


def _print_result(result, key: str) -> None:
    out = stdout_console()
    if result.error is not None:
        out.print(f"[bold red]{result.file}: failed ({result.error.kind})[/] {result.error.message}")
        if result.error.traceback:
            out.print(result.error.traceback, markup=False, highlight=False)
    else:
        tag = " (duplicate: not retrained)" if result.duplicate else ""
        out.print(
            f"[bold]{result.file}[/]: {key} = [bold green]{result.score:.3f}[/] "
            f"(best checkpoint at {result.best_checkpoint:,} of {result.timesteps:,} timesteps){tag}"
        )
    names = [k for k in result.series if k != key] + ([key] if key in result.series else [])
    if names:
        m = result.metrics
        rows = [
            [name, *(f"{m[f'{name}_{s}']:+.4f}" for s in ("mean", "min", "max", "final"))] for name in names
        ]
        print_table(listing("series", "mean", "min", "max", "final", rows=rows), out)
    out.print(
        f"{result.seconds:.1f} s ({result.train_seconds:.1f} s training, {result.score_seconds:.1f} s scoring), "
        f"seed {result.seed}, profile {result.profile}, sandbox {result.isolation or 'n/a'}, code {result.code_sha[:12]}"
    )
