"""The report's statistics against computations made here independently of the module: the trimmed
mean written out, bootstrap distributions enumerated exactly (every resample, each equally likely),
a power simulation, and values rliable itself computed.

The rliable values were computed with rliable 1.2.0 (arch 7.2.0, scipy 1.17.1, numpy 2.4.6) in a scratch
venv (`pip install -c constraints.txt rliable==1.2.0`) on 2026-12-24, by:

    a = np.array([[0.12, 0.61], [0.45, 0.70], [0.33, 0.52], [0.80, 0.95], [0.27, 0.58]])  # runs x tasks
    b = np.array([[0.10, 0.40], [0.22, 0.66], [0.31, 0.35], [0.18, 0.49], [0.05, 0.51]])
    metrics.aggregate_iqm(a), metrics.aggregate_iqm(b)               # 0.5316666666666667, 0.325
    metrics.probability_of_improvement(a, b)                          # 0.86
    metrics.probability_of_improvement(a[:, :1], b[:, :1])            # 0.84
    rly.get_interval_estimates({"a": a, "b": b}, iqm, reps=50000, random_state=RandomState(0))
        # a [0.425, 0.69333333], b [0.25833333, 0.39]
    rly.get_interval_estimates({"a,b": (a, b)}, probability_of_improvement, reps=50000, random_state=RandomState(0))
        # [0.66, 1.0]
    rly.create_performance_profile({"a": a}, [0.1, 0.3, 0.5, 0.7, 0.9], reps=2000)
        # [1, 0.8, 0.6, 0.2, 0.1], band low [1, 0.6, 0.5, 0, 0], high [1, 1, 0.8, 0.5, 0.3]

rliable and this module draw from different generators, so intervals agree to Monte Carlo error only
(about 0.005 here); point estimates agree exactly.
"""

from __future__ import annotations

import itertools
import math
import random
from fractions import Fraction
from statistics import NormalDist

import numpy as np
import pytest

from arbo_mcp.experiments.report import stats
from arbo_mcp.experiments.report.stats import Bootstrap

A = [[0.12, 0.45, 0.33, 0.80, 0.27], [0.61, 0.70, 0.52, 0.95, 0.58]]  # per task
B = [[0.10, 0.22, 0.31, 0.18, 0.05], [0.40, 0.66, 0.35, 0.49, 0.51]]


def trimmed(values) -> float:
    values = sorted(values)
    k = len(values) // 4  # int(0.25 n)
    kept = values[k : len(values) - k]
    return sum(kept) / len(kept)


def pairs_share(x, y) -> float:
    wins = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in x for b in y)
    return wins / (len(x) * len(y))


def exact_quantiles(distribution: dict[float, Fraction], confidence: float = 0.95) -> tuple[float, float]:
    """The atoms at which the CDF of a discrete distribution crosses the two tails, checked to cross
    them clearly: by 0.003, four standard errors of a CDF estimated from 50,000 resamples, so that the
    module's resampled percentile cannot land on the neighbouring atom by chance."""
    tail = (1 - confidence) / 2
    atoms = sorted(distribution)
    cdf = list(itertools.accumulate(distribution[a] for a in atoms))
    found = []
    for level in (tail, 1 - tail):
        i = next(i for i, c in enumerate(cdf) if c >= level)
        below = cdf[i - 1] if i else 0
        assert below < level - 0.003, "choose data whose CDF crosses the tail clearly"
        assert cdf[i] > level + 0.003, "choose data whose CDF crosses the tail clearly"
        found.append(atoms[i])
    return found[0], found[1]


def enumerate_stratified(strata, statistic) -> dict[float, Fraction]:
    """The exact bootstrap distribution of `statistic` (of the pooled resample) under stratified resampling."""
    per_stratum = [list(itertools.product(s, repeat=len(s))) for s in strata]
    total = math.prod(len(p) for p in per_stratum)
    distribution: dict[float, Fraction] = {}
    for choice in itertools.product(*per_stratum):
        value = round(statistic([v for part in choice for v in part]), 12)
        distribution[value] = distribution.get(value, Fraction(0)) + Fraction(1, total)
    return distribution


@pytest.mark.parametrize("n", range(1, 10))
def test_the_iqm_is_the_mean_of_what_is_left_after_a_quarter_is_cut_from_each_end(n):
    values = [((7 * k) % 11) / 10 for k in range(n)]
    assert stats.iqm(values) == pytest.approx(trimmed(values), abs=1e-15)


def test_point_estimates_equal_the_values_rliable_computed():
    assert stats.iqm(A[0] + A[1]) == pytest.approx(0.5316666666666667, abs=1e-12)
    assert stats.iqm(B[0] + B[1]) == pytest.approx(0.325, abs=1e-12)
    assert stats.improvement(A, B) == pytest.approx(0.86, abs=1e-12)
    assert stats.improvement(A[:1], B[:1]) == pytest.approx(0.84, abs=1e-12)
    assert stats.improvement(A[:1], B[:1]) == pytest.approx(pairs_share(A[0], B[0]), abs=1e-12)


