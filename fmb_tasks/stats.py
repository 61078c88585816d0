"""Confidence intervals for the benchmark's numbers.

Both functions return fractions/units of their input, never percent: ``wilson_interval`` gives
bounds in [0, 1] for a proportion, ``bootstrap_interval`` bounds in the units of the values.
``fmb_tasks.report`` turns rates into percent for the tables.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable
from statistics import NormalDist

import numpy as np

# Resamples of bootstrap_interval: the 2.5% and 97.5% quantiles of 10 000 means move by well
# under a tenth of the interval's width from one seed to the next.
BOOTSTRAP_RESAMPLES = 10_000
# Elements drawn at once (resamples x sample size), to bound memory on large samples.
_CHUNK_ELEMENTS = 2_000_000


def _check_confidence(confidence: float) -> float:
    try:
        value = float(confidence)
    except (TypeError, ValueError):
        value = math.nan
    if not 0.0 < value < 1.0:  # NaN fails this too
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return value


def _count(value: object, name: str) -> int:
    try:
        count = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be a whole number, got {value!r}") from None
    if count < 0:
        raise ValueError(f"{name} must be >= 0, got {count}")
    return count


def wilson_interval(successes: int, trials: int,
                    confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion, as fractions in [0, 1].

    Unlike the normal-approximation interval it stays inside [0, 1] and is not zero-width at
    0/n or n/n, where benchmark success rates often sit. ``(nan, nan)`` for 0 trials: no
    data, no interval. Bounds at 0 successes (n successes) are exactly 0 (1).
    """
    successes, trials = _count(successes, "successes"), _count(trials, "trials")
    if successes > trials:
        raise ValueError(f"successes ({successes}) exceed trials ({trials})")
    z = NormalDist().inv_cdf(0.5 + _check_confidence(confidence) / 2)
    if trials == 0:
        return math.nan, math.nan
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def bootstrap_interval(values: Iterable[float], confidence: float = 0.95,
                       resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval for the mean of ``values`` (units of the values).

    Resamples the values with replacement ``resamples`` times and takes the central
    ``confidence`` quantiles of the resampled means; ``seed`` makes it reproducible, so a
    results file is the same each time it is recomputed. NaNs (a metric not measured on a
    trial) are dropped first; ``(nan, nan)`` when nothing is left. A single value, or a
    constant sample, gives a zero-width interval.
    """
    confidence = _check_confidence(confidence)
    resamples = _count(resamples, "resamples")
    if resamples < 1:
        raise ValueError("resamples must be >= 1, got 0")
    sample = np.asarray(list(values) if not isinstance(values, np.ndarray) else values,
                        dtype=float).ravel()
    sample = sample[~np.isnan(sample)]
    n = sample.size
    if n == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    rows = max(1, _CHUNK_ELEMENTS // n)
    means = np.empty(resamples)
    for start in range(0, resamples, rows):
        stop = min(resamples, start + rows)
        means[start:stop] = sample[rng.integers(0, n, size=(stop - start, n))].mean(axis=1)
    tail = (1 - confidence) / 2
    low, high = np.quantile(means, [tail, 1 - tail])
    return float(low), float(high)
