"""`arbo experiment init|run|status` and `arbo report`."""

from __future__ import annotations

import os
import sys
from dataclasses import asdict
from pathlib import Path

import click
from rich.console import Console

from arbo_mcp.experiments import estimate, isolation
from arbo_mcp.experiments import validation as va
from arbo_mcp.experiments.errors import ExperimentError
from arbo_mcp.experiments.example import EXAMPLE
from arbo_mcp.experiments.launch import LocalLauncher, RayLauncher, lock_is_held
from arbo_mcp.experiments.layout import ExperimentLayout, is_experiment
from arbo_mcp.experiments.spec import load_spec
from arbo_mcp.experiments.status import (
    RUNNING,
    arm_totals,
    arms_line,
    read_status,
    status_table,
    validated_count,
)
from arbo_mcp.host.errors import HostError, UntrustedRecordError
from arbo_mcp.host.executor_options import ExecutorOptions, executor_options
from arbo_mcp.host.tables import print_json, print_table, stdout_console


@click.group("experiment")
def experiment() -> None:
    """Many searches compared: arms (backbones, ablations) x tasks x seeds, each run an `arbo run`."""


@experiment.command("init")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path), default=Path("experiment.toml"))
@click.option("--force", is_flag=True, help="Overwrite FILE if it exists.")
def init(file: Path, force: bool) -> None:
    """Write a commented example spec to FILE [default: experiment.toml]."""
    if file.exists() and not force:
        raise click.BadParameter(f"{file} exists: choose another name, or add --force", param_hint="FILE")
    folder = file.parent
    if not folder.is_dir():
        raise click.BadParameter(
            f"the folder {folder} does not exist: make it first (mkdir -p {folder}), or give a FILE in a "
            "folder that exists",
            param_hint="FILE",
        )
    try:
        file.write_text(EXAMPLE)
    except OSError as exc:
        raise click.BadParameter(
            f"cannot write {file}: {exc.strerror}; give a FILE in a folder you may write to",
            param_hint="FILE",
        ) from None
    Console(stderr=True).print(
        f"wrote {file}: edit its arms, then `arbo experiment run {file}` (reference: docs/experiments.md)"
    )


@experiment.command("run")
@click.argument("spec_file", metavar="SPEC", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--experiments-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("experiments"),
    show_default=True,
    help="Folder that holds the experiment directories; this one runs into DIR/<name>/.",
)
@click.option(
    "--parallel",
    type=click.IntRange(min=1),
    help="Runs at once [default: the CPUs candidates train on (this process's, or with --executor ray "
    "the cluster's) divided by the spec's largest N_max].",
)
@click.option(
    "--dry-run",
    is_flag=True,
    help="Print the plan (runs, candidates, reference-point trainings, validations) and its estimated "
    "CPU-hours and wall time at --parallel, and start nothing.",
)
@click.option(
    "--unsafe-agent",
    is_flag=True,
    help='Accept arms whose spec switches the agent sandbox off (agent_sandbox = "none", unsafe_agent = '
    "true): their agents run as you and could forge any arm's results. A spec cannot accept that itself.",
)
@executor_options
def run_experiment(
    spec_file: Path,
    experiments_dir: Path,
    parallel: int | None,
    dry_run: bool,
    unsafe_agent: bool,
    executor: ExecutorOptions,
) -> None:
    """Run every arm x task x seed of SPEC, as many at once as --parallel allows.

    Run it again to continue: finished runs are skipped, unfinished ones resume where they stopped
    (with this invocation's --executor: a resumed experiment may train on another cluster). With
    --executor ray, every run's host and agent stay on this machine and its candidates train on the
    cluster (docs/cluster.md). Before anything starts it prints what each arm's agent may see.
    """
    from arbo_mcp.experiments.runner import ExperimentRunner

    err = Console(stderr=True)
    try:
        spec = load_spec(spec_file)
        views = isolation.arm_views(spec)
        err.print(f"what each arm's agent may see ({isolation.SANDBOXED}):", highlight=False, soft_wrap=True)
        for view in views:  # one line each, unwrapped: a log keeps it whole
            err.print(f"  {view.describe(unsafe_agent)}", highlight=False, markup=False, soft_wrap=True)
        refused = isolation.refusals(spec, views, unsafe_agent)
        if refused and not dry_run:
            raise click.ClickException("nothing was started:\n" + "\n".join(f"- {r}" for r in refused))
        launcher = _launcher(executor, err)
        runner = ExperimentRunner(
            spec, spec_file.read_text(), experiments_dir, parallel, launcher=launcher, console=err
        )
        if dry_run:
            _dry_run(runner, refused)
            return
        err.print(f"experiment [bold]{runner.layout.root}[/] ({len(spec.runs())} runs)")
        outcome = runner.run()
    except (ExperimentError, HostError) as exc:  # a forged reference point: HostError's sentence
        raise click.ClickException(str(exc)) from None
    root = runner.layout.root
    if outcome.stopped:
        err.print(f"stopped: run `arbo experiment run {spec_file}` again to continue")
        sys.exit(130)
    for key, why in outcome.failed.items():
        err.print(f"[bold red]{key} failed[/]: {why}")
    if outcome.failed:
        err.print(f"{len(outcome.failed)} failed; fix the cause and run the same command to continue them")
        sys.exit(1)
    validated = " and validated" if spec.validate_seeds else ""
    err.print(f"all {len(spec.runs())} runs finished{validated}: `arbo report {root}` compares the arms")


