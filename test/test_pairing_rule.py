"""The grasp-cycle rule of INTERFACE.md: decisions, executed depths and weights -> grasps."""

from __future__ import annotations

import math

from trendid_ros.core.pairing import GraspPairer, LabelledGrasp, Reject, Rejection


def _grasp(result: object) -> LabelledGrasp[int]:
    assert isinstance(result, LabelledGrasp), result
    return result


def _reason(result: object) -> Reject:
    assert isinstance(result, Rejection), result
    return result.reason


def test_full_cycle_uses_executed_depth_and_image_stamp() -> None:
    p: GraspPairer[int] = GraspPairer()
    assert p.on_decision(10.0, 20.0, 7, stamp_s=9.9) is None
    assert p.on_executed_depth(11.0, 21.5) is None
    g = _grasp(p.on_weight(12.0, 33.0))
    assert (g.ref, g.depth_mm, g.weight_g, g.t_s, g.decided_depth_mm) == (7, 21.5, 33.0, 9.9, 20.0)
    assert p.report.paired == 1
    assert p.finish() == []


def test_without_executed_depth_the_decided_depth_counts() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 18.0, 0, stamp_s=1.0)
    g = _grasp(p.on_weight(2.0, 30.0))
    assert g.depth_mm == 18.0


def test_next_image_between_executed_depth_and_weight_does_not_steal_the_weight() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 18.0, 0, stamp_s=1.0)
    p.on_executed_depth(2.0, 19.0)
    p.on_decision(2.5, 25.0, 1, stamp_s=2.5)  # the next cycle's image comes early
    g = _grasp(p.on_weight(3.0, 30.0))
    assert (g.ref, g.depth_mm) == (0, 19.0)
    p.on_executed_depth(4.0, 26.0)
    g = _grasp(p.on_weight(5.0, 40.0))
    assert (g.ref, g.depth_mm) == (1, 26.0)
    assert p.finish() == []
    assert p.report.unpaired_images == 0


def test_superseded_images_are_reported_unpaired() -> None:
    p: GraspPairer[int] = GraspPairer()
    for i in range(3):  # three images, no grasp between them
        p.on_decision(float(i), 20.0, i, stamp_s=float(i))
    assert p.drain_unpaired() == [0, 1]  # only the newest one may still pair
    g = _grasp(p.on_weight(3.5, 30.0))
    assert g.ref == 2
    p.on_decision(4.0, 20.0, 3, stamp_s=4.0)
    assert p.finish() == [3]  # the last image never got its weight
    assert p.report.unpaired_images == 3


def test_second_weight_is_a_duplicate() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 18.0, 0, stamp_s=1.0)
    _grasp(p.on_weight(2.0, 30.0))
    assert _reason(p.on_weight(2.1, 30.0)) is Reject.DUPLICATE
    p.on_executed_depth(2.2, 18.0)  # an executed depth alone does not make a new grasp
    assert _reason(p.on_weight(2.3, 30.0)) is Reject.DUPLICATE
    assert p.report.rejected[Reject.DUPLICATE] == 2
    assert p.report.paired == 1


def test_weight_before_any_decision_is_rejected() -> None:
    p: GraspPairer[int] = GraspPairer()
    assert _reason(p.on_weight(1.0, 30.0)) is Reject.NO_PENDING_DECISION
    p.on_executed_depth(2.0, 19.0)
    p.on_decision(2.5, 20.0, 0, stamp_s=2.5)  # after the executed depth: not its decision
    assert _reason(p.on_weight(3.0, 30.0)) is Reject.NO_PENDING_DECISION
    assert p.report.rejected[Reject.NO_PENDING_DECISION] == 2
    # The decision is still pending and pairs with the next weight.
    assert _grasp(p.on_weight(4.0, 31.0)).ref == 0


def test_time_backwards_and_non_finite_inputs_are_rejected() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(5.0, 20.0, 0, stamp_s=5.0)
    assert _reason(p.on_decision(4.0, 20.0, 1, stamp_s=4.0)) is Reject.TIME_BACKWARDS
    assert _reason(p.on_decision(6.0, 20.0, 2, stamp_s=4.0)) is Reject.TIME_BACKWARDS  # stamp
    assert _reason(p.on_executed_depth(4.5, 20.0)) is Reject.TIME_BACKWARDS
    assert _reason(p.on_weight(4.5, 20.0)) is Reject.TIME_BACKWARDS
    assert _reason(p.on_weight(7.0, math.nan)) is Reject.NOT_FINITE
    assert _reason(p.on_executed_depth(7.0, math.inf)) is Reject.NOT_FINITE
    assert _reason(p.on_decision(7.0, math.nan, 3, stamp_s=7.0)) is Reject.NOT_FINITE
    assert p.drain_unpaired() == [1, 2, 3]
    assert _grasp(p.on_weight(8.0, 30.0)).ref == 0
    assert p.report.rejected[Reject.TIME_BACKWARDS] == 4
    assert p.report.rejected[Reject.NOT_FINITE] == 3


def test_superseded_executed_depth_is_reported_and_the_latest_counts() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 18.0, 0, stamp_s=1.0)
    assert p.on_executed_depth(2.0, 19.0) is None
    assert _reason(p.on_executed_depth(2.5, 22.0)) is Reject.EXECUTED_SUPERSEDED
    assert _grasp(p.on_weight(3.0, 30.0)).depth_mm == 22.0


def test_bag_images_need_an_executed_depth() -> None:
    p: GraspPairer[int] = GraspPairer()
    assert p.on_image(1.0, 0, stamp_s=0.97) is None
    p.on_executed_depth(2.0, 19.0)
    g = _grasp(p.on_weight(3.0, 30.0))
    assert (g.ref, g.depth_mm, g.t_s) == (0, 19.0, 0.97)
    assert math.isnan(g.decided_depth_mm)
    p.on_image(4.0, 1, stamp_s=4.0)
    assert _reason(p.on_weight(5.0, 30.0)) is Reject.NO_DEPTH
    assert p.drain_unpaired() == [1]


def test_ties_count_as_before() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 18.0, 0, stamp_s=1.0)
    p.on_executed_depth(1.0, 19.0)
    p.on_decision(1.0, 20.0, 1, stamp_s=1.0)  # same instant: the newest decision wins
    assert _grasp(p.on_weight(1.0, 30.0)).ref == 1
    assert p.finish() == [0]
