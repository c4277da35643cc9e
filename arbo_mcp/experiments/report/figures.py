"""The report's figures (matplotlib, headless): best so far against samples and against training spent,
final bests, training curves, and rliable's two: interval estimates (IQM and its interval per arm) and
performance profiles.

Mathtext is off for every figure: arm names come from specs and model names, and a `$` in one must be
drawn as a `$`, not parsed (matplotlib raises on unbalanced `$...$`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: a report is made on servers and in CI

import functools
from collections.abc import Callable, Sequence

import matplotlib.pyplot as plt
import numpy as np

from arbo_mcp.experiments.reference_points import REFERENCE
from arbo_mcp.experiments.report.data import LABELS, POINTS, Inputs, task_spec
from arbo_mcp.experiments.report.stats import Bootstrap, Estimate, profile, profile_band
from arbo_mcp.host.spending import unit_of

_BASELINE_STYLE = {which: ("black" if which == REFERENCE else "tab:gray", LABELS[which]) for which in POINTS}


def _colors(n: int) -> list:
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _baseline_lines(ax, inputs: Inputs, task: str) -> None:
    for which, (color, label) in _BASELINE_STYLE.items():
        value = inputs.baseline_mean(task, which)
        if value is not None:
            ax.axhline(value, color=color, linestyle="--", linewidth=1.2, label=f"{label} ({value:.3f})")


def _plain_text(draw: Callable[..., Path]) -> Callable[..., Path]:
    @functools.wraps(draw)
    def drawn(*args, **kwargs) -> Path:
        with plt.rc_context({"text.parse_math": False}):
            return draw(*args, **kwargs)

    return drawn


@_plain_text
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


@_plain_text
def best_by_training(inputs: Inputs, task: str, path: Path) -> Path:
    """Per arm: the mean over seeds of the best score against the training spent (the candidates' summed
    `trained`), and its min-max band; a run that ended keeps its final best to the arm's longest run."""
    spec = task_spec(task)
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=110)
    arms = [a for a in inputs.arms if a.on(task)]
    units = sorted({unit_of(spec.profile(r.config.profile)) for a in arms for r in a.on(task)})
    for arm, color in zip(arms, _colors(len(arms)), strict=True):
        runs = [r.best_after_training() for r in arm.on(task)]
        longest = max((points[-1][0] for points in runs if points), default=0)
        if longest <= 0:
            continue
        xs = np.linspace(0, longest, 201)
        ys = np.array([[_best_by(points, x) for x in xs] for points in runs], dtype=float)
        every = ~np.isnan(ys).any(axis=0)
        if not every.any():
            continue
        xs, ys = xs[every], ys[:, every]  # from where every seed has a fully trained candidate
        ax.fill_between(xs, ys.min(axis=0), ys.max(axis=0), step="post", color=color, alpha=0.18, linewidth=0)
        ax.step(
            xs,
            ys.mean(axis=0),
            where="post",
            color=color,
            linewidth=2,
            label=f"{arm.name} ({len(runs)} seeds)",
        )
    _baseline_lines(ax, inputs, task)
    ax.set_xlabel(f"training spent ({', '.join(units)}, summed over the run's candidates)")
    ax.set_ylabel(f"best {spec.metric.key} so far")
    ax.set_title(f"{task}: best score against training spent, mean over seeds (band: min to max)")
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def _best_by(points: list[tuple[int, float | None]], spent: float) -> float:
    """The best score of the rounds whose training was all spent by `spent`; NaN before any."""
    found = np.nan
    for used, best in points:
        if used > spent:
            break
        found = np.nan if best is None else best
    return found


@_plain_text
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


@_plain_text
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


Lines = Sequence[tuple[float, str]]
"""Reference points to draw: (score, label)."""


@_plain_text
def interval_estimates(
    title: str, panels: list[tuple[str, dict[str, Estimate]]], lines: Lines, path: Path
) -> Path:
    """rliable's interval-estimate plot: per arm, a bar over its interval and a tick at its IQM; one panel per score."""
    arms = list(dict.fromkeys(name for _, found in panels for name in found))
    colors = dict(zip(arms, _colors(len(arms)), strict=True))
    fig, axes = plt.subplots(
        1, len(panels), figsize=(4.2 * len(panels) + 1.5, 0.45 * len(arms) + 1.6), dpi=110, squeeze=False
    )
    for ax, (xlabel, found) in zip(axes[0], panels, strict=True):
        for y, name in enumerate(arms):
            estimate = found.get(name)
            if estimate is None:
                continue
            low = estimate.point if estimate.low is None else estimate.low
            high = estimate.point if estimate.high is None else estimate.high
            ax.barh(y, max(high - low, 1e-9), left=low, height=0.6, color=colors[name], alpha=0.75)
            ax.vlines(estimate.point, y - 0.3, y + 0.3, color="black", linewidth=2)
        _reference_lines(ax, lines)
        ax.set_yticks(range(len(arms)), arms if ax is axes[0][0] else [""] * len(arms))
        ax.invert_yaxis()
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3, axis="x")
    _legend(axes[0][-1])
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


@_plain_text
def performance_profile(
    title: str, xlabel: str, scores: dict[str, list[list[float]]], lines: Lines, boot: Bootstrap, path: Path
) -> Path:
    """rliable's performance profile: per arm, the share of its runs scoring above each threshold."""
    pooled = [v for strata in scores.values() for s in strata for v in s] + [v for v, _ in lines]
    low, high = min(pooled), max(pooled)
    margin = 0.05 * (high - low) or 0.05
    taus = np.linspace(low - margin, high + margin, 201)
    fig, ax = plt.subplots(figsize=(7, 4.4), dpi=110)
    for (name, strata), color in zip(scores.items(), _colors(len(scores)), strict=True):
        ax.plot(
            taus,
            profile(strata, taus),
            drawstyle="steps-post",
            color=color,
            linewidth=2,
            label=f"{name} ({sum(map(len, strata))} runs)",
        )
        band = profile_band(strata, taus, f"profile|{path.stem}|{name}", boot)
        ax.fill_between(taus, band[0], band[1], step="post", color=color, alpha=0.15, linewidth=0)
    _reference_lines(ax, lines)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("share of runs scoring above")
    ax.set_title(title, fontsize=10)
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


def _reference_lines(ax, lines: Lines) -> None:
    """A dashed vertical line per (value, label), the first black (the reference reward), the others gray."""
    for n, (value, label) in enumerate(lines):
        color = "black" if n == 0 else "tab:gray"
        ax.axvline(value, color=color, linestyle="--", linewidth=1, label=f"{label} ({value:.3f})")
