"""The average-quantity choice of a grasp that a top-up may follow (`core.policy`).

Ground truth: a Monte Carlo of the two-grasp pack the rule models (the grasp, then, below the
top-up threshold, the top-up the final rule picks among the same candidates), and the
simulator's physics oracle over a lot of packs.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest

from trendid_ros.core.average_quantity import compliance, tolerable_negative_error
from trendid_ros.core.packs import PackAccumulator, PackConfig
from trendid_ros.core.policy import (
    PolicyError,
    QuantityAim,
    choose_depth,
    expected_with_topup,
)
from trendid_ros.core.sim import SimCell, SimConfig

QN, T1 = 6.0, 0.6


def _candidates(lightest_g: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mu = np.linspace(lightest_g, 12.0, 64)
    return np.linspace(10.0, 50.0, 64), mu, 0.15 + 0.05 * mu  # the simulator's noise law


def _aim(probability: float = 0.2) -> QuantityAim:
    return QuantityAim(QN, -math.inf, 0.005, QN - T1, QN - T1, probability)


def _monte_carlo(
    mu: np.ndarray, sigma: np.ndarray, aim: QuantityAim, k: int, n: int, seed: int
) -> tuple[float, float]:
    """Mean pack weight and P(top-up) of candidate k; its top-up is the lightest candidate of
    mean >= the deficit and P(w < floor) <= the bound (the final rule, written out here)."""
    rng = np.random.default_rng(seed)
    w1 = mu[k] + sigma[k] * rng.standard_normal(n)
    top = w1 < aim.topup_below_g
    z = NormalDist().inv_cdf(1.0 - aim.tail_bound)
    need, floor = aim.need_g - w1[top, None], aim.topup_floor_g - w1[top, None]
    ok = (mu >= need) & (mu - z * sigma >= floor)
    j = np.where(ok.any(axis=1), np.argmin(np.where(ok, mu, np.inf), axis=1), len(mu) - 1)
    pack = w1.copy()
    pack[top] += mu[j] + sigma[j] * rng.standard_normal(len(j))
    return float(pack.mean()), float(top.mean())


@pytest.mark.parametrize('lightest_g', [0.5, 3.0])
def test_expected_pack_weight_matches_a_monte_carlo(lightest_g: float) -> None:
    """E_k and p_k against 200 000 simulated packs: within 0.02 g and 4 binomial std."""
    _, mu, sigma = _candidates(lightest_g)
    aim = _aim()
    e, p = expected_with_topup(mu, sigma, aim)
    for k in (8, 12, 16):
        mean, rate = _monte_carlo(mu, sigma, aim, k, 200_000, seed=k)
        assert e[k] == pytest.approx(mean, abs=0.02), (k, e[k], mean)
        assert abs(p[k] - rate) <= 4 * math.sqrt(p[k] * (1 - p[k]) / 200_000) + 1e-9, k


def test_cheap_top_up_aims_under_qn_and_a_heavy_one_above() -> None:
    """Where a top-up can be small the first grasp aims below Qn (less give-away than the
    lightest mean >= Qn); where the lightest top-up is 3 g it aims higher instead."""
    aim = _aim()
    depths, mu, sigma = _candidates(0.5)
    k = choose_depth(depths, mu, sigma, QN, 0.75, 'average_quantity', aim=aim)
    e, p = expected_with_topup(mu, sigma, aim)
    plain = int(np.argmax(mu >= QN))  # the lightest candidate of mean >= Qn
    assert mu[k] < QN and e[k] >= QN and p[k] <= 0.2
    assert e[k] < e[plain] - 0.05  # less expected give-away
    depths, heavy, heavy_sigma = _candidates(3.0)
    kh = choose_depth(depths, heavy, heavy_sigma, QN, 0.75, 'average_quantity', aim=aim)
    eh, ph = expected_with_topup(heavy, heavy_sigma, aim)
    assert heavy[kh] > mu[k] and eh[kh] > e[k] and ph[kh] < p[k]
    assert eh[kh] == pytest.approx(float(np.min(eh[eh >= QN])))  # the least, never below Qn


def test_the_top_up_budget_bounds_the_chance_of_a_top_up() -> None:
    depths, mu, sigma = _candidates(0.5)
    for budget in (0.05, 0.1, 0.3):
        k = choose_depth(depths, mu, sigma, QN, 0.75, 'average_quantity', aim=_aim(budget))
        assert expected_with_topup(mu, sigma, _aim(budget))[1][k] <= budget
    with pytest.raises(PolicyError, match='top-up probability'):
        choose_depth(depths, mu, sigma, QN, 0.75, 'average_quantity', aim=_aim(0.0))
    bad = QuantityAim(QN, -math.inf, 0.005, math.nan)
    with pytest.raises(PolicyError, match='finite or -inf'):
        choose_depth(depths, mu, sigma, QN, 0.75, 'average_quantity', aim=bad)


def test_the_pack_rule_hands_the_policy_its_top_up() -> None:
    tol = tolerable_negative_error(QN)
    acc = PackAccumulator(PackConfig(tol, max_topups=2, mean_buffer_t1=0.0))
    q = acc.aim().quantity  # first of three: a top-up may follow, and one more after it
    assert (q.topup_below_g, q.topup_floor_g, q.floor_g) == (QN - T1, -math.inf, -math.inf)
    assert q.topup_probability == 0.2
    acc.weighed(4.0, 0.0, 0.0)
    q = acc.aim().quantity  # second: its own top-up would be the last, floored
    assert q.topup_below_g == pytest.approx(1.4) and q.topup_floor_g == pytest.approx(1.4)
    acc.weighed(1.0, 1.0, 1.0)
    q = acc.aim().quantity  # third: no top-up can follow
    assert q.topup_below_g == -math.inf and q.floor_g == pytest.approx(0.4)


def test_the_mean_buffer_keeps_the_lot_above_qn() -> None:
    """The controller aims the first pack above Qn by the buffer (at most T1 a pack)."""
    tol = tolerable_negative_error(QN)
    assert PackAccumulator(PackConfig(tol, mean_buffer_t1=0.5)).aim().quantity.need_g == (
        pytest.approx(QN + 0.3)
    )
    acc = PackAccumulator(PackConfig(tol, mean_buffer_t1=1.0))
    acc.weighed(7.0, 0.0, 0.0)  # 1 g above: more than the 0.6 g buffer
    assert acc.aim().quantity.need_g == pytest.approx(QN)


def _oracle_lot(packs: int, seed: int) -> tuple[list[float], list[int], list[float]]:
    """A lot of packs with two top-ups under the physics oracle; E_k of each first grasp."""
    cfg = SimConfig()
    cell = SimCell(cfg, 'f1', 'green_onion', seed)
    acc = PackAccumulator(PackConfig(tolerable_negative_error(QN), max_topups=2))
    depths = np.linspace(cfg.depth_min_mm, cfg.depth_max_mm, 64)
    expected: list[float] = []
    while len(acc.lot) < packs:
        _, t = cell.observe()
        a = acc.aim()
        mu = cell.expected_weight(depths)
        sigma = np.maximum(cell.noise_std(depths), 1e-6)
        k = choose_depth(depths, mu, sigma, a.target_g, 0.75, 'average_quantity', aim=a.quantity)
        if a.grasp == 1:
            expected.append(float(expected_with_topup(mu, sigma, a.quantity)[0][k]))
        acc.weighed(cell.grasp(float(depths[k])), t, t)
    return [p.weight_g for p in acc.lot], [p.grasps for p in acc.lot], expected


def test_oracle_lot_with_top_ups_weighs_what_the_rule_expects() -> None:
    """300 packs under the oracle: the lot complies, <= 1.3 grasps a pack, and its mean is the
    first grasps' mean E_k within 0.1 g (the top-up is modelled on the first grasp's image,
    the real one comes from the next: that, and the noise, 0.45 g / sqrt 300 = 0.03 g)."""
    weights, grasps, expected = _oracle_lot(300, seed=90_012)
    c = compliance(weights, QN, T1, grasps)
    assert c.complies, c
    assert c.grasps_per_pack <= 1.3, c
    assert c.mean_g == pytest.approx(float(np.mean(expected)), abs=0.1)
