"""The report's tables, each computed from the observation logs (and the baselines) of one task.

Every number is defined in docs/experiments.md, "The report". Scores are the task's acceptance metric
(higher is better for every built-in task); a mean is over seeds unless a table says otherwise.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import get_args

from arbo_mcp.experiments.reference_points import REFERENCE
from arbo_mcp.experiments.report.data import LABELS, POINTS, Arm, Inputs, Run, task_spec
from arbo_mcp.host.spending import unit_of
from arbo_mcp.workspace import FailureKind

NA = "n/a"


@dataclass
class Table:
    """One table of the report, as text cells."""

    key: str
    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)
    note: str = ""


def fmt(value: float | None, digits: int = 3) -> str:
    return NA if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def final_bests(runs: list[Run]) -> list[float]:
    return [b for b in (r.final_best() for r in runs) if b is not None]


def arm_final_mean(arm: Arm, task: str) -> float | None:
    """The arm's final best at the budget, averaged over its seeds (runs with no score left out)."""
    return mean(final_bests(arm.on(task)))


def baselines_table(inputs: Inputs, task: str) -> Table:
    seeds = sorted({r.seed for a in inputs.arms for r in a.on(task)})
    table = Table(
        "baselines",
        "The task's shipped rewards, trained like any candidate (same profile and seeds)",
        ["reward", *[f"seed {s}" for s in seeds], "mean"],
    )
    for which in POINTS:
        found = dict(inputs.baseline_scores(task, which))
        if not found:
            continue
        cells = []
        for seed in seeds:
            record = found.get(seed)
            cells.append(
                "not measured"
                if record is None
                else fmt(record.score)
                if record.ok
                else f"failed ({record.error.kind})"
            )
        table.rows.append([which, *cells, fmt(inputs.baseline_mean(task, which))])
    if not table.rows:
        table.note = "No baseline was measured (the report was made with --no-measure-baselines)."
    return table


