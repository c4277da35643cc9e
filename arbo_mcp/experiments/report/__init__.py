"""`arbo report`: the arms of an experiment compared, from the runs' verified records alone (their
observation logs checked against their signed journals, their signed validations) and the signed
reference points."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console

from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments.report import comparisons, figures
from arbo_mcp.experiments.report.comparisons import ALL_TASKS, across_tasks_tables, method, normalised_scores
from arbo_mcp.experiments.report.data import LABELS, Inputs, load, task_spec
from arbo_mcp.experiments.report.render import Section, markdown, page
from arbo_mcp.experiments.report.stats import Bootstrap, iqm_estimate
from arbo_mcp.experiments.report.tables import Table, task_tables
from arbo_mcp.shared.atomic import write_atomic

__all__ = ["Bootstrap", "Inputs", "Table", "load", "write_report"]


def write_report(
    paths: list[Path],
    out: Path | None = None,
    full_method: str | None = None,
    measure_baselines: bool = True,
    console: Console | None = None,
    boot: Bootstrap | None = None,
) -> Path:
    """Write report.md, report.html, tables.json and the PNGs; return the folder they are in."""
    console = console or Console(stderr=True)
    boot = boot or Bootstrap()
    inputs, target = load(paths, full_method, out)
    target.mkdir(parents=True, exist_ok=True)
    if measure_baselines:
        runs = [(r.task, r.config.profile, r.seed) for a in inputs.arms for r in a.runs]
        todo = bl.needed(inputs.baselines, runs)
        if todo:
            from arbo_mcp.experiments.runner import measure

            measure(inputs.baselines, todo, console)
            inputs.read_points()
    sections = [_task_section(inputs, task, target, boot) for task in inputs.tasks]
    if len(inputs.tasks) > 1:
        sections.append(_across_tasks_section(inputs, target, boot))
    title = "arbo report: " + ", ".join(p.name for p in inputs.sources)
    preamble = [
        f"Arms: {', '.join(a.name for a in inputs.arms)}; full method (for the ablation table): {inputs.full_method}.",
        "Every number is read from the runs' host observation logs (each line checked against the run's "
        "signed journal), their signed validation records, and the reference points' signed results kept "
        "in baselines/; definitions: docs/experiments.md.",
        f"Statistics: IQM and probability of improvement (rliable's definitions); {method(boot)}",
    ]
    (target / "report.md").write_text(markdown(title, preamble, sections))
    (target / "report.html").write_text(page(title, preamble, sections))
    tables: dict = {
        "about": {
            "title": title,
            "preamble": preamble,
            "bootstrap": {"resamples": boot.resamples, "seed": boot.seed, "confidence": boot.confidence},
            "intros": {s.task: s.intro for s in sections},
        }
    }
    for section in sections:
        tables[section.task] = {
            t.key: {"title": t.title, "columns": t.columns, "rows": t.rows, "note": t.note}
            for t in section.tables
        }
    write_atomic(target / "tables.json", (json.dumps(tables, indent=2) + "\n").encode())
    return target


def _task_section(inputs: Inputs, task: str, target: Path, boot: Bootstrap) -> Section:
    slug = task.replace("/", "-")
    headline = inputs.headline(task)
    key = task_spec(task).metric.key
    lines = _reference_lines(inputs, task)
    panels = [(f"final best {key}", comparisons.arm_estimates(inputs, task, "final best", boot))]
    validated = comparisons.arm_estimates(inputs, task, "validated", boot)
    if validated:
        panels.append((f"validated {key}", validated))
    scores = {name: [s] for name, s in comparisons.scores_of(inputs, task, headline)}
    pngs = [
        (
            figures.best_so_far(inputs, task, target / f"best-so-far-{slug}.png"),
            "Best score so far against samples",
        ),
        (
            figures.best_by_training(inputs, task, target / f"best-by-training-{slug}.png"),
            "Best score so far against training spent",
        ),
        (figures.final_best(inputs, task, target / f"final-best-{slug}.png"), "Final best per arm"),
        (
            figures.training_curves(inputs, task, target / f"training-curves-{slug}.png"),
            "The metric per checkpoint of each arm's best reward",
        ),
        (
            figures.interval_estimates(
                f"{task}: IQM per arm (tick) and its {boot.confidence:.0%} interval (bar)",
                panels,
                lines,
                target / f"interval-estimates-{slug}.png",
            ),
            "IQM and its interval per arm",
        ),
    ]
    if scores:
        pngs.append(
            (
                figures.performance_profile(
                    f"{task}: performance profile of the {headline} score (band: {boot.confidence:.0%} interval)",
                    f"{headline} {key} (tau)",
                    scores,
                    lines,
                    boot,
                    target / f"performance-profile-{slug}.png",
                ),
                f"Share of each arm's runs whose {headline} score is above tau",
            )
        )
    tables = task_tables(inputs, task)
    tables[2:2] = [
        comparisons.scores_table(inputs, task, boot),
        comparisons.pairwise_table(inputs, [task], boot),
    ]
    return Section(task, _intro(inputs, task), pngs, tables)


def _across_tasks_section(inputs: Inputs, target: Path, boot: Bootstrap) -> Section:
    scores = normalised_scores(inputs)
    lines = [(1.0, "reference reward"), (0.0, "second reference point")]
    pngs = []
    if scores:
        estimates = {
            name: iqm_estimate(strata, f"iqm|{ALL_TASKS}|{name}|normalised", boot)
            for name, strata in scores.items()
        }
        pngs = [
            (
                figures.interval_estimates(
                    f"Every task: normalised IQM per arm and its {boot.confidence:.0%} interval",
                    [("normalised score", estimates)],
                    lines,
                    target / "interval-estimates-all-tasks.png",
                ),
                "Normalised IQM and its interval per arm, every task",
            ),
            (
                figures.performance_profile(
                    f"Every task: performance profile of the normalised score (band: {boot.confidence:.0%} interval)",
                    "normalised score (tau)",
                    scores,
                    lines,
                    boot,
                    target / "performance-profile-all-tasks.png",
                ),
                "Share of each arm's runs whose normalised score is above tau, every task",
            ),
        ]
    intro = f"{len(inputs.tasks)} tasks: {', '.join(inputs.tasks)}; scores normalised per task (below)."
    return Section(ALL_TASKS, intro, pngs, across_tasks_tables(inputs, boot))


def _reference_lines(inputs: Inputs, task: str) -> list[tuple[float, str]]:
    lines = []
    reference = inputs.baseline_mean(task, bl.REFERENCE)
    if reference is not None:
        lines.append((reference, "reference reward"))
    which, second = inputs.second(task)
    if second is not None:
        lines.append((second, LABELS[which]))
    return lines


def _intro(inputs: Inputs, task: str) -> str:
    spec = task_spec(task)
    runs = [r for a in inputs.arms for r in a.on(task)]
    profiles = sorted({r.config.profile for r in runs})
    unfinished = sum(not r.finished for r in runs)
    text = (
        f"{len(runs)} runs; metric {spec.metric.key} ({spec.metric.aggregation}), higher is better; "
        f"profile {', '.join(profiles)}."
    )
    if unfinished:
        text += f" {unfinished} runs are unfinished: their numbers are the best so far."
    return text
