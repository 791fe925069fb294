"""One pairing for a streaming camera and a continuous load cell (pairing, scale_feed)."""

from __future__ import annotations

import numpy as np
import pytest

from trendid_ros.core.pairing import GraspPairer, LabelledGrasp, Reject, Rejection
from trendid_ros.core.scale import StepKind
from trendid_ros.core.scale_feed import ScaleFeed
from trendid_ros.core.sim.load_cell import LoadCell, LoadCellConfig

CAMERA_HZ = 5.0


def test_a_held_onset_keeps_the_decisions_it_may_select() -> None:
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(1.0, 20.0, 1, 1.0)
    p.hold(1.5)
    p.on_decision(2.0, 21.0, 2, 2.0)
    p.on_decision(3.0, 22.0, 3, 3.0)
    assert p.pending == 3
    g = p.on_weight(4.0, 12.0, onset_s=1.5)
    assert isinstance(g, LabelledGrasp) and (g.ref, g.depth_mm) == (1, 20.0)
    assert sorted(p.drain_unpaired()) == [2]  # 3 may still pair with a later weight
    # Without the hold, the decisions before the newest are gone when the weight comes.
    q: GraspPairer[int] = GraspPairer()
    q.on_decision(1.0, 20.0, 1, 1.0)
    q.on_decision(2.0, 21.0, 2, 2.0)
    r = q.on_weight(4.0, 12.0, onset_s=1.5)
    assert isinstance(r, Rejection) and r.reason is Reject.NO_PENDING_DECISION


def test_an_executed_depth_anchors_a_streaming_camera_per_grasp_weight() -> None:
    """5 Hz frames; the tray changes at each grasp; the weight pairs the last frame before it.

    Cycle i: the robot grasps (executed depth) at 10 i + 4.1; frames before it show scene i,
    after it scene i + 1; the weight comes at 10 i + 7.3, after 16 more frames.
    """
    p: GraspPairer[tuple[int, int]] = GraspPairer()
    feed = ScaleFeed('per_grasp')
    events: list[tuple[float, str, int]] = []
    for k in range(int(50 * CAMERA_HZ)):
        events.append((k / CAMERA_HZ, 'frame', k))
    for i in range(5):
        events += [(10 * i + 4.1, 'executed', i), (10 * i + 7.3, 'weight', i)]
    grasps = []
    for t, kind, i in sorted(events):
        if kind == 'frame':
            scene = sum(1 for j in range(5) if 10 * j + 4.1 < t)
            assert p.on_decision(t, 30.0, (i, scene), t - 0.03) is None
        elif kind == 'executed':
            p.on_executed_depth(t, 25.0 + i)
        else:
            out = feed.on_scale(p, t, 10.0 + i)
            assert out.step is None and out.reason is None
            assert isinstance(out.paired, LabelledGrasp)
            grasps.append(out.paired)
    assert [g.ref[1] for g in grasps] == [0, 1, 2, 3, 4]  # each weight with its own scene
    assert [g.ref[0] for g in grasps] == [int((10 * i + 4.1) * CAMERA_HZ) for i in range(5)]
    assert [g.depth_mm for g in grasps] == [25.0, 26.0, 27.0, 28.0, 29.0]


def test_a_stream_step_pairs_the_last_frame_before_its_onset() -> None:
    """No executed depth: a 100 Hz load cell and 5 Hz frames; each grasp lands at 10 i + 5.1.

    The frames go on while the step rings down and settles (about 1 s); the step's anchor is
    its onset, so the grasp pairs the frame at 10 i + 5.0 (the last before it landed), with
    the step's weight and the decided depth.
    """
    cell = LoadCell(LoadCellConfig(rate_hz=100.0), seed=4)
    masses = [11.0, 23.5, 7.25, 18.0]
    p: GraspPairer[int] = GraspPairer()
    feed = ScaleFeed('stream')
    grasps: list[LabelledGrasp[int]] = []
    frame = 0
    for i, m in enumerate(masses):
        cell.place(10 * i + 5.1, m)
    for t, g in zip(*cell.read_until(10 * len(masses) + 3.0), strict=True):
        while frame / CAMERA_HZ <= t:
            p.on_decision(frame / CAMERA_HZ, 20.0 + frame, frame, frame / CAMERA_HZ)
            frame += 1
        out = feed.on_scale(p, float(t), float(g))
        if isinstance(out.paired, LabelledGrasp):
            grasps.append(out.paired)
    assert [g.ref for g in grasps] == [int((10 * i + 5.0) * CAMERA_HZ) for i in range(4)]
    np.testing.assert_allclose([g.weight_g for g in grasps], masses, atol=0.3)
    assert [g.depth_mm for g in grasps] == [20.0 + g.ref for g in grasps]
    assert feed.detector is not None
    assert feed.detector.report.events[StepKind.GRASP] == 4


def test_a_grasp_before_the_previous_step_settled_labels_nothing() -> None:
    """Grasp A lands at 2.0 s; grasp B is executed at 2.3 s, while A still rings: one merged
    step of both, which is refused (step_overlapped), not given to B."""
    cell = LoadCell(LoadCellConfig(rate_hz=100.0), seed=5)
    p: GraspPairer[str] = GraspPairer()
    feed = ScaleFeed('stream')
    p.on_decision(0.5, 20.0, 'A', 0.5)
    p.on_executed_depth(1.5, 20.0)
    cell.place(2.0, 14.0)
    cell.place(2.4, 16.0)
    outcomes = []
    for t, g in zip(*cell.read_until(6.0), strict=True):
        if t == pytest.approx(2.2):
            p.on_decision(2.2, 30.0, 'B', 2.2)
        if t == pytest.approx(2.3):
            p.on_executed_depth(2.3, 30.0)
        outcomes.append(feed.on_scale(p, float(t), float(g)))
    reasons = [o.reason for o in outcomes if o.reason is not None]
    assert reasons == ['step_overlapped']
    (merged,) = [o.step for o in outcomes if o.overlapped]
    assert merged is not None and merged.step_g == pytest.approx(30.0, abs=0.3)
    assert not any(isinstance(o.paired, LabelledGrasp) for o in outcomes)
    assert p.report.rejected[Reject.EXECUTED_SUPERSEDED] == 1


def test_stream_refusals_are_named_for_counting() -> None:
    p: GraspPairer[int] = GraspPairer()
    feed = ScaleFeed('stream')
    assert feed.on_scale(p, 0.0, 100.0).reason is None
    assert feed.on_scale(p, 0.01, float('nan')).reason == 'step_not_finite'
    assert feed.on_scale(p, -1.0, 100.0).reason == 'step_time_backwards'
    with pytest.raises(ValueError, match='stream'):
        ScaleFeed('continuous')  # type: ignore[arg-type]
