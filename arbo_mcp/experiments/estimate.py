"""`arbo experiment run SPEC --dry-run`: the plan of an experiment and what it will cost, before any of it.

The plan counts the trainings: each run's candidates (its `budget`), the reference points (the
task's reference reward and second point per task, profile and seed), and the validations (each run's
incumbent on each of `validate_seeds`). For an experiment that has started, it also counts what is
left (samples not spent yet, reference points not kept, validations not made).

The cost is read from the task specs' measured time per candidate, t = `BudgetProfile.seconds` (one
candidate's training and scoring on one core to itself, on the README's machine). A task and profile
without one is named, and its trainings are left out of the totals, which then say so. The formulas
(docs/experiments.md, "The dry run"):

    CPU-hours = sum over (task, profile) of t * (s * candidates + reference trainings + validations) / 3600

where s is the share of its profile a planned candidate trains (`RunWork.share`, `training_share`): 1,
every candidate trains its whole profile; with a training budget of N units (u a profile) s is what N
allows: under `--prune none` the rounds of N_max full trainings it opens, N_max * ceil(N / (N_max u)),
over the candidates; under a stopping rule at most ((N - 1) / u + N_max) over them (a round opens while
less than N is spent, and trains all its candidates). Under a stopping rule s stays 1 otherwise, so the
totals are an upper bound and say "at most": what a rule saves depends on the candidates (see
docs/pruning.md for the replayed shares). A reference point counts as one training when it
trains or simulates the profile's episodes (`reference`, `sparse`, `fixed_time`), and as none when it only
scores (`untrained`, `do_nothing`: a few held-out episodes). For the wall time, with P = --parallel and
S = max(CPUs, P) slots, a run gets c = min(N_max, max(1, S // P)) CPUs and its rounds of N_max
candidates (the last one smaller) each take ceil(candidates / c) * t * s; its validation of V seeds on
min(V, max(1, S // P)) CPUs takes ceil(V / CPUs) * t. The reference points go first, one CPU each:
max(largest t, sum of t / S). The runs then share P lanes: max(longest run, sum over runs / P). The agents'
own time (proposing, between trainings) is not counted: the estimate is of training alone.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from rich.table import Table

import tasks
from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments import validation as va
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.spec import ExperimentSpec
from arbo_mcp.experiments.status import read_status
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.runconfig import RunOptions

SCORES_ONLY = (bl.UNTRAINED, bl.DO_NOTHING)
"""Reference points that train nothing and simulate no training episodes: they only score a policy."""


@dataclass(frozen=True)
class RunWork:
    """One run's trainings: planned, and left to do."""

    key: str
    task: str
    profile: str
    budget: int
    n_max: int
    candidates_left: int
    validations: int
    validations_left: int
    share: float = 1.0
    """Share of its profile each planned candidate trains (`training_share`)."""
    share_left: float = 1.0
    """The same for the candidates left to do."""
    pruned: bool = False
    """The run has a stopping rule: its share is an upper bound."""


@dataclass(frozen=True)
class PointWork:
    """One reference point: whether it counts as a training, and whether it is still to be measured."""

    task: str
    profile: str
    which: str
    left: bool

    @property
    def trains(self) -> bool:
        return self.which not in SCORES_ONLY


@dataclass(frozen=True)
class Plan:
    """What an experiment trains, from its spec (and, once started, its files)."""

    runs: list[RunWork]
    points: list[PointWork]
    started: bool
    """The experiment's folder exists: the `left` counts read what it holds."""


@dataclass(frozen=True)
class Line:
    """The plan of one task and profile, and its cost where the task has a time per candidate."""

    task: str
    profile: str
    seconds: float | None
    runs: int
    candidates: int
    points: int
    validations: int
    cpu_hours: float | None


@dataclass(frozen=True)
class Estimate:
    lines: list[Line]
    cpu_hours: float
    """Over the lines that have a time per candidate."""
    wall_hours: float
    unmeasured: list[str]
    pruned: bool = False
    """Some run has a stopping rule: the totals are upper bounds."""
    """`task (profile)` of the lines without a time per candidate, left out of both totals."""


def plan(spec: ExperimentSpec, layout: ExperimentLayout) -> Plan:
    """The experiment's trainings; reads the experiment's files, if it has any, and writes none."""
    started = layout.root.is_dir()
    runs = []
    for run in spec.runs():
        left, trained = run.run.budget, 0
        validations_left = len(spec.validate_seeds)
        if started:
            status = read_status(run.key, layout.run_root(run.key), run.arm, run.task, run.seed)
            left = 0 if status.finished else max(0, run.run.budget - status.samples)
            trained = status.trained
            if spec.validate_seeds:
                found = va.stage(layout.run_root(run.key), spec.validate_seeds)
                done = found.state not in (*va.TO_MAKE, va.WAITING, va.FAILED)
                validations_left = 0 if done else validations_left
        runs.append(
            RunWork(
                run.key,
                run.task,
                run.profile,
                run.run.budget,
                run.n_max,
                left,
                len(spec.validate_seeds),
                validations_left,
                share=training_share(run.run, run.run.budget),
                share_left=training_share(run.run, left, trained),
                pruned=run.run.prune != "none",
            )
        )
    points = []
    for task, profile, seed in sorted({(r.task, r.profile, r.seed) for r in spec.runs()}):
        for which in bl.shipped_rewards(task):
            points.append(
                PointWork(task, profile, which, not started or _not_kept(layout, task, profile, which, seed))
            )
    return Plan(runs, points, started)