def final_best_table(inputs: Inputs, task: str) -> Table:
    table = Table(
        "final_best",
        "Final best score at the budget, per arm (mean and spread over seeds)",
        ["arm", "seeds", "samples", "final best (mean)", "std", "min", "max"],
        note="std is the sample standard deviation over seeds (n/a with one seed).",
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        bests = final_bests(runs)
        unfinished = [r for r in runs if not r.finished]
        seeds = ", ".join(str(r.seed) for r in runs)
        if unfinished:
            seeds += f" ({len(unfinished)} unfinished)"
        if len(bests) < len(runs):
            seeds += f" ({len(runs) - len(bests)} without a score)"
        samples = ", ".join(f"{r.samples}/{r.config.budget}" for r in runs)
        table.rows.append(
            [
                arm.name,
                seeds,
                samples,
                fmt(mean(bests)),
                fmt(statistics.stdev(bests) if len(bests) > 1 else None),
                fmt(min(bests) if bests else None),
                fmt(max(bests) if bests else None),
            ]
        )
    return table


def cost_table(inputs: Inputs, task: str) -> Table:
    """What each arm's searches cost in training and CPU, read from the candidates' records."""
    units = sorted(
        {unit_of(task_spec(task).profile(r.config.profile)) for a in inputs.arms for r in a.on(task)}
    )
    table = Table(
        "cost",
        "Training and CPU per arm (summed over each run's candidates)",
        [
            "arm",
            "runs",
            "trained",
            "stopped early",
            "trained per run",
            "share of full training",
            "CPU-hours",
            "CPU-hours per run",
        ],
        note=(
            f"trained: the candidates' `trained` ({', '.join(units)}), summed; share of full training: that "
            "over what the same candidates would have trained with no stopping rule (each one that trained, "
            "its whole profile; a repeat trains nothing); CPU-hours: the candidates' processes (learner, "
            "reward worker, scorer), not the agents' own time."
        ),
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        spent = [r.spent for r in runs]
        attempted = [(r, c) for r in runs for c in r.candidates()]
        full = sum(_full_training(r, c) for r, c in attempted)
        trained = sum(s.trained for s in spent)
        cpu = sum(s.cpu_hours for s in spent)
        table.rows.append(
            [
                arm.name,
                str(len(runs)),
                f"{trained:,}",
                f"{sum(s.stopped for s in spent)} of {len(attempted)}",
                f"{trained / len(runs):,.0f}",
                fmt(trained / full if full else None, 2),
                fmt(cpu, 2),
                fmt(cpu / len(runs), 2),
            ]
        )
    return table


def _full_training(run: Run, candidate) -> int:
    """What a candidate would have trained with no stopping rule: its `trained`, or the whole profile's
    units for one a rule stopped."""
    if candidate.stopped_at is None:
        return candidate.trained
    budget = task_spec(run.task).profile(run.config.profile)
    return budget.episodes or budget.timesteps


def quartiles(run: Run) -> tuple[list[float], list[float]]:
    """Scores of the candidates in the first and the last quarter of the run's budget (by sample)."""
    quarter = math.ceil(run.config.budget / 4)
    first, last = [], []
    for index, candidate in enumerate(run.candidates(), start=1):
        if not candidate.ok:
            continue
        if index <= quarter:
            first.append(candidate.score)
        if index > run.config.budget - quarter:
            last.append(candidate.score)
    return first, last


def candidates_table(inputs: Inputs, task: str) -> Table:
    thresholds = task_spec(task).thresholds
    table = Table(
        "candidates",
        "Every proposed candidate, pooled over seeds",
        [
            "arm",
            "attempted",
            "scored",
            "mean score",
            *[f"share >= {t:g}" for t in thresholds],
            "first quarter mean",
            "last quarter mean",
        ],
        note=(
            "mean score: over the scored candidates (duplicates included, failures have no score); "
            "share >= t: of the attempted candidates, failures count as not clearing; the quarters are "
            "the first and last ceil(budget/4) samples of each run."
            + ("" if thresholds else " The task defines no thresholds.")
        ),
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        attempted = [c for r in runs for c in r.candidates()]
        scores = [c.score for c in attempted if c.ok]
        shares = [
            fmt(sum(s >= t for s in scores) / len(attempted) if attempted else None, 2) for t in thresholds
        ]
        first = [s for r in runs for s in quartiles(r)[0]]
        last = [s for r in runs for s in quartiles(r)[1]]
        table.rows.append(
            [
                arm.name,
                str(len(attempted)),
                str(len(scores)),
                fmt(mean(scores)),
                *shares,
                fmt(mean(first)),
                fmt(mean(last)),
            ]
        )
    return table


def failures_table(inputs: Inputs, task: str) -> Table:
    kinds = list(get_args(FailureKind))
    table = Table(
        "failures",
        "Failures by kind, pooled over seeds",
        ["arm", *kinds, "duplicate", "no-commit rounds"],
        note="duplicate: a candidate whose normalised code was scored before (its score is copied, it costs a sample).",
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        attempted = [c for r in runs for c in r.candidates()]
        counts = [sum(1 for c in attempted if c.error is not None and c.error.kind == k) for k in kinds]
        duplicates = sum(1 for c in attempted if c.duplicate)
        no_commit = sum(1 for r in runs for o in r.observations if o.decision == "no_commit")
        table.rows.append([arm.name, *map(str, counts), str(duplicates), str(no_commit)])
    return table


def tokens_table(inputs: Inputs, task: str) -> Table:
    table = Table(
        "tokens",
        "Tokens the proposer reported, per attempted candidate",
        ["arm", "rounds reporting", "prompt", "completion", "per attempted candidate"],
        note="(prompt + completion) over every round that reported tokens, divided by every attempted candidate.",
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        reported = [o.tokens for r in runs for o in r.observations if o.tokens is not None]
        attempted = sum(len(r.candidates()) for r in runs)
        prompt = sum(t.prompt_tokens or 0 for t in reported)
        completion = sum(t.completion_tokens or 0 for t in reported)
        per = (prompt + completion) / attempted if reported and attempted else None
        table.rows.append(
            [
                arm.name,
                str(len(reported)),
                f"{prompt:,}" if reported else NA,
                f"{completion:,}" if reported else NA,
                NA if per is None else f"{per:,.0f}",
            ]
        )
    return table


def normalised_table(inputs: Inputs, task: str) -> Table:
    reference = inputs.baseline_mean(task, REFERENCE)
    means = {a.name: arm_final_mean(a, task) for a in inputs.arms if a.on(task)}
    known = [m for m in means.values() if m is not None]
    top = max(known) if known else None
    table = Table(
        "normalised",
        "Normalised score by backbone: (best - reference) / (best arm - reference)",
        ["arm", "final best (mean)", "normalised"],
        note=(
            f"reference = the reference reward's mean score ({fmt(reference)}); best arm = the highest "
            f"mean final best of any arm ({fmt(top)}). 1 is the best arm, 0 the reference, below 0 worse "
            "than the reference."
        ),
    )
    for name, value in means.items():
        if reference is None or value is None or top is None or top <= reference:
            normalised = None
        else:
            normalised = (value - reference) / (top - reference)
        table.rows.append([name, fmt(value), fmt(normalised)])
    if reference is None:
        table.note = "n/a: the reference reward was not measured on this task. " + table.note
    elif top is not None and top <= reference:
        table.note = "n/a: no arm beat the reference reward, so there is no gain to share out. " + table.note
    return table


def ablation_table(inputs: Inputs, task: str) -> Table:
    which, second = inputs.second(task)
    named = LABELS[which]
    means = {a.name: arm_final_mean(a, task) for a in inputs.arms if a.on(task)}
    full = means.get(inputs.full_method)
    gain = None if full is None or second is None else full - second
    table = Table(
        "ablation",
        f"Ablation loss: each arm's loss as a share of the full method's ({inputs.full_method}) gain over the {named}",
        ["arm", "final best (mean)", "loss share"],
        note=(
            f"loss share = (full - arm) / (full - {which}), with full = {fmt(full)} (arm {inputs.full_method}) "
            f"and {which} = the {named}'s mean score ({fmt(second)}). 0: no loss; 1: the whole gain lost; "
            "below 0: better than the full method."
        ),
    )
    for name, value in means.items():
        loss = None if value is None or gain is None or gain <= 0 else (full - value) / gain
        table.rows.append([name, fmt(value), fmt(loss)])
    if second is None:
        table.note = (
            "n/a: no second reference point (sparse reward, fixed-time programme, do-nothing operator, "
            "untrained policy) was measured on this task. " + table.note
        )
    elif gain is not None and gain <= 0:
        table.note = f"n/a: the full method did not beat the {named}. " + table.note
    return table


def task_tables(inputs: Inputs, task: str) -> list[Table]:
    return [
        baselines_table(inputs, task),
        final_best_table(inputs, task),
        cost_table(inputs, task),
        candidates_table(inputs, task),
        failures_table(inputs, task),
        tokens_table(inputs, task),
        normalised_table(inputs, task),
        ablation_table(inputs, task),
    ]
