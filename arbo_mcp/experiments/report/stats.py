"""The report's statistics on numpy: interquartile mean, stratified bootstrap intervals, probability of
improvement, performance profiles, and how many seeds a comparison would need.

The definitions are rliable's (Agarwal et al., "Deep Reinforcement Learning at the Edge of the
Statistical Precipice", NeurIPS 2021; the `rliable` package 1.2.0), so its numbers check these
(tests/test_report_stats.py holds values rliable computed):

- IQM: the 25% trimmed mean, `scipy.stats.trim_mean(x, 0.25)`: sort, drop int(n/4) values at each
  end, average the rest. Across tasks, over every run of every task pooled.
- Stratified bootstrap: a resample draws, for each task (stratum), as many runs as the task has, with
  replacement, from that task's runs, and the statistic is computed on the pooled resample. The 95%
  interval is the 2.5th and 97.5th percentile (numpy's linear interpolation) of the statistic over
  `resamples` resamples: the percentile method, rliable's default.
- P(X > Y): per task, the share of pairs (an X run, a Y run) with x > y, a tie counting one half (the
  Mann-Whitney U statistic over n·m), averaged over tasks. Its interval resamples X's runs and Y's runs
  independently, per task.
- Performance profile: at each threshold tau, the share of an arm's runs (every task pooled) scoring
  above tau; its band is the pointwise stratified bootstrap interval.
- Smallest attainable p-value: 2 / prod_t C(n_t + m_t, n_t), the two-sided p-value of an exact
  (stratified) rank test when every run of one arm beats every run of the other on every task. With
  it at or above 5% (three seeds per arm or fewer, on one task) no test can separate two arms, and a
  bootstrap interval that excludes 0.5 there is an artefact of resampling so few runs (complete
  separation resamples to P = 1 every time): the report does not call such a pair separated.
- Seeds needed: Noether's sample size for the two-sided Wilcoxon-Mann-Whitney test (J. Am. Stat.
  Assoc. 82, 1987) with equal arms, K = ceil((z_0.975 + z_0.8)^2 / (6 (P - 1/2)^2)) per arm: the seeds
  a test at the 5% level would need for 80% power if the observed P were the true one.

Reproducible to the digit: each statistic draws from a generator of its own, numpy's PCG64 seeded with
`SeedSequence([seed, crc32(label)])`, the label naming the statistic (task, arm, score), so adding an
arm or a task changes no other number. Resampling is vectorised in blocks of about 4M values, which
is why this is not rliable itself: its bootstrap (through `arch`) calls the statistic once per
resample, 4 s per interval and 15 s per pair at 50,000 resamples on this project's machine.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

RESAMPLES = 50_000
"""Bootstrap resamples per interval (rliable's default)."""
SEED = 0
"""The bootstrap's seed."""
CONFIDENCE = 0.95
POWER = 0.8
"""The power the seeds-needed figure is computed for."""
_BLOCK = 1 << 22

Strata = Sequence[Sequence[float]]
"""One sequence of run scores per task."""


@dataclass(frozen=True)
class Bootstrap:
    """How the intervals are drawn: the report states these so that it can be reproduced to the digit."""

    resamples: int = RESAMPLES
    seed: int = SEED
    confidence: float = CONFIDENCE


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its bootstrap interval (None when there are fewer than two runs)."""

    point: float
    low: float | None
    high: float | None


def iqm(values: Sequence[float]) -> float:
    """The interquartile mean: the mean of what is left after int(n/4) values are cut from each end."""
    x = np.sort(np.asarray(values, dtype=float))
    cut = int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def _iqm_rows(block: np.ndarray) -> np.ndarray:
    block = np.sort(block, axis=1)
    cut = int(0.25 * block.shape[1])
    return block[:, cut : block.shape[1] - cut].mean(axis=1)


def improvement(x: Strata, y: Strata) -> float:
    """P(X > Y), a tie counting one half, averaged over the tasks (the strata, in the same order)."""
    per_task = [
        _improvement_rows(np.asarray([a], float), np.asarray([b], float))[0]
        for a, b in zip(x, y, strict=True)
    ]
    return float(np.mean(per_task))


def _improvement_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # x: (resamples, n), y: (resamples, m) -> P per resample.
    above = (x[:, :, None] > y[:, None, :]).mean(axis=(1, 2))
    ties = (x[:, :, None] == y[:, None, :]).mean(axis=(1, 2))
    return above + 0.5 * ties


def generator(label: str, seed: int = SEED) -> np.random.Generator:
    """The generator of the statistic named `label`."""
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(label.encode())]))


def _blocks(total: int, width: int) -> Iterator[int]:
    # Sizes of the resample blocks, each about _BLOCK values wide.
    step = max(1, _BLOCK // max(1, width))
    for start in range(0, total, step):
        yield min(step, total - start)


def _resample(rng: np.random.Generator, values: np.ndarray, rows: int) -> np.ndarray:
    return values[rng.integers(0, len(values), size=(rows, len(values)))]


def _interval(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(samples, [tail, 100 - tail])
    return float(low), float(high)


def _bootstrap(
    strata: Strata, statistic: Callable[[np.ndarray], np.ndarray], label: str, boot: Bootstrap
) -> np.ndarray:
    """The statistic of each stratified resample of the pooled runs."""
    arrays = [np.asarray(s, dtype=float) for s in strata]
    rng = generator(label, boot.seed)
    out = []
    for rows in _blocks(boot.resamples, sum(len(a) for a in arrays)):
        out.append(statistic(np.concatenate([_resample(rng, a, rows) for a in arrays], axis=1)))
    return np.concatenate(out)


def iqm_estimate(strata: Strata, label: str, boot: Bootstrap = Bootstrap()) -> Estimate:
    """IQM of the pooled runs, with its stratified bootstrap interval."""
    strata = [s for s in strata if len(s)]
    pooled = [v for s in strata for v in s]
    if not pooled:
        raise ValueError("no runs to estimate from")
    point = iqm(pooled)
    if len(pooled) < 2:
        return Estimate(point, None, None)
    return Estimate(point, *_interval(_bootstrap(strata, _iqm_rows, label, boot), boot.confidence))


def improvement_estimate(x: Strata, y: Strata, label: str, boot: Bootstrap = Bootstrap()) -> Estimate:
    """P(X > Y) over the tasks both have runs on, with its stratified independent bootstrap interval."""
    pairs = [
        (np.asarray(a, float), np.asarray(b, float)) for a, b in zip(x, y, strict=True) if len(a) and len(b)
    ]
    if not pairs:
        raise ValueError("no task where both arms have runs")
    point = improvement([a for a, _ in pairs], [b for _, b in pairs])
    if all(len(a) < 2 and len(b) < 2 for a, b in pairs):
        return Estimate(point, None, None)
    rng = generator(label, boot.seed)
    out = []
    for rows in _blocks(boot.resamples, max(len(a) * len(b) for a, b in pairs)):
        per_task = [_improvement_rows(_resample(rng, a, rows), _resample(rng, b, rows)) for a, b in pairs]
        out.append(np.mean(per_task, axis=0))
    return Estimate(point, *_interval(np.concatenate(out), boot.confidence))


def profile(strata: Strata, taus: np.ndarray) -> np.ndarray:
    """The share of the pooled runs scoring above each threshold."""
    pooled = np.asarray([v for s in strata for v in s], dtype=float)
    return (pooled[:, None] > taus[None, :]).mean(axis=0)


def profile_band(
    strata: Strata, taus: np.ndarray, label: str, boot: Bootstrap = Bootstrap()
) -> tuple[np.ndarray, np.ndarray]:
    """The pointwise bootstrap interval of the profile at each threshold."""
    arrays = [np.asarray(s, dtype=float) for s in strata if len(s)]
    rng = generator(label, boot.seed)
    out = []
    for rows in _blocks(boot.resamples, sum(len(a) for a in arrays) * len(taus)):
        pooled = np.concatenate([_resample(rng, a, rows) for a in arrays], axis=1)
        out.append((pooled[:, :, None] > taus[None, None, :]).mean(axis=1))
    tail = 100 * (1 - boot.confidence) / 2
    low, high = np.percentile(np.concatenate(out), [tail, 100 - tail], axis=0)
    return low, high


def smallest_p(sizes: Sequence[tuple[int, int]]) -> float:
    """The smallest two-sided p-value an exact rank test can reach with these (n, m) runs per task."""
    return min(1.0, 2 / math.prod(math.comb(n + m, n) for n, m in sizes))


def seeds_needed(p: float, power: float = POWER, confidence: float = CONFIDENCE) -> int | None:
    """Seeds per arm for the observed P(X > Y) to be significant with `power` (Noether); None at P = 1/2."""
    if abs(p - 0.5) < 1e-9:
        return None
    z = NormalDist().inv_cdf
    return math.ceil((z(1 - (1 - confidence) / 2) + z(power)) ** 2 / (6 * (p - 0.5) ** 2))