def training_share(options: RunOptions, candidates: int, trained: int = 0) -> float:
    """s: the share of its profile each of `candidates` planned candidates trains, where a training
    budget (`trained` of it already spent) allows fewer full trainings; 1 without one (the module says
    how)."""
    if options.train_budget is None or candidates == 0:
        return 1.0
    left = options.train_budget - trained
    if left <= 0:
        return 0.0
    budget = tasks.make(options.task).spec.profile(options.profile)
    units = budget.episodes or budget.timesteps
    if options.prune == "none":
        trainings = options.n_max * math.ceil(left / (options.n_max * units))
    else:
        trainings = (left - 1) / units + options.n_max
    return min(1.0, trainings / candidates)


def _not_kept(layout: ExperimentLayout, task: str, profile: str, which: str, seed: int) -> bool:
    try:
        return bl.read(layout, bl.Baseline(task, profile, which, seed)) is None
    except HostError:  # a file that does not verify: the runner refuses it, and it is not measured
        return False


def estimate(plan: Plan, parallel: int, cpus: int, left: bool = False) -> Estimate:
    """The CPU-hours and wall time of the plan (or of what is left of it) at `parallel` runs at once."""
    slots = max(cpus, parallel)
    per_run = max(1, slots // parallel)
    seconds = {(r.task, r.profile): _seconds(r.task, r.profile) for r in plan.runs}
    lines = []
    for task, profile in dict.fromkeys((r.task, r.profile) for r in plan.runs):
        t = seconds[(task, profile)]
        runs = [r for r in plan.runs if (r.task, r.profile) == (task, profile)]
        candidates = sum(r.candidates_left if left else r.budget for r in runs)
        trained = sum(r.candidates_left * r.share_left if left else r.budget * r.share for r in runs)
        points = sum(
            p.trains and (p.left or not left) for p in plan.points if (p.task, p.profile) == (task, profile)
        )
        validations = sum(r.validations_left if left else r.validations for r in runs)
        cpu = None if t is None else t * (trained + points + validations) / 3600
        lines.append(Line(task, profile, t, len(runs), candidates, points, validations, cpu))
    point_seconds = [
        seconds[(p.task, p.profile)]
        for p in plan.points
        if p.trains and (p.left or not left) and seconds.get((p.task, p.profile)) is not None
    ]
    run_seconds = [
        _run_wall(r, seconds[(r.task, r.profile)], per_run, left)
        for r in plan.runs
        if seconds[(r.task, r.profile)] is not None
    ]
    wall = _lanes(point_seconds, slots) + _lanes(run_seconds, parallel)
    return Estimate(
        lines,
        sum(line.cpu_hours or 0.0 for line in lines),
        wall / 3600,
        [f"{line.task} ({line.profile})" for line in lines if line.seconds is None],
        pruned=any(r.pruned for r in plan.runs),
    )


def _seconds(task: str, profile: str) -> float | None:
    return tasks.make(task).spec.profile(profile).seconds


def _run_wall(run: RunWork, t: float, per_run: int, left: bool) -> float:
    """One run's training time on its CPUs: its rounds one after another, then its validation."""
    cpus = min(run.n_max, per_run)
    candidates = run.candidates_left if left else run.budget
    full, last = divmod(candidates, run.n_max)
    rounds = [run.n_max] * full + ([last] if last else [])
    searching = sum(math.ceil(size / cpus) for size in rounds) * t * (run.share_left if left else run.share)
    seeds = run.validations_left if left else run.validations
    validating = math.ceil(seeds / min(seeds, per_run)) * t if seeds else 0.0
    return searching + validating


def _lanes(jobs: Iterable[float], lanes: int) -> float:
    """Jobs spread over `lanes` at once: no less than the longest, nor than the total shared evenly."""
    jobs = list(jobs)
    return max(max(jobs), sum(jobs) / lanes) if jobs else 0.0


def estimate_table(found: Estimate, title: str) -> Table:
    """One line per task and profile: the trainings, the time per candidate and the CPU-hours."""
    table = Table(title=title, title_justify="left")
    for name in ("task", "profile", "runs", "candidates", "reference trainings", "validations"):
        table.add_column(name, justify="left" if name in ("task", "profile") else "right")
    table.add_column("time per candidate", justify="right")
    table.add_column("CPU-hours", justify="right")
    for line in found.lines:
        table.add_row(
            line.task,
            line.profile,
            str(line.runs),
            str(line.candidates),
            str(line.points),
            str(line.validations),
            "not measured" if line.seconds is None else f"{line.seconds / 60:.1f} min",
            "n/a" if line.cpu_hours is None else f"{line.cpu_hours:.2f}",
        )
    return table


def summary(found: Estimate, parallel: int, where: str) -> str:
    """The totals in a sentence, saying what they leave out."""
    about = "at most" if found.pruned else "about"
    text = (
        f"{about} {found.cpu_hours:.1f} CPU-hours of training, {_hours(found.wall_hours)} of wall time at "
        f"--parallel {parallel} on {where} (agents' own time not counted)"
    )
    if found.pruned:
        text += (
            "; a stopping rule (--prune) trains some candidates less than their profile, which the totals "
            "count whole: docs/pruning.md has the shares it saved on recorded searches"
        )
    if found.unmeasured:
        text += (
            f"; not counted: {', '.join(found.unmeasured)}, which has no measured time per candidate "
            "(BudgetProfile.seconds), so the totals are a lower bound"
        )
    return text


def _hours(hours: float) -> str:
    return f"{hours * 60:.0f} min" if hours < 1 else f"{hours:.1f} h"
