"""The stopping rules of `--prune`: when a candidate's training may end early. Pure, stdlib only.

A candidate is scored at P scoring points, k = 0 .. P-1: its checkpoints, or, for a task scored on its
training episodes, its training episodes. Point k lies at the fraction f(k) = (k+1)/P of the budget; the
last point is the end of training and nothing is decided there. v(j) is the metric at point j (higher is
better, as the oracle's best checkpoint), and B(k) = max(v(0..k)) the candidate's best so far: the score
it would get if it stopped at k.

The evidence is H, the run's fully trained candidates of earlier rounds (no failure, not stopped), each
with its whole curve; F_i = B_i(P-1) is candidate i's score. Never the current round's: what they reached
depends on nothing but their own training, so a decision does not depend on which candidate ran first.

The margin. Rankings cross during training: a candidate behind at k may finish ahead, and a rule that
cuts what it cannot yet tell apart loses good candidates (six traffic candidates within seed noise of
each other: plain halving at 50% cut the better one in 3 of 3 rounds). How far a ranking can still move
after point k is what the run's fully trained candidates did after k: the catch-up spread

    s(k) = sample standard deviation over i in H of (F_i - B_i(k))

(how unevenly they still improved). The margin is m(k) = kappa * s(k), kappa = 2 by default: if two
candidates' later gains are independent with that spread, one trailing by more than 2 s(k) overtakes
with a chance of about Phi(-2 / sqrt 2) = 8%. With fewer than `min_history` (3) candidates in H there is
no margin and nothing stops. A population whose curves all improve alike has a small s(k): a clear gap
stops. One whose rankings crossed has a large s(k): it is left alone.

median   At point k, a candidate stops when min_fraction (0.25) <= f(k) <= max_fraction (0.5),
         |H| >= min_history (3), and B(k) < median over i in H of B_i(k) - m(k). A tie with the median
         never stops (all zeros early on a sparse task: nothing is stopped there), whatever the margin.
         Nothing stops past half of training: the catch-up spread of the fully trained candidates
         shrinks as their curves flatten, while one training episode's score still moves, so a late
         cut is the one most likely to lose a late bloomer (on a recorded cologne1 search it stopped the
         incumbent at 62%), and it saves the least.
halving  Successive halving inside a round, eta = 2. Rungs are the first points at or past each of the
         fractions `rungs` (1/4 and 1/2), the last point excluded and repeats merged: a profile with two
         checkpoints has one rung, at its first. At a rung the round's n candidates still training are
         ranked by B(k); keep = ceil(n / eta) of them go on (a round of two keeps one, a lone candidate
         is never stopped); the cut c is the keep-th best B(k), and a candidate stops when
         B(k) < c - m(k). A candidate tied with the cut is kept, and so is one within the margin of it,
         so more than `keep` may go on; with no margin (|H| < min_history) none stops.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class StopRules:
    """The parameters of both rules, with their defaults."""

    kappa: float = 2.0
    """Margin = kappa times the catch-up spread of the run's fully trained candidates."""
    min_history: int = 3
    """Fully trained candidates of earlier rounds needed before anything stops."""
    min_fraction: float = 0.25
    """median: nothing stops at a point before this share of the budget."""
    max_fraction: float = 0.5
    """median: nothing stops at a point past this share of the budget (as halving's last rung)."""
    eta: int = 2
    """halving: one in eta goes on at each rung (rounded up)."""
    rungs: tuple[float, ...] = (0.25, 0.5)
    """halving: the shares of the budget whose first point at or past them is a rung."""


DEFAULT_RULES = StopRules()


@dataclass(frozen=True)
class Verdict:
    """A decision at one scoring point: go on, or stop (with the cut it fell below and why)."""

    stop: bool
    reason: str | None = None
    """For a stop: its best so far, the cut and the margin it trailed by more than."""

    @classmethod
    def go_on(cls) -> Verdict:
        return cls(stop=False)


def best_so_far(curve: Sequence[float]) -> list[float]:
    """B(0..len-1): the running maximum of a curve."""
    bests: list[float] = []
    for value in curve:
        bests.append(value if not bests else max(bests[-1], value))
    return bests


def fraction(k: int, points: int) -> float:
    """f(k): the share of the budget trained at point k of `points`."""
    return (k + 1) / points


def margin(history: Sequence[Sequence[float]], k: int, rules: StopRules) -> float | None:
    """m(k) = kappa * s(k) over the history's curves that reach past k; None with too little history.
    With `min_history` below 2 (the plain rules, for tests) a history too short for a spread gives 0."""
    usable = [best_so_far(curve) for curve in history if len(curve) > k]
    if len(usable) < rules.min_history:
        return None
    if len(usable) < 2:
        return 0.0
    gains = [bests[-1] - bests[k] for bests in usable]
    return rules.kappa * statistics.stdev(gains)


def median_verdict(
    curve: Sequence[float], points: int, history: Sequence[Sequence[float]], rules: StopRules = DEFAULT_RULES
) -> Verdict:
    """The median rule at the curve's last point k = len(curve) - 1 of `points`."""
    k = len(curve) - 1
    if k >= points - 1 or not rules.min_fraction <= fraction(k, points) <= rules.max_fraction:
        return Verdict.go_on()
    m = margin(history, k, rules)
    reached = [best_so_far(c)[k] for c in history if len(c) > k]
    if m is None or not reached:
        return Verdict.go_on()
    median = statistics.median(reached)
    best = max(curve)
    if best < median - m:
        return Verdict(
            stop=True,
            reason=f"best {best:.6g} at {fraction(k, points):.0%} of training is below the median "
            f"{median:.6g} of {len(reached)} fully trained candidates by more than the margin {m:.6g}",
        )
    return Verdict.go_on()


def rung_points(points: int, rules: StopRules = DEFAULT_RULES) -> tuple[int, ...]:
    """The points that are halving rungs, in order: the first point at or past each share of `rungs`,
    never the last point, each once."""
    found: set[int] = set()
    for share in rules.rungs:
        k = max(0, math.ceil(share * points - 1e-9) - 1)
        if k < points - 1:
            found.add(k)
    return tuple(sorted(found))


def halving_verdicts(
    bests: Mapping[int, float], k: int, points: int, m: float | None, rules: StopRules = DEFAULT_RULES
) -> dict[int, Verdict]:
    """The verdict of each candidate still training at rung point k, given each one's B(k)."""
    n = len(bests)
    keep = math.ceil(n / rules.eta)
    if m is None or n <= keep:
        return {candidate: Verdict.go_on() for candidate in bests}
    cut = sorted(bests.values(), reverse=True)[keep - 1]
    verdicts = {}
    for candidate, best in bests.items():
        if best < cut - m:
            reason = (
                f"best {best:.6g} at {fraction(k, points):.0%} of training is below the halving cut "
                f"{cut:.6g} (the {keep} best of {n} go on) by more than the margin {m:.6g}"
            )
            verdicts[candidate] = Verdict(stop=True, reason=reason)
        else:
            verdicts[candidate] = Verdict.go_on()
    return verdicts
