"""The report's inference tables: IQM with bootstrap intervals per arm, the selection gap, P(A > B) for
every pair of arms with a sentence that says whether they are separated, and, for an experiment over
several tasks, normalised scores aggregated over tasks.

The statistics are `arbo_mcp.experiments.report.stats` (rliable's definitions); every number is
defined in docs/experiments.md, "The report". The headline score of a task is the validated one where
every run of it that scored has a usable validation, else the final best (`Inputs.headline`).
"""

from __future__ import annotations

import itertools

from arbo_mcp.experiments.reference_points import REFERENCE
from arbo_mcp.experiments.report.data import LABELS, Headline, Inputs
from arbo_mcp.experiments.report.stats import (
    POWER,
    Bootstrap,
    Estimate,
    improvement_estimate,
    iqm_estimate,
    seeds_needed,
    smallest_p,
)
from arbo_mcp.experiments.report.tables import NA, Table, fmt, mean

ALL_TASKS = "all tasks"
"""The section (and tables.json key) of the numbers over every task."""


def cell(estimate: Estimate | None, digits: int = 3) -> str:
    if estimate is None:
        return NA
    if estimate.low is None:
        return f"{fmt(estimate.point, digits)} [n/a: one run]"
    return f"{fmt(estimate.point, digits)} [{fmt(estimate.low, digits)}, {fmt(estimate.high, digits)}]"


def method(boot: Bootstrap) -> str:
    return (
        f"{boot.confidence:.0%} intervals: stratified bootstrap over runs (per task), percentile method, "
        f"{boot.resamples:,} resamples, seed {boot.seed}."
    )


def scores_of(inputs: Inputs, task: str, kind: Headline) -> list[tuple[str, list[float]]]:
    """(arm, its runs' scores of this kind on the task) for every arm with at least one."""
    found = []
    for arm in inputs.arms:
        scores = [s for r in arm.on(task) if (s := r.headline(kind)) is not None]
        if scores:
            found.append((arm.name, scores))
    return found


def arm_estimates(inputs: Inputs, task: str, kind: Headline, boot: Bootstrap) -> dict[str, Estimate]:
    """Each arm's IQM of this score on the task, with its interval (the table's and the figure's)."""
    return {
        name: iqm_estimate([s], f"iqm|{task}|{name}|{kind}", boot)
        for name, s in scores_of(inputs, task, kind)
    }


def scores_table(inputs: Inputs, task: str, boot: Bootstrap) -> Table:
    headline = inputs.headline(task)
    table = Table(
        "scores",
        f"IQM per arm with {boot.confidence:.0%} intervals; headline score: {headline}",
        [
            "arm",
            "seeds",
            "final best (mean)",
            "final best IQM [CI]",
            "validated runs",
            "validated (mean)",
            "validated IQM [CI]",
            "selection gap",
        ],
    )
    notes = []
    finals, validated = (
        arm_estimates(inputs, task, "final best", boot),
        arm_estimates(inputs, task, "validated", boot),
    )
    for arm in inputs.arms:
        runs = arm.on(task)
        if not runs:
            continue
        scored = [s for r in runs if (s := r.final_best()) is not None]
        checked = [r for r in runs if r.validated() is not None and r.final_best() is not None]
        table.rows.append(
            [
                arm.name,
                str(len(scored)),
                fmt(mean(scored)),
                cell(finals.get(arm.name)),
                f"{len(checked)}/{len(runs)}",
                fmt(mean([r.validated() for r in checked])),
                cell(validated.get(arm.name)),
                fmt(mean([r.final_best() - r.validated() for r in checked])),
            ]
        )
        notes += [r.validation_note for r in runs if r.validation_note]
    table.note = " ".join(
        [
            "IQM: the mean of the middle half of the runs' scores (int(n/4) cut at each end); "
            f"{method(boot)} validated: the incumbent's mean score over the validation seeds "
            "(host/validation.json); selection gap: the mean over validated runs of final best - validated.",
            _headline_note(inputs, task, headline),
            *notes,
        ]
    )
    return table


