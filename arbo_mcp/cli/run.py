"""`arbo run`: a whole search, or the rest of one after a crash (`--resume`)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

import tasks
from arbo_mcp.cli.options import model_options
from arbo_mcp.cli.run_dir import RunDir, runs_dir_option
from arbo_mcp.cli.summary import extract_command, incumbent_line, summary_table, tokens_line, unit_name
from arbo_mcp.host import agents
from arbo_mcp.host.agents import agent_sandbox
from arbo_mcp.host.agents.agent_view import describe
from arbo_mcp.host.agents.kinds import refusal_without_sandbox, shell_capable
from arbo_mcp.host.budget_warning import never_exploits
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.executor_options import ExecutorOptions, executor_options
from arbo_mcp.host.loop import Host, LoopProgress, create_run
from arbo_mcp.host.model_options import OptionsError, check
from arbo_mcp.host.rerun_options import RerunOptions, rerun_options
from arbo_mcp.host.runconfig import NONE, NewRun, RunConfig, RunOptions, new_run_id, read_run_toml
from arbo_mcp.host.spending import spent_line
from arbo_mcp.host.tables import print_table, stdout_console
from arbo_mcp.workspace import Mode, Observation, ObservationLog, RunLayout, WorkspaceError
from arbo_mcp.workspace.variants import Variant
from oracle.errors import ExecutorUnavailable


class _Bars(LoopProgress):
    """A bar for the rounds and one per candidate in training."""

    def __init__(self, bar: Progress, attempts_max: int, attempts_used: int):
        self.bar = bar
        self.rounds = bar.add_task("rounds", total=attempts_max, completed=attempts_used)
        self.candidates: dict[str, TaskID] = {}

    def round_started(self, round: int, mode: Mode) -> None:
        self.bar.update(self.rounds, description=f"round {round} ({mode})")

    def candidates_started(self, files: list[str], timesteps: int) -> None:
        for task_id in self.candidates.values():
            self.bar.remove_task(task_id)
        self.candidates = {f: self.bar.add_task(f"  {f}", total=timesteps) for f in files}

    def candidate_progress(self, file: str, done: int, total: int) -> None:
        if file in self.candidates:
            self.bar.update(self.candidates[file], completed=done, total=total)

    def round_done(self, observation: Observation) -> None:
        self.bar.update(self.rounds, completed=observation.attempts_used)
        for task_id in self.candidates.values():
            self.bar.remove_task(task_id)
        self.candidates = {}


@click.command("run")
@model_options(RunOptions, "given")
@model_options(NewRun, "new")
@runs_dir_option
@click.option(
    "--resume",
    type=RunDir(),
    help="Continue the run in this directory (or with this id under --runs-dir); other options but "
    "--executor, --ray-address, --ray-wait and the Rerun ones are ignored, except --history, "
    "--schedule and --prune, which are refused if they differ from the run's.",
)
@executor_options
@rerun_options
def run(
    given: dict[str, Any],
    new: dict[str, Any],
    runs_dir: Path,
    resume: Path | None,
    executor: ExecutorOptions,
    rerun: RerunOptions,
) -> None:
    """Search for a reward: rounds of proposal, training and acceptance until the budget is spent."""
    if resume is not None:
        root = resume
        _refuse_changed_switches(root, given)
        _refuse_spent_beyond_the_maxima(root)
    else:
        root = create_run(runs_dir, _new_config(given, new, runs_dir)).root
    err = Console(stderr=True)
    try:
        host = Host(root, rerun=rerun, executor=executor)
    except (HostError, WorkspaceError) as exc:
        raise click.ClickException(str(exc)) from None
    err.print(f"run [bold]{root}[/]")
    err.print(_isolation_line(host.config))
    # (Under --history none ψ reads no results and so never exploits, whatever the budget.)
    if host.variant.results_shown and (
        warning := never_exploits(
            host.config.schedule, host.config.budget, host.config.n_max, host.config.max_attempts
        )
    ):
        err.print(warning, highlight=False)
    if host.variant != Variant():
        how = "one agent session for the whole search" if host.variant.session else "one agent run per round"
        err.print(f"ablation: {host.variant.label()} ({how}; docs/ablations.md)")
    if host.config.agent == "none":
        err.print(
            "persistent mode: each round waits for a commit from a connected agent; serve the workspace with "
            f"`arbo serve --run {root} --http 127.0.0.1:8765` (or `arbo mcp-config --client ... --run {root}`)"
        )
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as bar:
        host.progress = _Bars(bar, host.config.max_attempts, host.attempts_used)
        try:
            observations = host.run()
        except ExecutorUnavailable as exc:
            raise click.ClickException(
                f"{exc}. The round is journalled as interrupted and nothing is lost: continue it with "
                f"`arbo run --resume {root} --executor ray --ray-address ADDRESS` once a cluster answers."
            ) from None
        except (HostError, WorkspaceError) as exc:
            raise click.ClickException(str(exc)) from None
    out = stdout_console()
    print_table(summary_table(observations, host.task.spec.metric.key), out)
    if (line := tokens_line(observations)) is not None:
        out.print(line)
    out.print(spent_line(host.spent, host.config, unit_name(host.config)))
    out.print(incumbent_line(host.incumbent, host.samples_used, host.attempts_used, host.config))
    if host.incumbent is not None:
        out.print(f"take it out: {extract_command(root, host.incumbent)}", highlight=False)


def _new_config(given: dict[str, Any], new: dict[str, Any], runs_dir: Path) -> RunConfig:
    """The configuration of the run the options ask for; every refusal a sentence naming the option."""
    if "task" not in given or "budget" not in given:
        raise click.UsageError("a new run needs --task and --budget (or --resume RUN)")
    try:
        made = check(NewRun, new)
        options = check(RunOptions, given)
    except OptionsError as exc:
        raise click.BadParameter(str(exc)) from None
    try:
        tasks.make(options.task).spec.profile(options.profile)
    except (tasks.UnknownTaskError, KeyError) as exc:
        raise click.BadParameter(str(exc)) from None
    try:
        isolation = agent_sandbox.resolve(made.agent_sandbox)
    except agents.SandboxError as exc:
        raise click.BadParameter(str(exc), param_hint="--agent-sandbox") from None
    config = RunConfig.of(
        options,
        run_id=made.run_id or new_run_id(options.task, options.seed),
        isolation=isolation.isolation,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    refusal = refusal_without_sandbox(config, isolation.reason)
    if refusal is not None:
        raise click.BadParameter(refusal, param_hint="--agent")
    if config.agent in agents.CLI_AGENTS and agents.find_cli(config.agent) is None:
        raise click.BadParameter(agents.missing_cli_message(config.agent), param_hint="--agent")
    if (runs_dir / config.run_id).exists():
        raise click.BadParameter(f"{runs_dir / config.run_id} exists: use --resume", param_hint="--run-id")
    return config


def _refuse_changed_switches(root: Path, given: dict[str, Any]) -> None:
    """A resumed search keeps the switches it started with: a switch given with --resume that differs
    from the one frozen in run.toml is an error, since half a search under each variant (or stopping
    rule) measures neither. Switches not given are not compared (they were not asked for)."""
    frozen = _frozen(root)
    kept_switches = (
        ("history", frozen.variant.history),
        ("schedule", frozen.variant.schedule),
        ("prune", frozen.prune),
    )
    for option, kept in kept_switches:
        if option not in given or given[option] == kept:
            continue
        flag, asked = f"--{option}", given[option]
        raise click.BadParameter(
            f"{flag} {asked} differs from this run's {flag} {kept} (frozen in {root / 'run.toml'}): "
            f"a run keeps its switches for the whole search. Resume without {flag}, or start a new "
            f"run with {flag} {asked}.",
            param_hint=flag,
        )


def _refuse_spent_beyond_the_maxima(root: Path) -> None:
    """A run whose log has spent more than its run.toml allows was not left so by its host (run.toml
    was changed after it started): say so, instead of failing on the first round file it writes."""
    config = _frozen(root)
    try:
        observations = ObservationLog(RunLayout(root).observations).read()
    except (WorkspaceError, OSError):
        return  # the host's own checks name what is wrong with the log
    if not observations:
        return
    samples, attempts = observations[-1].samples_used, observations[-1].attempts_used
    if samples > config.budget or attempts > config.max_attempts:
        raise click.ClickException(
            f"{root} has spent {samples} samples and {attempts} attempts, more than its run.toml allows "
            f"(budget {config.budget}, max_attempts {config.max_attempts}): run.toml was changed after the "
            "run started. Put its budget and max_attempts back, or start a new run."
        )


def _frozen(root: Path) -> RunConfig:
    try:
        return read_run_toml(root / "run.toml")
    except HostError as exc:
        raise click.ClickException(str(exc)) from None


def _isolation_line(config: RunConfig) -> str:
    if config.agent == NONE:
        return (
            "agent sandbox: the connected agent runs outside arbo (give it no shell on this machine, or its own "
            "user); `arbo serve` runs the server in the sandbox, away from host/"
        )
    if config.isolation == "bwrap":
        return f"agent sandbox: bwrap (each agent run sees {describe(config.agent, config.agent_env)})"
    why = agent_sandbox.probe().reason or "--agent-sandbox none was given"
    risk = (
        "it has a shell and could read or forge the run's results (--unsafe-agent)"
        if shell_capable(config.agent)
        else "it is a built-in MCP-only proposer"
    )
    return f"[bold red]agent sandbox: none[/] ({why}); the agent runs as you: {risk}"
