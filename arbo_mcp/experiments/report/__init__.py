"""`arbo report`: the arms of an experiment compared, from the host observation logs alone."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console

from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments.report import figures
from arbo_mcp.experiments.report.data import Inputs, load, task_spec
from arbo_mcp.experiments.report.render import Section, markdown, page
from arbo_mcp.experiments.report.tables import Table, task_tables
from arbo_mcp.shared.atomic import write_atomic

__all__ = ["Inputs", "Table", "load", "write_report"]


def write_report(
    paths: list[Path],
    out: Path | None = None,
    full_method: str | None = None,
    measure_baselines: bool = True,
    console: Console | None = None,
) -> Path:
    """Write report.md, report.html, tables.json and the PNGs; return the folder they are in."""
    console = console or Console(stderr=True)
    inputs, target = load(paths, full_method, out)
    target.mkdir(parents=True, exist_ok=True)
    if measure_baselines:
        runs = [(r.task, r.config.profile, r.seed) for a in inputs.arms for r in a.runs]
        todo = bl.needed(inputs.baselines, runs)
        if todo:
            from arbo_mcp.experiments.runner import measure

            measure(inputs.baselines, todo, console)
    sections = []
    for task in inputs.tasks:
        slug = task.replace("/", "-")
        pngs = [
            (
                figures.best_so_far(inputs, task, target / f"best-so-far-{slug}.png"),
                "Best score so far against samples",
            ),
            (figures.final_best(inputs, task, target / f"final-best-{slug}.png"), "Final best per arm"),
            (
                figures.training_curves(inputs, task, target / f"training-curves-{slug}.png"),
                "The metric per checkpoint of each arm's best reward",
            ),
        ]
        sections.append(Section(task, _intro(inputs, task), pngs, task_tables(inputs, task)))
    title = "arbo report: " + ", ".join(p.name for p in inputs.sources)
    preamble = [
        f"Arms: {', '.join(a.name for a in inputs.arms)}; full method (for the ablation table): {inputs.full_method}.",
        "Every number is read from the runs' host observation logs (host/observations.jsonl, hash chain "
        "checked) and from the shipped rewards' results kept in baselines/; definitions: docs/experiments.md.",
    ]
    (target / "report.md").write_text(markdown(title, preamble, sections))
    (target / "report.html").write_text(page(title, preamble, sections))
    tables = {s.task: {t.key: {"columns": t.columns, "rows": t.rows} for t in s.tables} for s in sections}
    write_atomic(target / "tables.json", (json.dumps(tables, indent=2) + "\n").encode())
    return target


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
