"""The average-quantity rules, the policy and the pack rule, against a simulated lot.

Ground truth: the simulator's physics oracle (`SimCell.expected_weight`, `noise_std`) is a
calibrated predictive distribution, so the average-quantity policy under it must keep the
fraction of packs below Qn - T1 near its tail bound (well inside 2.5 %) and the mean above Qn,
with less give-away than aiming the fixed band of ``max_in_tolerance``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from trendid_ros.core.average_quantity import (
    QuantityError,
    compliance,
    tolerable_negative_error,
)
from trendid_ros.core.packs import PackAccumulator, PackConfig
from trendid_ros.core.policy import (
    PolicyError,
    QuantityAim,
    choose_depth,
    shortfall_probability,
)
from trendid_ros.core.sim import SimCell, SimConfig


@pytest.mark.parametrize(
    ('qn', 't1'),
    [
        (5.0, 0.5),  # 9 % = 0.45, rounded up to 0.5 g
        (6.0, 0.6),  # 0.54 -> 0.6 g
        (20.0, 1.8),
        (50.0, 4.5),
        (75.0, 4.5),
        (100.0, 4.5),
        (150.0, 6.8),  # 6.75 -> 6.8 g
        (250.0, 9.0),
        (400.0, 12.0),
        (750.0, 15.0),
        (1000.0, 15.0),
        (5000.0, 75.0),
    ],
)
def test_annex_i_table(qn: float, t1: float) -> None:
    tol = tolerable_negative_error(qn)
    assert tol.t1_g == pytest.approx(t1)
    assert tol.t2_g == pytest.approx(2 * t1)
    assert tol.in_table and tol.source == 'annex_i'


def test_outside_the_table_extrapolates_and_says_so() -> None:
    tol = tolerable_negative_error(2.0)
    assert tol.t1_g == pytest.approx(0.2)  # 9 % of 2 g = 0.18 -> 0.2 g
    assert not tol.in_table and tol.source == 'annex_i_extrapolated'
    stated = tolerable_negative_error(2.0, 0.15)
    assert stated.t1_g == 0.15 and stated.source == 'stated'
    with pytest.raises(QuantityError, match='must be in'):
        tolerable_negative_error(2.0, 3.0)
    with pytest.raises(QuantityError, match='finite and > 0'):
        tolerable_negative_error(-1.0)


def test_compliance_of_a_batch_by_hand() -> None:
    # Qn 6, T1 0.6: Qn - T1 = 5.4, Qn - T2 = 4.8.
    ok = compliance([6.1] * 79 + [5.3], 6.0, 0.6)  # 1 of 80 below T1 (1.25 %), mean 6.09
    assert ok.complies and ok.verdict == 'complies'
    assert ok.below_t1 == 1 and ok.rejects == 0
    assert ok.giveaway_g == pytest.approx(0.09)
    assert ok.giveaway_pct == pytest.approx(1.5)
    tail = compliance([6.5] * 38 + [5.3, 5.3], 6.0, 0.6)  # 5 % below T1
    assert tail.failed == ('tail',)
    short = compliance([5.9] * 10, 6.0, 0.6)
    assert short.failed == ('mean',) and short.verdict == 'does not comply: mean'
    reject = compliance([6.5] * 99 + [4.7], 6.0, 0.6, [1] * 99 + [3])
    assert reject.failed == ('reject',) and reject.rejects == 1
    assert reject.grasps_per_pack == pytest.approx(1.02)
    edge = compliance([5.4, 6.6], 6.0, 0.6)  # exactly Qn - T1 is not below it
    assert edge.below_t1 == 0
    assert compliance([], 6.0, 0.6).verdict == 'no packs'
    assert math.isnan(compliance([], 6.0, 0.6).mean_g)


def test_policy_takes_the_lightest_depth_that_meets_the_aim() -> None:
    depths = np.linspace(10, 50, 5)
    mu = np.array([4.0, 5.0, 6.0, 7.0, 8.0])
    sigma = np.full(5, 0.3)
    # P(w < 5.4) for mu 6.0 is Q(2) = 2.3 %, for 7.0 it is Q(5.3): only k >= 3 meet 0.5 %.
    aim = QuantityAim(6.0, 5.4, 0.005)
    assert choose_depth(depths, mu, sigma, 6.0, 0.75, 'average_quantity', aim=aim) == 3
    loose = QuantityAim(6.0, 5.4, 0.05)
    assert choose_depth(depths, mu, sigma, 6.0, 0.75, 'average_quantity', aim=loose) == 2
    no_floor = QuantityAim(4.5)  # a top-up still allowed: the mean aim alone
    assert choose_depth(depths, mu, sigma, 6.0, 0.75, 'average_quantity', aim=no_floor) == 1
    impossible = QuantityAim(9.0, 8.5, 0.005)  # nothing meets it: the safest
    assert choose_depth(depths, mu, sigma, 6.0, 0.75, 'average_quantity', aim=impossible) == 4
    with pytest.raises(PolicyError, match='QuantityAim'):
        choose_depth(depths, mu, sigma, 6.0, 0.75, 'average_quantity')


def test_pack_rule_tops_up_times_out_and_starts_clean() -> None:
    tol = tolerable_negative_error(6.0)
    acc = PackAccumulator(PackConfig(tol, max_topups=2, timeout_s=10.0))
    a = acc.aim()
    assert (a.pack_id, a.grasp, a.target_g) == (1, 1, 6.0)
    assert a.quantity.floor_g == -math.inf  # top-ups may follow
    assert acc.weighed(4.0, 100.0, 0.0) is None  # below 5.4: top-up
    a = acc.aim()
    assert (a.pack_id, a.grasp, a.held_g, a.target_g) == (1, 2, 4.0, 2.0)
    assert acc.weighed(1.0, 101.0, 1.0) is None
    a = acc.aim()  # the last allowed top-up: the tail floor applies to it
    assert a.grasp == 3 and a.quantity.floor_g == pytest.approx(5.4 - 5.0)
    done = acc.weighed(0.2, 102.0, 2.0)
    assert done is not None and (done.reason, done.grasps) == ('max_topups', 3)
    assert done.weight_g == pytest.approx(5.2)
    assert acc.aim().pack_id == 2
    assert acc.weighed(5.0, 103.0, 3.0) is None
    assert acc.expire(12.9) is None  # 9.9 s since its weight
    timed_out = acc.expire(13.1)
    assert timed_out is not None and timed_out.reason == 'timeout' and timed_out.pack_id == 2
    a = acc.aim()
    assert (a.pack_id, a.grasp, a.held_g) == (3, 1, 0.0)
    # The lot is short by 0.8 + 1.0 g: the controller aims the next pack higher, by <= T1.
    assert a.quantity.need_g == pytest.approx(6.0 + 0.6)
    filled = acc.weighed(6.3, 104.0, 4.0)
    assert filled is not None and filled.reason == 'filled'
    c = acc.compliance()
    assert c.packs == 3 and c.grasps == 5 and (c.below_t1, c.rejects) == (2, 0)
    assert acc.new_lot() is None and acc.lot == []


def _run_lot(
    policy: str, packs: int, max_topups: int, seed: int
) -> tuple[list[float], list[int], list[bool], list[bool]]:
    """``packs`` packs of one simulated lot under the physics oracle's distribution.

    Also, for each grasp that ended a pack: whether its aim could be met (some candidate met
    it), and whether it fell below its floor.
    """
    cfg = SimConfig()
    cell = SimCell(cfg, 'f1', 'green_onion', seed)
    tol = tolerable_negative_error(6.0)
    acc = PackAccumulator(PackConfig(tol, tail_bound=0.005, max_topups=max_topups))
    depths = np.linspace(cfg.depth_min_mm, cfg.depth_max_mm, 64)
    met: list[bool] = []
    short: list[bool] = []
    while len(acc.lot) < packs:
        _, t = cell.observe()
        a = acc.aim()
        mu = cell.expected_weight(depths)
        sigma = np.maximum(cell.noise_std(depths), 1e-6)
        k = choose_depth(depths, mu, sigma, a.target_g, 0.75, policy, aim=a.quantity)
        q = a.quantity
        ok = (mu >= q.need_g) & (shortfall_probability(mu, sigma, q.floor_g) <= q.tail_bound)
        w = cell.grasp(float(depths[k]))
        if acc.weighed(w, t, t) is not None and q.floor_g > -math.inf:
            met.append(bool(ok.any()))
            short.append(w < q.floor_g)
    return [p.weight_g for p in acc.lot], [p.grasps for p in acc.lot], met, short


def test_the_policy_keeps_its_tail_bound_where_the_tray_allows() -> None:
    """Where some depth meets the aim the oracle's shortfall rate is the bound, 0.5 %.

    Tolerance: of ~380 such grasps ~2 fall short; 7 or more has p < 0.01 (binomial). Some
    regions hold too little food for any depth to reach Qn - T1 (the volume saturates at the
    floor): those packs are short whatever the policy, and a top-up is what rescues them.
    """
    weights, grasps, met, short = _run_lot('average_quantity', 400, 0, seed=90_010)
    where = [s for m, s in zip(met, short, strict=True) if m]
    assert len(where) > 300
    assert sum(where) <= 6, (sum(where), len(where))
    unreachable = [s for m, s in zip(met, short, strict=True) if not m]
    assert unreachable and sum(unreachable) > len(unreachable) / 3  # the tray's limit
    c = compliance(weights, 6.0, 0.6, grasps)
    band, _, _, _ = _run_lot('max_in_tolerance', 400, 0, seed=90_010)
    assert compliance(band, 6.0, 0.6).below_t1 > c.below_t1  # the band policy's tail is fatter


def test_top_up_makes_the_lot_comply() -> None:
    """With two top-ups the lot complies; without, the tray's thin regions fail it."""
    weights, grasps, _, _ = _run_lot('average_quantity', 300, 2, seed=90_011)
    c = compliance(weights, 6.0, 0.6, grasps)
    single, _, _, _ = _run_lot('average_quantity', 300, 0, seed=90_011)
    one = compliance(single, 6.0, 0.6)
    assert c.complies, c
    assert c.below_t1 < one.below_t1 and c.rejects <= one.rejects, (c, one)
    assert 1.0 < c.grasps_per_pack < 1.5, c
