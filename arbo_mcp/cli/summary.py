"""`arbo summary RUN`: a run's rounds and its incumbent, read from the host's observation log.

`arbo run` prints the same table when the search ends; this command prints it for any run, finished,
running or crashed, as a table or (`--json`) as the observation lines' own fields without the curves.
Both say what the search cost: the training its candidates spent (in the task's budget unit), how many
a stopping rule ended early, and their CPU-hours (host/spending.py), all read from the log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
from rich.table import Table

from arbo_mcp.cli.run_dir import RunDir, runs_dir_option
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.loop import incumbent_of
from arbo_mcp.host.runconfig import RunConfig, read_run_toml
from arbo_mcp.host.spending import Spent, spent_line, unit_of
from arbo_mcp.host.tables import listing, print_json, print_table, stdout_console
from arbo_mcp.workspace import Incumbent, Observation, ObservationLog, RunLayout, WorkspaceError

__all__ = ["extract_command", "incumbent_line", "summary", "summary_table", "tokens_line", "unit_name"]


@click.command("summary")
@click.argument("run", type=RunDir())
@runs_dir_option
@click.option("--json", "as_json", is_flag=True, help="Print the rounds and the incumbent as JSON.")
def summary(run: Path, runs_dir: Path, as_json: bool) -> None:
    """Print RUN's rounds (mode, decision, best score, budget, branch, commit, events) and its incumbent,
    with the command that takes the incumbent's reward file out of the workspace's git history."""
    root = run
    layout = RunLayout(root)
    try:
        config = read_run_toml(layout.run_toml)
    except HostError as error:
        raise click.ClickException(str(error)) from None
    try:
        observations = ObservationLog(layout.observations).read()
    except (WorkspaceError, OSError) as error:
        raise click.ClickException(f"cannot read {layout.observations}: {error}") from None
    incumbent = incumbent_of(observations)
    samples = observations[-1].samples_used if observations else 0
    attempts = observations[-1].attempts_used if observations else 0
    if as_json:
        print_json(summary_json(root, config, observations, incumbent))
        return
    import tasks

    key = tasks.make(config.task).spec.metric.key if config.task in tasks.registered() else "score"
    out = stdout_console()
    print_table(summary_table(observations, key), out)
    if (line := tokens_line(observations)) is not None:
        out.print(line)
    out.print(spent_line(Spent.of(observations), config, unit_name(config)))
    out.print(incumbent_line(incumbent, samples, attempts, config))
    if incumbent is not None:
        out.print(f"take it out: {extract_command(root, incumbent)}", highlight=False)


def summary_json(
    root: Path, config: RunConfig, observations: list[Observation], incumbent: Incumbent | None
) -> dict[str, Any]:
    """The run as JSON: the observation lines' fields (their published names), candidates without curves,
    and what the search cost."""
    rounds = []
    for o in observations:
        line = o.model_dump(mode="json", exclude={"raw"})
        line["candidates"] = [
            c.model_dump(mode="json", exclude={"series", "train_log", "metrics"}) for c in o.raw.candidates
        ]
        rounds.append(line)
    return {
        "run": str(root),
        "task": config.task,
        "profile": config.profile,
        "seed": config.seed,
        "budget": config.budget,
        "max_attempts": config.max_attempts,
        "samples_used": observations[-1].samples_used if observations else 0,
        "attempts_used": observations[-1].attempts_used if observations else 0,
        "prune": config.prune,
        "train_budget": config.train_budget,
        **spent_json(Spent.of(observations), config),
        "incumbent": None
        if incumbent is None
        else {**incumbent.model_dump(mode="json"), "extract": extract_command(root, incumbent)},
        "rounds": rounds,
    }


def spent_json(spent: Spent, config: RunConfig) -> dict[str, Any]:
    """What a run cost, as `--json` gives it."""
    return {
        "trained": spent.trained,
        "train_unit": unit_name(config),
        "stopped": spent.stopped,
        "cpu_seconds": spent.cpu_seconds,
        "cpu_hours": spent.cpu_hours,
    }


def unit_name(config: RunConfig) -> str:
    """The run's budget unit (`timesteps` or `training episodes`); `units` for a task not registered here."""
    import tasks

    if config.task not in tasks.registered():
        return "units"
    return unit_of(tasks.make(config.task).spec.profile(config.profile))


def extract_command(root: Path, incumbent: Incumbent) -> str:
    """The git command that prints the incumbent's reward file as it was committed (and so trained)."""
    return f"git -C {root / 'workspace'} show {incumbent.commit[:12]}:{incumbent.file}"


def summary_table(observations: list[Observation], key: str) -> Table:
    """One row per round; the metric column is the round's best score (the observation line's `reward`,
    over its fully trained candidates); `stopped` (candidates a stopping rule ended early) where any was."""
    with_tokens = any(o.tokens is not None for o in observations)
    with_stops = any(c.stopped_at is not None for o in observations for c in o.raw.candidates)
    columns = ["round", "mode", "decision", key, "samples", "attempts", "branch", "commit", "events"]
    rows = []
    for o in observations:
        rows.append(
            [
                str(o.round),
                o.mode,
                o.decision,
                "-" if o.reward is None else f"{o.reward:.4f}",
                str(o.samples_used),
                str(o.attempts_used),
                o.branch or "-",
                (o.commit or "-")[:12],
                ", ".join(e.kind for e in o.events) or "-",
                *([str(sum(c.stopped_at is not None for c in o.raw.candidates))] if with_stops else []),
                *([_tokens(o)] if with_tokens else []),
            ]
        )
    if with_stops:
        columns.append("stopped")
    if with_tokens:
        columns.append("tokens in/out")
    return listing(*columns, keys=1, rows=rows)


def _tokens(o: Observation) -> str:
    if o.tokens is None:
        return "-"
    return f"{o.tokens.prompt_tokens or 0:,}/{o.tokens.completion_tokens or 0:,}"


def tokens_line(observations: list[Observation]) -> str | None:
    """Tokens per attempted candidate over the search (the paper's Table 9), if the agent reported any."""
    reported = [o for o in observations if o.tokens is not None]
    if not reported:
        return None
    prompt = sum(o.tokens.prompt_tokens or 0 for o in reported)
    completion = sum(o.tokens.completion_tokens or 0 for o in reported)
    candidates = sum(len(o.raw.candidates) for o in observations)
    per = "" if not candidates else f", {(prompt + completion) / candidates:,.0f} per attempted candidate"
    return f"tokens: {prompt:,} prompt + {completion:,} completion over {len(reported)} rounds{per}"


def incumbent_line(incumbent: Incumbent | None, samples: int, attempts: int, config: RunConfig) -> str:
    spent = f"{samples}/{config.budget} samples, {attempts}/{config.max_attempts} attempts"
    if incumbent is None:
        return f"no incumbent ({spent})"
    return f"incumbent: {incumbent.file} score {incumbent.score:.4f} at {incumbent.commit[:12]} ({spent})"