def test_intervals_agree_with_rliables_to_monte_carlo_error():
    a, b = stats.iqm_estimate(A, "a"), stats.iqm_estimate(B, "b")
    assert (a.low, a.high) == pytest.approx((0.425, 0.69333333), abs=0.01)
    assert (b.low, b.high) == pytest.approx((0.25833333, 0.39), abs=0.01)
    p = stats.improvement_estimate(A, B, "a>b")
    assert (p.low, p.high) == pytest.approx((0.66, 1.0), abs=0.02)


def test_the_performance_profile_and_its_band_agree_with_rliables():
    taus = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    assert stats.profile(A, taus).tolist() == [1.0, 0.8, 0.6, 0.2, 0.1]
    low, high = stats.profile_band(A, taus, "profile", Bootstrap(resamples=2000))
    assert low.tolist() == pytest.approx([1, 0.6, 0.5, 0, 0], abs=0.11)
    assert high.tolist() == pytest.approx([1, 1, 0.8, 0.5, 0.3], abs=0.11)


def test_the_iqm_interval_is_the_exact_bootstrap_distributions_percentiles():
    runs = [0.13, 0.26, 0.5, 0.76, 0.85]  # 5^5 = 3125 equally likely resamples
    distribution = enumerate_stratified([runs], trimmed)
    estimate = stats.iqm_estimate([runs], "one task")
    assert estimate.point == pytest.approx(trimmed(runs))
    assert (estimate.low, estimate.high) == pytest.approx(exact_quantiles(distribution), abs=1e-9)


def test_the_bootstrap_is_stratified_by_task():
    # Task 1's runs all score below task 2's: an unstratified bootstrap would mix them freely.
    strata = [[0.1, 0.2, 0.35], [0.8, 0.9, 0.95, 1.0]]  # 27 x 256 resamples
    distribution = enumerate_stratified(strata, trimmed)
    estimate = stats.iqm_estimate(strata, "two tasks")
    assert estimate.point == pytest.approx(trimmed(strata[0] + strata[1]))
    assert (estimate.low, estimate.high) == pytest.approx(exact_quantiles(distribution), abs=1e-9)


def test_the_improvement_interval_resamples_each_arm_independently():
    x, y = [0.03, 0.03, 0.54, 0.94], [0.22, 0.38, 0.42]  # 256 x 27 equally likely pairs of resamples
    total = 4**4 * 3**3
    distribution: dict[float, Fraction] = {}
    for rx in itertools.product(x, repeat=4):
        for ry in itertools.product(y, repeat=3):
            value = round(pairs_share(rx, ry), 12)
            distribution[value] = distribution.get(value, Fraction(0)) + Fraction(1, total)
    estimate = stats.improvement_estimate([x], [y], "x>y")
    assert estimate.point == pytest.approx(pairs_share(x, y))
    assert (estimate.low, estimate.high) == pytest.approx(exact_quantiles(distribution), abs=1e-9)


def test_an_interval_is_reproducible_to_the_digit_and_moves_with_the_seed():
    first = stats.iqm_estimate(A, "label")
    assert stats.iqm_estimate(A, "label") == first
    assert stats.iqm_estimate(A, "label", Bootstrap(seed=1)) != first
    assert stats.iqm_estimate(A, "another statistic") != first


def test_one_run_has_no_interval():
    assert stats.iqm_estimate([[0.4]], "one") == stats.Estimate(0.4, None, None)
    assert stats.improvement_estimate([[0.4]], [[0.3]], "one each") == stats.Estimate(1.0, None, None)


def test_the_smallest_attainable_p_value_is_that_of_a_complete_separation():
    assert stats.smallest_p([(3, 3)]) == pytest.approx(2 / 20)
    assert stats.smallest_p([(4, 4)]) == pytest.approx(2 / 70)
    assert stats.smallest_p([(3, 3), (3, 3)]) == pytest.approx(2 / 400)
    assert stats.smallest_p([(1, 1)]) == 1.0


def test_seeds_needed_is_noethers_formula():
    z = NormalDist().inv_cdf
    for p in (0.55, 0.6, 0.75, 0.9, 0.2):
        assert stats.seeds_needed(p) == math.ceil((z(0.975) + z(0.8)) ** 2 / (6 * (p - 0.5) ** 2))
    assert stats.seeds_needed(0.5) is None


def test_seeds_needed_gives_about_80_percent_power_in_a_simulation():
    mannwhitneyu = pytest.importorskip("scipy.stats").mannwhitneyu
    p = 0.75
    k = stats.seeds_needed(p)
    shift = math.sqrt(2) * NormalDist().inv_cdf(p)  # P(X > Y) = p for X ~ N(shift, 1), Y ~ N(0, 1)
    rng = random.Random(0)
    trials = 2000
    rejected = 0
    for _ in range(trials):
        x = [rng.gauss(shift, 1) for _ in range(k)]
        y = [rng.gauss(0, 1) for _ in range(k)]
        rejected += mannwhitneyu(x, y, alternative="two-sided").pvalue < 0.05
    assert 0.75 <= rejected / trials <= 0.86