def _headline_note(inputs: Inputs, task: str, headline: Headline) -> str:
    if headline == "validated":
        return "The headline score is the validated one: every run that scored has a validation."
    runs = [r for a in inputs.arms for r in a.on(task) if r.final_best() is not None]
    done = sum(r.validated() is not None for r in runs)
    return (
        f"The headline score is the final best: {done} of {len(runs)} runs that scored have a usable "
        "validation, and the validated score stands in only when all do."
    )


def verdict(a: str, b: str, estimate: Estimate, sizes: list[tuple[int, int]], boot: Bootstrap) -> str:
    """The sentence of one pair: who beats whom, or how many seeds would be needed to tell.

    `sizes` holds (A's runs, B's runs) per task compared."""
    p, low, high = estimate.point, estimate.low, estimate.high
    floor = smallest_p(sizes)
    possible = floor < 1 - boot.confidence
    if possible and low is not None and low > 0.5:
        return f"{a} beats {b} (P = {p:.2f} [{low:.2f}, {high:.2f}])"
    if possible and high is not None and high < 0.5:
        return f"{b} beats {a} (P = {1 - p:.2f} [{1 - high:.2f}, {1 - low:.2f}])"
    n_a, n_b = min(n for n, _ in sizes), min(m for _, m in sizes)
    n = ("1 seed" if n_a == 1 else f"{n_a} seeds") if n_a == n_b else f"{n_a} and {n_b} seeds"
    shown = f"P = {p:.2f}" + ("" if low is None else f" [{low:.2f}, {high:.2f}]")
    head = f"{a} and {b} are not separated at {boot.confidence:.0%} with {n} ({shown})"
    joint = ":"
    if not possible:
        head += (
            f": no test can separate arms with so few seeds (the smallest attainable p-value is {floor:.2f})"
        )
        joint = ";"
    needed = seeds_needed(p, POWER, boot.confidence)
    if needed is None:
        return f"{head}{joint} they are even, so no number of seeds would be expected to separate them"
    return f"{head}{joint} about {max(needed, n_a + 1, n_b + 1)} seeds per arm would be needed at the observed spread"


def pairwise_table(inputs: Inputs, tasks: list[str], boot: Bootstrap) -> Table:
    """P(A > B) on the headline score over `tasks` (the mean over tasks), for every pair of arms."""
    headline = _common_headline(inputs, tasks)
    where = tasks[0] if len(tasks) == 1 else ALL_TASKS
    table = Table(
        "pairwise",
        f"Probability of improvement P(A > B) on the {headline} score, every pair of arms",
        ["pair", "P(A > B)", "CI", "seeds (A, B)", "verdict"],
    )
    arms = [a for a in inputs.arms if any(r.headline(headline) is not None for t in tasks for r in a.on(t))]
    full = [a for a in arms if a.name == inputs.full_method]
    ordered = full + [a for a in arms if a.name != inputs.full_method]
    for first, second in itertools.combinations(ordered, 2):
        x = [[s for r in first.on(t) if (s := r.headline(headline)) is not None] for t in tasks]
        y = [[s for r in second.on(t) if (s := r.headline(headline)) is not None] for t in tasks]
        shared = [(a, b) for a, b in zip(x, y, strict=True) if a and b]
        if not shared:
            continue
        estimate = improvement_estimate(
            [a for a, _ in shared], [b for _, b in shared], f"p|{where}|{first.name}|{second.name}", boot
        )
        sizes = [(len(a), len(b)) for a, b in shared]
        table.rows.append(
            [
                f"{first.name} vs {second.name}",
                fmt(estimate.point, 2),
                NA if estimate.low is None else f"[{estimate.low:.2f}, {estimate.high:.2f}]",
                f"{min(n for n, _ in sizes)}, {min(m for _, m in sizes)}",
                verdict(first.name, second.name, estimate, sizes, boot),
            ]
        )
    table.note = (
        "P(A > B): the share of pairs (a run of A, a run of B) in which A scored higher, a tie counting "
        f"one half{', averaged over the tasks both arms ran' if len(tasks) > 1 else ''}. "
        f"{method(boot)} A pair is separated when its interval excludes 0.5 and an exact rank test could "
        f"reject at the {1 - boot.confidence:.0%} level with these seeds (2 / prod over tasks of "
        f"C(n + m, n) < {1 - boot.confidence:g}; at 5%, four seeds per arm or more on one task). Seeds needed: "
        f"ceil((z_{(1 + boot.confidence) / 2:.3f} + z_{POWER:.1f})^2 / (6 (P - 0.5)^2)) per arm "
        "(Noether's sample size for the Wilcoxon-Mann-Whitney test at 80% power), and at least one more "
        "than the seeds that did not separate them."
        + (" No pair of arms has scores on a common task." if not table.rows else "")
    )
    return table