def _dry_run(runner, refused: list[str]) -> None:
    """The plan and its cost on stdout; nothing is started and no folder made."""
    spec, layout = runner.spec, runner.layout
    out = stdout_console()
    found = estimate.plan(spec, layout)
    where = runner.launcher.where(runner.capacity)
    whole = estimate.estimate(found, runner.parallel, runner.slots)
    out.print(
        f"dry run of experiment {spec.name} (nothing started, nothing written): {len(spec.runs())} runs "
        f"of {len(spec.arms)} arms x {len(spec.tasks)} tasks x {len(spec.seeds)} seeds"
        + (f", each validated on {len(spec.validate_seeds)} seeds" if spec.validate_seeds else ""),
        highlight=False,
    )
    print_table(estimate.estimate_table(whole, "the whole plan"), out)
    out.print(estimate.summary(whole, runner.parallel, where), highlight=False)
    if found.started:
        left = estimate.estimate(found, runner.parallel, runner.slots, left=True)
        print_table(estimate.estimate_table(left, f"left to do in {layout.root}"), out)
        out.print(estimate.summary(left, runner.parallel, where), highlight=False)
    if refused:
        raise click.ClickException("the run would be refused:\n" + "\n".join(f"- {r}" for r in refused))


def _launcher(executor: ExecutorOptions, err: Console) -> LocalLauncher:
    if executor.kind == "local":
        return LocalLauncher()
    launcher = RayLauncher(executor)
    with err.status(f"asking the Ray cluster at {launcher.address} for its CPUs"):
        launcher.size()
    return launcher


