"""The report's figures (matplotlib, headless): best so far against samples, final bests, training curves."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: a report is made on servers and in CI

import matplotlib.pyplot as plt
import numpy as np

from arbo_mcp.experiments.reference_points import REFERENCE, SPARSE, UNTRAINED
from arbo_mcp.experiments.report.data import Inputs, task_spec

_BASELINE_STYLE = {
    REFERENCE: ("black", "reference reward"),
    SPARSE: ("tab:gray", "sparse reward"),
    UNTRAINED: ("tab:gray", "untrained policy"),
}


def _colors(n: int) -> list:
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _baseline_lines(ax, inputs: Inputs, task: str) -> None:
    for which, (color, label) in _BASELINE_STYLE.items():
        value = inputs.baseline_mean(task, which)
        if value is not None:
            ax.axhline(value, color=color, linestyle="--", linewidth=1.2, label=f"{label} ({value:.3f})")


def best_so_far(inputs: Inputs, task: str, path: Path) -> Path:
    """Per arm: the mean over seeds of the best score after each sample count, and its min-max band."""
    key = task_spec(task).metric.key
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=110)
    arms = [a for a in inputs.arms if a.on(task)]
    for arm, color in zip(arms, _colors(len(arms)), strict=True):
        runs = arm.on(task)
        budget = max(r.config.budget for r in runs)
        xs = np.arange(1, budget + 1)
        ys = np.array([[r.best_at(int(x)) for x in xs] for r in runs], dtype=float)
        every = ~np.isnan(ys).any(axis=0)
        if not every.any():
            continue
        xs, ys = xs[every], ys[:, every]  # from where every seed has a scored candidate
        low, high, middle = ys.min(axis=0), ys.max(axis=0), ys.mean(axis=0)
        ax.fill_between(xs, low, high, step="post", color=color, alpha=0.18, linewidth=0)
        ax.step(
            xs,
            middle,
            where="post",
            color=color,
            linewidth=2,
            marker="o",
            markersize=3,
            label=f"{arm.name} ({len(runs)} seeds)",
        )
    _baseline_lines(ax, inputs, task)
    budgets = [r.config.budget for a in arms for r in a.on(task)]
    ax.set_xlim(0.5, max(budgets) + 0.5)
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("samples (trained candidates)")
    ax.set_ylabel(f"best {key} so far")
    ax.set_title(f"{task}: best score so far, mean over seeds (band: min to max)")
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def final_best(inputs: Inputs, task: str, path: Path) -> Path:
    """Per arm: each seed's final best (dots) and their mean with one standard deviation."""
    key = task_spec(task).metric.key
    arms = [a for a in inputs.arms if a.on(task)]
    fig, ax = plt.subplots(figsize=(max(6.5, 1.3 * len(arms) + 2), 4.2), dpi=110)
    for i, (arm, color) in enumerate(zip(arms, _colors(len(arms)), strict=True)):
        bests = [b for b in (r.final_best() for r in arm.on(task)) if b is not None]
        if not bests:
            continue
        ax.scatter([i] * len(bests), bests, color=color, alpha=0.7, zorder=3)
        std = float(np.std(bests, ddof=1)) if len(bests) > 1 else 0.0
        ax.errorbar(i + 0.15, np.mean(bests), yerr=std, fmt="D", color=color, capsize=5, zorder=4)
    _baseline_lines(ax, inputs, task)
    ax.set_xticks(range(len(arms)), [a.name for a in arms], rotation=20, ha="right")
    ax.set_ylabel(f"final best {key}")
    ax.set_title(f"{task}: final best at the budget\n(dots: seeds; diamond: mean ± std)", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    _legend(ax)
    return _save(fig, path)


def training_curves(inputs: Inputs, task: str, path: Path) -> Path:
    """The metric at each checkpoint of each arm's best candidate, with the shipped rewards' curves."""
    key = task_spec(task).metric.key
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=110)
    arms = [a for a in inputs.arms if a.on(task)]
    for arm, color in zip(arms, _colors(len(arms)), strict=True):
        found = [(r, r.best()) for r in arm.on(task)]
        found = [(r, b) for r, b in found if b is not None and key in b.series]
        if not found:
            continue
        run, best = max(found, key=lambda rb: rb[1].score)
        curve = best.series[key]
        ax.plot(
            curve.timesteps,
            curve.values,
            marker="o",
            color=color,
            linewidth=2,
            label=f"{arm.name}: {best.file} (seed {run.seed}, best {best.score:.3f})",
        )
    for which, (color, label) in _BASELINE_STYLE.items():
        for n, (_seed, record) in enumerate(inputs.baseline_scores(task, which)):
            curve = record.series.get(key)
            if curve is None or not curve.values:
                continue
            ax.plot(
                curve.timesteps,
                curve.values,
                linestyle="--",
                color=color,
                linewidth=1,
                alpha=0.8,
                label=f"{label} (seeds)" if n == 0 else None,
            )
    ax.set_xlabel("training timesteps")
    ax.set_ylabel(key)
    ax.set_title(f"{task}: {key} per checkpoint of each arm's best reward")
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=8, loc="best")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
