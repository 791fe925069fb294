"""Depth choice: the in-tolerance probability against a numeric integral, argmax, ties, explore."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trendid_ros.core.policy import PolicyError, choose_depth, in_tolerance_probability


def _numeric_probability(mu: float, sigma: float, lo: float, hi: float) -> float:
    """Trapezoid integral of the normal density over [lo, hi] (ground truth).

    The interval is clipped to mu +- 12 sigma (the mass outside is below 1e-32), so the grid
    step is at most 0.0012 sigma and the trapezoid error far below the test's 1e-6.
    """
    lo, hi = max(lo, mu - 12 * sigma), min(hi, mu + 12 * sigma)
    if hi <= lo:
        return 0.0
    x = np.linspace(lo, hi, 20001)
    pdf = np.exp(-0.5 * ((x - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    return float(np.trapezoid(pdf, x))


@given(
    mu=st.floats(-20, 40),
    sigma=st.floats(0.05, 10),
    target=st.floats(0, 20),
    tol=st.floats(0.1, 5),
)
@settings(max_examples=60, deadline=None)
def test_probability_matches_numeric_integral(
    mu: float, sigma: float, target: float, tol: float
) -> None:
    p = float(in_tolerance_probability(np.array([mu]), np.array([sigma]), target, tol)[0])
    assert p == pytest.approx(
        _numeric_probability(mu, sigma, target - tol, target + tol), abs=1e-6
    )


def test_far_tail_probability_stays_exact_and_ordered() -> None:
    # 15 and 25 sigma below the lower bound: a naive Phi(b) - Phi(a) gives 0 for both.
    p = in_tolerance_probability(np.array([5.0, 3.0]), np.array([0.2, 0.2]), 9.0, 1.0)
    assert 0 < p[1] < p[0] < 1e-50
    assert p[0] == pytest.approx(0.5 * math.erfc(15.0 / math.sqrt(2)), rel=1e-9)


def test_max_in_tolerance_picks_the_most_likely_candidate() -> None:
    depths = np.array([10.0, 20.0, 30.0, 40.0])
    mu = np.array([4.0, 7.6, 8.4, 12.0])
    sigma = np.array([0.5, 2.0, 0.5, 0.5])
    # candidate 2 is near the target with a small spread; candidate 1 is nearer but wide
    assert choose_depth(depths, mu, sigma, 8.0, 1.0) == 2


def test_ties_go_to_the_closest_mean_then_the_first() -> None:
    depths = np.arange(3.0)
    mu = np.array([100.0, 60.0, 100.0])  # all P underflow to 0
    sigma = np.full(3, 0.1)
    assert choose_depth(depths, mu, sigma, 8.0, 1.0) == 1
    assert choose_depth(depths, np.full(3, 8.0), sigma, 8.0, 1.0) == 0


def test_explore_is_uniform_over_candidates() -> None:
    rng = np.random.default_rng(0)
    depths = np.linspace(10, 50, 5)
    counts = np.bincount(
        [choose_depth(depths, depths, np.ones(5), 8.0, 1.0, 'explore', rng) for _ in range(5000)],
        minlength=5,
    )
    assert np.all(np.abs(counts / 5000 - 0.2) < 0.03)  # 5 sigma of a binomial is ~0.028


@pytest.mark.parametrize(
    ('kwargs', 'message'),
    [
        ({'policy': 'greedy'}, 'unknown policy'),
        ({'sigma': np.array([1.0, 0.0])}, 'positive'),
        ({'mu': np.array([1.0, np.nan])}, 'finite'),
        ({'mu': np.array([1.0])}, '(K,)'),
        ({'tol_g': 0.0}, 'tolerance'),
    ],
)
def test_bad_inputs_are_refused(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {
        'depths_mm': np.array([10.0, 20.0]),
        'mu': np.array([5.0, 9.0]),
        'sigma': np.array([1.0, 1.0]),
        'target_g': 8.0,
        'tol_g': 1.0,
    }
    args.update(kwargs)
    with pytest.raises(PolicyError, match=message.replace('(', r'\(').replace(')', r'\)')):
        choose_depth(**args)  # type: ignore[arg-type]
