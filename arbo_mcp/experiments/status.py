"""Where each run of an experiment stands, read from its files alone: the table of `status` and `run`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rich.table import Table

from arbo_mcp.experiments.validation import ValidationStage
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.host.spending import Spent
from arbo_mcp.workspace import (
    ChainBrokenError,
    Observation,
    RoundFileError,
    RunLayout,
    read_observations,
    read_round,
)

PENDING, RUNNING, FINISHED, STOPPED, FAILED, WAITING = (
    "pending",
    "running",
    "finished",
    "stopped",
    "failed",
    "waiting",
)
"""States of a run in the table. `stopped`: started, unfinished, no host alive (run again to resume);
`waiting`: an earlier host of the run still holds its lock."""


@dataclass
class RunStatus:
    """One line of the table."""

    key: str
    arm: str
    task: str
    seed: int
    budget: int | None = None
    samples: int = 0
    attempts: int = 0
    max_attempts: int | None = None
    train_budget: int | None = None
    """The run's --train-budget, in the task's budget unit; None without one."""
    trained: int = 0
    """Training its candidates spent, in the task's budget unit (host/spending.py)."""
    stopped: int = 0
    """Candidates a stopping rule ended early."""
    cpu_hours: float = 0.0
    """CPU-hours of its candidates' processes."""
    round: int | None = None
    mode: str | None = None
    best: float | None = None
    state: str = PENDING
    note: str = ""
    validation: ValidationStage | None = None
    """The run's validation stage; None when the spec asks for none (no `validate_seeds`)."""

    @property
    def finished(self) -> bool:
        return self.budget is not None and (
            self.samples >= self.budget
            or (self.max_attempts is not None and self.attempts >= self.max_attempts)
            or (self.train_budget is not None and self.trained >= self.train_budget)
        )


def started(root: Path) -> bool:
    """True once the host has journalled anything: before that a run directory holds nothing spent."""
    return (RunLayout(root).journal).exists()


def read_status(key: str, root: Path, arm: str, task: str, seed: int) -> RunStatus:
    """The run's counts, round and best score so far; a run not created yet is `pending`."""
    status = RunStatus(key, arm, task, seed)
    layout = RunLayout(root)
    if not layout.run_toml.exists():
        return status
    try:
        config = read_run_toml(layout.run_toml)
    except HostError as exc:
        status.state, status.note = FAILED, str(exc)
        return status
    status.budget, status.max_attempts = config.budget, config.max_attempts
    status.train_budget = config.train_budget
    try:
        observations = read_observations(layout.observations)
    except ChainBrokenError as exc:
        status.state, status.note = FAILED, str(exc)
        return status
    _count(status, observations)
    try:
        current = read_round(layout)
        status.round, status.mode = current.round, current.mode
    except RoundFileError:
        pass
    status.state = FINISHED if status.finished else (STOPPED if started(root) else PENDING)
    return status


def _count(status: RunStatus, observations: list[Observation]) -> None:
    spent = Spent.of(observations)
    status.trained, status.stopped, status.cpu_hours = spent.trained, spent.stopped, spent.cpu_hours
    if observations:
        status.samples = observations[-1].samples_used
        status.attempts = observations[-1].attempts_used
        status.round, status.mode = observations[-1].round, observations[-1].mode
    scores = [c.score for o in observations for c in o.raw.candidates if c.fully_trained]
    status.best = max(scores) if scores else None


_STYLE = {RUNNING: "bold cyan", FINISHED: "green", FAILED: "bold red", WAITING: "yellow", STOPPED: "yellow"}


def status_table(rows: list[RunStatus], title: str | None = None, costs: bool = False) -> Table:
    """arm, task, seed, state, round, samples, attempts, (with `costs`) training spent and CPU-hours, best
    so far and the validation: one line per run. The runner's live table leaves the costs to its line
    per arm (`arms_line`), so that its notes keep their width."""
    many_tasks = len({r.task for r in rows}) > 1
    validated = any(r.validation is not None for r in rows)
    table = Table(title=title, title_justify="left")
    names = ("arm", *(["task"] if many_tasks else []), "seed", "state", "round", "samples", "attempts")
    for name in (*names, *(("trained", "CPU-h") if costs else ())):
        right = name in ("seed", "samples", "attempts", "trained", "CPU-h")
        table.add_column(name, justify="right" if right else "left")
    table.add_column("best so far", justify="right")
    if validated:
        table.add_column("validation", justify="right")
    table.add_column("note", overflow="fold")
    for r in rows:
        table.add_row(
            r.arm,
            *([r.task] if many_tasks else []),
            str(r.seed),
            f"[{_STYLE.get(r.state, '')}]{r.state}[/]" if r.state in _STYLE else r.state,
            "-" if r.round is None else f"{r.round} ({r.mode})",
            "-" if r.budget is None else f"{r.samples}/{r.budget}",
            "-" if r.max_attempts is None else f"{r.attempts}/{r.max_attempts}",
            *((_trained_cell(r), f"{r.cpu_hours:.2f}") if costs else ()),
            "-" if r.best is None else f"{r.best:.4f}",
            *([_validation_cell(r.validation)] if validated else []),
            _note(r),
        )
    return table


def _trained_cell(r: RunStatus) -> str:
    """Training spent (of the training budget, where the run has one), and the candidates stopped early."""
    of = "" if r.train_budget is None else f"/{r.train_budget:,}"
    return f"{r.trained:,}{of}" + (f" ({r.stopped} stopped)" if r.stopped else "")


def _validation_cell(stage: ValidationStage | None) -> str:
    if stage is None:
        return "-"
    shown = stage.shown()
    style = _STYLE.get({"validated": FINISHED, "untrusted": FAILED}.get(stage.state, stage.state), "")
    return f"[{style}]{shown}[/]" if style else shown


def _note(r: RunStatus) -> str:
    """The run's note, and its validation's where the validation has something to say."""
    stage = r.validation
    if stage is None or not stage.note or stage.state in ("waiting", "validated"):
        return r.note
    return "; ".join(n for n in (r.note, f"validation: {stage.note}") if n)


def validated_count(rows: list[RunStatus]) -> str:
    """`, k/n validated` for a title, where the spec asks for validation; else nothing."""
    stages = [r.validation for r in rows if r.validation is not None]
    if not stages:
        return ""
    return f", {sum(v.state == 'validated' for v in stages)}/{len(stages)} validated"


def arm_totals(rows: list[RunStatus]) -> list[dict]:
    """Per arm and task (a task's training is in its own unit): runs, training spent, candidates stopped
    early and CPU-hours, summed over the rows' runs."""
    totals: dict[tuple[str, str], dict] = {}
    for r in rows:
        total = totals.setdefault(
            (r.arm, r.task),
            {"arm": r.arm, "task": r.task, "runs": 0, "trained": 0, "stopped": 0, "cpu_hours": 0.0},
        )
        total["runs"] += 1
        total["trained"] += r.trained
        total["stopped"] += r.stopped
        total["cpu_hours"] += r.cpu_hours
    return list(totals.values())


def arms_line(rows: list[RunStatus]) -> str:
    """`spent per arm: none on pusher 3,000,000 trained, 1.20 CPU-h; ...`: the cost of each arm so far."""
    parts = [
        f"{t['arm']} on {t['task']} {t['trained']:,} trained"
        + (f" ({t['stopped']} stopped)" if t["stopped"] else "")
        + f", {t['cpu_hours']:.2f} CPU-h"
        for t in arm_totals(rows)
    ]
    return "spent per arm: " + "; ".join(parts)