@experiment.command("status")
@click.argument("directory", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--json", "as_json", is_flag=True, help="Print the runs and baselines as JSON instead of a table."
)
def status(directory: Path, as_json: bool) -> None:
    """Print the table of the runs of the experiment in DIRECTORY (experiments/<name>), at any time."""
    if not is_experiment(directory):
        raise click.BadParameter(
            f"{directory} is not an experiment directory (no spec.toml and plan.json): "
            "give experiments/<name>, made by `arbo experiment run`",
            param_hint="DIRECTORY",
        )
    layout = ExperimentLayout(directory)
    try:
        spec = load_spec(layout.spec)
    except ExperimentError as exc:
        raise click.ClickException(str(exc)) from None
    rows = []
    for run in spec.runs():
        row = read_status(run.key, layout.run_root(run.key), run.arm, run.task, run.seed)
        busy = lock_is_held(layout.run_lock(run.key))  # its host, or once it finished its validation
        if spec.validate_seeds:
            row.validation = va.stage(layout.run_root(run.key), spec.validate_seeds)
            if busy and row.finished and row.validation.state in va.TO_MAKE:
                row.validation.state = va.RUNNING
        if busy and not row.finished:
            row.state = RUNNING
        rows.append(row)
    runner_alive = lock_is_held(layout.lock)
    baselines = _baseline_states(layout, spec)
    done = sum(r.finished for r in rows)
    if as_json:
        print_json(
            {
                "name": spec.name,
                "runner_alive": runner_alive,
                "finished": done,
                "validate_seeds": list(spec.validate_seeds),
                "runs": [asdict(r) | {"finished": r.finished} for r in rows],
                "arms": arm_totals(rows),
                "baselines": baselines,
            }
        )
        return
    driving = "being run" if runner_alive else "no runner alive"
    out = Console() if sys.stdout.isatty() else Console(width=160)
    title = f"experiment {spec.name}: {done}/{len(rows)} runs finished{validated_count(rows)} ({driving})"
    out.print(status_table(rows, title, costs=True))
    out.print(arms_line(rows), highlight=False)
    out.print("baselines: " + "; ".join(f"{b['key']}: {_shown(b)}" for b in baselines))


def _shown(baseline: dict) -> str:
    if baseline["state"] == "measured":
        return f"{baseline['score']:.4f}"
    if baseline["state"] == "failed":
        return f"failed ({baseline['failure']})"
    return baseline["state"].replace("_", " ")


def _baseline_states(layout: ExperimentLayout, spec) -> list[dict]:
    """Each baseline of the experiment: its key, and `measured` with its score, `failed` with the
    failure's kind, `measuring`, `not_measured_yet`, or `untrusted` (its file does not verify)."""
    from arbo_mcp.experiments import reference_points as bl

    states = []
    for task, profile, seed in sorted({(r.task, r.profile, r.seed) for r in spec.runs()}):
        for which in bl.shipped_rewards(task):
            baseline = bl.Baseline(task, profile, which, seed)
            state: dict = {
                "key": baseline.key,
                "task": task,
                "profile": profile,
                "seed": seed,
                "reward": which,
            }
            try:
                record = bl.read(layout, baseline)
            except UntrustedRecordError as exc:  # changed after the runner signed it
                states.append(state | {"state": "untrusted", "message": str(exc)})
                continue
            job = baseline.job(layout, Path())
            if record is not None and record.ok:
                state |= {"state": "measured", "score": record.score}
            elif record is not None:
                state |= {"state": "failed", "failure": record.error.kind}
            else:
                state["state"] = "measuring" if lock_is_held(job.lock) else "not_measured_yet"
            states.append(state)
    return states


@click.command("report")
@click.argument(
    "paths", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder to write into [default: EXPERIMENT/report, or ./report for run directories].",
)
@click.option(
    "--full-method",
    metavar="ARM",
    help="The arm the ablation losses are measured against [default: the spec's full_method, else the first arm].",
)
@click.option(
    "--measure-baselines/--no-measure-baselines",
    default=True,
    show_default=True,
    help="Train the task's shipped rewards (reference, sparse) where no result is kept yet.",
)
def report(
    paths: tuple[Path, ...], out: Path | None, full_method: str | None, measure_baselines: bool
) -> None:
    """Compare the arms of an experiment (or of run directories): report.md, report.html and PNGs.

    Everything in it is read from each run's host observation log, and from the kept results of the
    task's shipped rewards (measured once, at the runs' profile and seeds).
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    from arbo_mcp.experiments.report import write_report

    err = Console(stderr=True)
    try:
        written = write_report(
            list(paths), out=out, full_method=full_method, measure_baselines=measure_baselines, console=err
        )
    except (ExperimentError, HostError) as exc:
        raise click.ClickException(str(exc)) from None
    err.print(f"report: [bold]{written / 'report.md'}[/], {written / 'report.html'}")
