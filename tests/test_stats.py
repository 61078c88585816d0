"""Confidence intervals: Wilson against published values and an independent closed form, the
bootstrap against cases with a known answer."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest

from fmb_tasks.stats import bootstrap_interval, wilson_interval


def _wilson_by_quadratic(successes: int, trials: int, confidence: float) -> tuple[float, float]:
    """The Wilson bounds as the roots in p of (p_hat - p)^2 = z^2 p (1 - p) / n, the score
    test's acceptance boundary, solved with the quadratic formula (not the centre +- half
    width form the module uses)."""
    z = NormalDist().inv_cdf(1 - (1 - confidence) / 2)
    p_hat, k = successes / trials, z * z / trials
    a, b, c = 1 + k, -(2 * p_hat + k), p_hat * p_hat
    root = math.sqrt(b * b - 4 * a * c)
    return (-b - root) / (2 * a), (-b + root) / (2 * a)


def test_wilson_matches_published_values():
    # 38 of 50 at 95%: [62.6, 85.7] %.
    low, high = wilson_interval(38, 50)
    assert (round(100 * low, 1), round(100 * high, 1)) == (62.6, 85.7)
    # Newcombe (1998), Stat. Med. 17:857, Table II, method 3 (score, no continuity
    # correction), 95%, to four decimals.
    for successes, trials, expected in ((81, 263, (0.2553, 0.3662)), (15, 148, (0.0624, 0.1605)),
                                        (0, 20, (0.0, 0.1611)), (1, 29, (0.0061, 0.1718))):
        assert wilson_interval(successes, trials) == pytest.approx(expected, abs=5e-5)


def test_wilson_matches_independent_closed_form_and_scipy():
    from scipy.stats import binomtest

    for trials in (1, 7, 50, 150):
        for successes in range(trials + 1):
            for confidence in (0.8, 0.95, 0.99):
                assert wilson_interval(successes, trials, confidence) == pytest.approx(
                    _wilson_by_quadratic(successes, trials, confidence), abs=1e-12)
    for successes, trials in ((0, 7), (3, 7), (7, 7), (38, 50), (149, 150)):
        ci = binomtest(successes, trials).proportion_ci(0.9, method="wilson")
        assert wilson_interval(successes, trials, 0.9) == pytest.approx((ci.low, ci.high),
                                                                        abs=1e-9)


def test_wilson_edge_cases():
    # 0/10 and 10/10: bounds exactly at 0 and 1, the other side 0.2775 (not zero width).
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.27753, abs=1e-5))
    assert wilson_interval(10, 10) == (pytest.approx(0.72247, abs=1e-5), 1.0)
    low, high = wilson_interval(0, 0)
    assert math.isnan(low) and math.isnan(high)
    # Mirror symmetry, and wider at higher confidence.
    low, high = wilson_interval(3, 11)
    assert wilson_interval(8, 11) == pytest.approx((1 - high, 1 - low))
    assert wilson_interval(38, 50, 0.99)[0] < 0.626 and wilson_interval(38, 50, 0.99)[1] > 0.857
    assert wilson_interval(np.int64(38), np.int64(50)) == wilson_interval(38, 50)


@pytest.mark.parametrize("call, message", [
    (lambda: wilson_interval(11, 10), r"successes \(11\) exceed trials \(10\)"),
    (lambda: wilson_interval(-1, 10), "successes must be >= 0"),
    (lambda: wilson_interval(1, -10), "trials must be >= 0"),
    (lambda: wilson_interval(2.5, 10), "whole number"),
    (lambda: wilson_interval(1, 10, 0.0), r"confidence must be in \(0, 1\)"),
    (lambda: wilson_interval(1, 10, 1.0), r"confidence must be in \(0, 1\)"),
    (lambda: wilson_interval(1, 10, 95), r"confidence must be in \(0, 1\)"),
    (lambda: wilson_interval(1, 10, math.nan), r"confidence must be in \(0, 1\)"),
    (lambda: bootstrap_interval([1.0], confidence=1.5), r"confidence must be in \(0, 1\)"),
    (lambda: bootstrap_interval([1.0], resamples=0), "resamples must be >= 1"),
])
def test_bad_input_is_a_one_line_value_error(call, message):
    with pytest.raises(ValueError, match=message) as error:
        call()
    assert "\n" not in str(error.value)


def test_bootstrap_constant_sample_has_zero_width():
    assert bootstrap_interval([0.11] * 40) == (pytest.approx(0.11, abs=1e-15),) * 2
    low, high = bootstrap_interval([0.11] * 40)
    assert low == high
    assert bootstrap_interval([3.0]) == (3.0, 3.0)


def test_bootstrap_large_normal_sample_matches_the_normal_interval():
    sample = np.random.default_rng(7).normal(5.0, 2.0, size=5000)
    low, high = bootstrap_interval(sample, resamples=4000)
    half = 1.96 * sample.std(ddof=1) / math.sqrt(sample.size)  # 0.055
    assert (low + high) / 2 == pytest.approx(sample.mean(), abs=0.1 * half)
    assert (high - low) / 2 == pytest.approx(half, rel=0.05)


def test_bootstrap_is_a_percentile_interval_of_the_mean():
    # Small skewed sample: the percentile interval is longer on the long tail's side, which a
    # symmetric mean +- 1.96 se would not be.
    sample = np.random.default_rng(3).exponential(1.0, size=30)
    low, high = bootstrap_interval(sample, confidence=0.9)
    assert low < sample.mean() < high
    assert high - sample.mean() > sample.mean() - low
    wider = bootstrap_interval(sample, confidence=0.99)
    assert wider[0] < low and wider[1] > high


def test_bootstrap_is_reproducible_and_handles_nan_and_empty():
    values = [0.3, 0.1, 0.5, 0.2, 0.9, 0.4]
    assert bootstrap_interval(values, seed=4) == bootstrap_interval(values, seed=4)
    assert bootstrap_interval(values, seed=4) != bootstrap_interval(values, seed=5)
    assert bootstrap_interval(iter(values)) == bootstrap_interval(np.array(values))
    # NaN (a metric not measured) is left out, not propagated.
    assert bootstrap_interval([*values, math.nan]) == bootstrap_interval(values)
    for empty in ([], [math.nan, math.nan]):
        low, high = bootstrap_interval(empty)
        assert math.isnan(low) and math.isnan(high)
    # Chunked resampling (small chunks) draws the same numbers as one pass.
    import fmb_tasks.stats as stats

    whole = bootstrap_interval(values, resamples=1000)
    chunk, stats._CHUNK_ELEMENTS = stats._CHUNK_ELEMENTS, 60
    try:
        assert bootstrap_interval(values, resamples=1000) == whole
    finally:
        stats._CHUNK_ELEMENTS = chunk
