"""`arbo run`: a whole search, or the rest of one after a crash (`--resume`)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

import tasks
from arbo_mcp.host import agents
from arbo_mcp.host.agents import sandbox
from arbo_mcp.host.agents.kinds import refusal_without_sandbox, shell_capable
from arbo_mcp.host.budget_warning import never_exploits
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.executor_options import ExecutorOptions, executor_options
from arbo_mcp.host.loop import Host, LoopProgress, create_run
from arbo_mcp.host.rerun_options import RerunOptions, rerun_options
from arbo_mcp.host.runconfig import NONE, SCRIPTED, RunConfig, default_n_max, new_run_id, read_run_toml
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.host.summary_cli import extract_command, incumbent_line, summary_table, tokens_line
from arbo_mcp.host.tables import print_table, stdout_console
from arbo_mcp.workspace import Mode, Observation, WorkspaceError
from arbo_mcp.workspace.variants import HISTORIES, SCHEDULES, Variant
from oracle.errors import ExecutorUnavailable

_DEFAULTS = ScheduleConfig()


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
@click.option("--task", "task_id", help="Registered task id (see `arbo tasks`).")
@click.option("--budget", type=click.IntRange(min=1), help="Samples: trained candidates over the search.")
@click.option(
    "--max-attempts", type=click.IntRange(min=1), help="Rounds over the search [default: 2 x budget]."
)
@click.option(
    "--n-max",
    type=click.IntRange(min=1),
    help="Candidates per round [default: 4; a baseline's own batch size for --agent baseline:<method>].",
)
@click.option(
    "--n0",
    type=click.IntRange(min=1),
    default=_DEFAULTS.n0,
    show_default=True,
    help="Opening explore rounds.",
)
@click.option(
    "--mu",
    type=click.IntRange(min=1),
    default=_DEFAULTS.mu,
    show_default=True,
    help="Rejected exploits before a burst.",
)
@click.option(
    "--nu", type=click.IntRange(min=1), default=_DEFAULTS.nu, show_default=True, help="Longest explore burst."
)
@click.option(
    "--history",
    type=click.Choice(HISTORIES),
    default="full",
    show_default=True,
    help="What the agent may read of the search: the full history, no belief (analysis.md), no "
    "observations (only the incumbent and the last round), or observations through a retriever "
    "(embedding similarity or the Generative Agents rule). See docs/ablations.md.",
)
@click.option(
    "--schedule",
    "schedule_kind",
    type=click.Choice(SCHEDULES),
    default="alternating",
    show_default=True,
    help="The steering of each round: alternating (Algorithm 1, with --n0/--mu/--nu), always explore, "
    "always exploit, or none (no steering, no branch rules, one agent launch for the whole budget).",
)
@click.option("--seed", default=0, show_default=True, help="Training seed of every candidate.")
@click.option("--profile", default="standard", show_default=True, help="Budget profile of the task.")
@click.option(
    "--agent",
    default=SCRIPTED,
    show_default=True,
    help="scripted (offline proposer), claude, codex, gemini, openai (built-in loop over any Chat "
    "Completions endpoint), baseline:eureka|revolve|rf-agent|rstar|shinka (a baseline search method over "
    "the same endpoint), none (persistent: a connected agent commits), or 'command:<shell command>' "
    "(round prompt on stdin, MCP server command in $ARBO_MCP_COMMAND).",
)
@click.option(
    "--agent-env",
    multiple=True,
    metavar="NAME",
    help="A host environment variable the agent may see (its API key); repeat. Nothing else is passed.",
)
@click.option(
    "--agent-arg",
    multiple=True,
    metavar="ARG",
    help="An extra argument for the agent's command line (claude, codex, gemini, and the built-in "
    "scripted and openai proposers, e.g. --temperature 0.7), or a baseline's setting as key=value "
    "(docs/baselines.md); repeat.",
)
@click.option("--model", help="The agent's model (claude, codex, gemini, openai, baseline:*).")
@click.option(
    "--base-url",
    help="Chat Completions endpoint of --agent openai or baseline:*, e.g. http://127.0.0.1:8000/v1.",
)
@click.option(
    "--api-key-env",
    default="OPENAI_API_KEY",
    show_default=True,
    help="Variable holding the API key of --agent openai or baseline:*.",
)
@click.option(
    "--runs-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs"),
    show_default=True,
    help="Folder that holds the run directories.",
)
@click.option("--run-id", help="Name of the run directory [default: <task>-<UTC time>-s<seed>].")
@click.option(
    "--round-timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=1800.0,
    show_default=True,
    help="Seconds per agent run; past it the agent's process group is killed.",
)
@click.option(
    "--agent-sandbox",
    type=click.Choice(["auto", "bwrap", "none"]),
    default="auto",
    show_default=True,
    help="Isolate each agent run with bubblewrap (it sees the workspace, its HOME and the network, never "
    "host/): auto uses it where it works; none runs agents as you.",
)
@click.option(
    "--unsafe-agent",
    is_flag=True,
    help="Run an agent that has a shell (claude, codex, gemini, command:) without a sandbox. It could "
    "then read and forge the run's results.",
)
@click.option(
    "--resume",
    "resume",
    type=click.Path(file_okay=False, path_type=Path),
    help="Continue the run in this directory (or with this id under --runs-dir); other options but "
    "--executor, --ray-address, --ray-wait and the Rerun ones are ignored, except --history and "
    "--schedule, which are refused if they differ from the run's.",
)
@executor_options
@rerun_options
def run(
    task_id: str | None,
    budget: int | None,
    max_attempts: int | None,
    n_max: int | None,
    n0: int,
    mu: int,
    nu: int,
    history: str,
    schedule_kind: str,
    seed: int,
    profile: str,
    agent: str,
    agent_env: tuple[str, ...],
    agent_arg: tuple[str, ...],
    model: str | None,
    base_url: str | None,
    api_key_env: str,
    runs_dir: Path,
    run_id: str | None,
    round_timeout: float,
    agent_sandbox: str,
    unsafe_agent: bool,
    resume: Path | None,
    executor: ExecutorOptions,
    rerun: RerunOptions,
) -> None:
    """Search for a reward: rounds of proposal, training and acceptance until the budget is spent."""
    if resume is not None:
        root = resume if (resume / "run.toml").exists() else runs_dir / resume
        if not (root / "run.toml").exists():
            raise click.BadParameter(f"{resume} is not a run directory (no run.toml)", param_hint="--resume")
        _refuse_changed_switches(root, history=history, schedule=schedule_kind)
    else:
        if task_id is None or budget is None:
            raise click.UsageError("a new run needs --task and --budget (or --resume RUN)")
        try:
            tasks.make(task_id).spec.profile(profile)
        except (tasks.UnknownTaskError, KeyError) as exc:
            raise click.BadParameter(str(exc)) from None
        try:
            isolation = sandbox.resolve(agent_sandbox)
        except agents.SandboxError as exc:
            raise click.BadParameter(str(exc), param_hint="--agent-sandbox") from None
        try:
            if n_max is None:
                n_max = default_n_max(agent, list(agent_arg))
            config = RunConfig(
                run_id=run_id or new_run_id(task_id, seed),
                task=task_id,
                profile=profile,
                seed=seed,
                budget=budget,
                max_attempts=max_attempts or 2 * budget,
                n_max=n_max,
                schedule=ScheduleConfig(kind=schedule_kind, n0=n0, mu=mu, nu=nu),
                history=history,
                agent=agent,
                agent_env=list(agent_env),
                agent_args=list(agent_arg),
                model=model,
                base_url=base_url,
                api_key_env=api_key_env,
                round_timeout=round_timeout,
                isolation=isolation.isolation,
                unsafe_agent=unsafe_agent,
                created=datetime.now(UTC).isoformat(timespec="seconds"),
            )
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None
        refusal = refusal_without_sandbox(config, isolation.reason)
        if refusal is not None:
            raise click.BadParameter(refusal, param_hint="--agent")
        if agent in agents.CLI_AGENTS and agents.find_cli(agent) is None:
            raise click.BadParameter(agents.missing_cli_message(agent), param_hint="--agent")
        if (runs_dir / config.run_id).exists():
            raise click.BadParameter(
                f"{runs_dir / config.run_id} exists: use --resume", param_hint="--run-id"
            )
        root = create_run(runs_dir, config).root
    err = Console(stderr=True)
    try:
        host = Host(
            root,
            rerun=rerun,
            executor=executor,
        )
    except (HostError, WorkspaceError) as exc:
        raise click.ClickException(str(exc)) from None
    err.print(f"run [bold]{root}[/]")
    err.print(_isolation_line(host.config))
    if warning := never_exploits(
        host.config.schedule, host.config.budget, host.config.n_max, host.config.max_attempts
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
    out.print(incumbent_line(host.incumbent, host.samples_used, host.attempts_used, host.config))
    if host.incumbent is not None:
        out.print(f"take it out: {extract_command(root, host.incumbent)}", highlight=False)


def _refuse_changed_switches(root: Path, *, history: str, schedule: str) -> None:
    """A resumed search keeps the switches it started with: a switch given with --resume that differs
    from the one frozen in run.toml is an error, since half a search under each variant measures
    neither. Switches left at their default are not compared (they were not asked for)."""
    ctx = click.get_current_context()
    frozen = read_run_toml(root / "run.toml").variant
    for param, given, kept in (
        ("history", history, frozen.history),
        ("schedule_kind", schedule, frozen.schedule),
    ):
        if ctx.get_parameter_source(param) is click.core.ParameterSource.DEFAULT or given == kept:
            continue
        option = "--" + param.removesuffix("_kind")
        raise click.BadParameter(
            f"{option} {given} differs from this run's {option} {kept} (frozen in {root / 'run.toml'}): "
            f"a run keeps its switches for the whole search. Resume without {option}, or start a new "
            f"run with {option} {given}.",
            param_hint=option,
        )


def _isolation_line(config: RunConfig) -> str:
    if config.agent == NONE:
        return (
            "agent sandbox: the connected agent runs outside arbo (give it no shell on this machine, or its own "
            "user); `arbo serve` runs the server in the sandbox, away from host/"
        )
    if config.isolation == "bwrap":
        return (
            "agent sandbox: bwrap (each agent run sees the workspace, its HOME and the network; never host/)"
        )
    why = sandbox.probe().reason or "--agent-sandbox none was given"
    risk = (
        "it has a shell and could read or forge the run's results (--unsafe-agent)"
        if shell_capable(config.agent)
        else "it is a built-in MCP-only proposer"
    )
    return f"[bold red]agent sandbox: none[/] ({why}); the agent runs as you: {risk}"


if __name__ == "__main__":
    run()