def _common_headline(inputs: Inputs, tasks: list[str]) -> Headline:
    return "validated" if all(inputs.headline(t) == "validated" for t in tasks) else "final best"


def normaliser(inputs: Inputs, task: str) -> tuple[float, float] | str:
    """(zero, one) of the task's normalised score: its second reference point and its reference
    reward's mean scores; or the sentence saying why the task cannot be normalised."""
    reference = inputs.baseline_mean(task, REFERENCE)
    which, second = inputs.second(task)
    if reference is None:
        return "the reference reward was not measured"
    if second is None:
        return (
            "no second reference point was measured (a sparse reward, a traffic network's fixed-time "
            "programme, the grid's do-nothing operator, the untrained policy)"
        )
    if reference <= second:
        return f"the reference reward ({fmt(reference)}) does not beat the {LABELS[which]} ({fmt(second)})"
    return second, reference


def normalisation_table(inputs: Inputs) -> Table:
    table = Table(
        "normalisation",
        "Normalised score per task: (score - second reference point) / (reference reward - second)",
        ["task", "headline", "second reference point", "second", "reference reward", "runs"],
    )
    left_out = []
    for task in inputs.tasks:
        which, _ = inputs.second(task)
        found = normaliser(inputs, task)
        runs = sum(r.headline(inputs.headline(task)) is not None for a in inputs.arms for r in a.on(task))
        if isinstance(found, str):
            left_out.append(f"{task}: {found}")
            table.rows.append([task, inputs.headline(task), NA, NA, NA, str(runs)])
            continue
        table.rows.append([task, inputs.headline(task), which, fmt(found[0]), fmt(found[1]), str(runs)])
    table.note = (
        "0 is the task's second reference point (its sparse reward, else a traffic network's fixed-time "
        "programme, the grid's do-nothing operator or the untrained policy), 1 its "
        "reference reward, each the mean over the seeds measured. Each task's own headline score is "
        "normalised." + (" Left out of the aggregate: " + "; ".join(left_out) + "." if left_out else "")
    )
    return table


def normalised_scores(inputs: Inputs) -> dict[str, list[list[float]]]:
    """Per arm, one list of normalised headline scores per normalisable task (in `inputs.tasks` order)."""
    found = {t: normaliser(inputs, t) for t in inputs.tasks}
    usable = [t for t, f in found.items() if not isinstance(f, str)]
    scores = {}
    for arm in inputs.arms:
        strata = []
        for task in usable:
            zero, one = found[task]
            values = [r.headline(inputs.headline(task)) for r in arm.on(task)]
            strata.append([(v - zero) / (one - zero) for v in values if v is not None])
        if any(strata):
            scores[arm.name] = strata
    return scores


def aggregate_table(inputs: Inputs, boot: Bootstrap) -> Table:
    table = Table(
        "aggregate",
        f"Normalised score over every task: IQM per arm with {boot.confidence:.0%} intervals",
        ["arm", "runs", "tasks", "normalised IQM [CI]", "normalised mean"],
    )
    for name, strata in normalised_scores(inputs).items():
        pooled = [v for s in strata for v in s]
        estimate = iqm_estimate(strata, f"iqm|{ALL_TASKS}|{name}|normalised", boot)
        table.rows.append(
            [name, str(len(pooled)), str(sum(1 for s in strata if s)), cell(estimate), fmt(mean(pooled))]
        )
    table.note = (
        "IQM over every run of every normalisable task pooled (each run's headline score, normalised "
        f"per task); the bootstrap resamples runs within each task. {method(boot)}"
    )
    return table


def across_tasks_tables(inputs: Inputs, boot: Bootstrap) -> list[Table]:
    return [
        normalisation_table(inputs),
        aggregate_table(inputs, boot),
        pairwise_table(inputs, inputs.tasks, boot),
    ]
