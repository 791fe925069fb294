"""A full camera frame and a region of interest (parameters or ``depth/roi``), over DDS.

The node runs in the test process (test/node_in_process.py); the refusal at start is a process.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from node_harness import (
    BIN,
    WAIT_S,
    cell_client,
    log_on_failure,
    node_in_process,
    sim_images,
    tiny_model,
    wait_until,
)
from sensor_msgs.msg import RegionOfInterest

from trendid_ros.core.model import GraspModel
from trendid_ros.nodes import topics

pytestmark = [pytest.mark.ros]

X, Y = 200, 150
"""Where the simulator's 64 x 64 region lies in the 640 x 480 frame."""


def _frame(region: np.ndarray, seed: int = 3) -> np.ndarray:
    """A 640 x 480 frame: a bumpy surface, 0-reading holes, and ``region`` at (X, Y)."""
    rng = np.random.default_rng(seed)
    frame = (420.0 + rng.normal(0.0, 6.0, (480, 640))).astype(np.float32)
    frame[rng.random((480, 640)) < 0.03] = np.nan
    frame[Y : Y + 64, X : X + 64] = region
    return frame


@pytest.mark.slow
def test_a_region_of_a_full_frame_decides_as_the_region_alone(tmp_path: Path) -> None:
    assert GraspModel.load(tiny_model()).config.region_mm == 64.0  # 64 px x 1 mm (sim)
    images, times = sim_images(2)
    roi = {'roi_x': X, 'roi_y': Y, 'roi_width': 64, 'roi_height': 64, 'roi_mm_per_px': 1.0}
    with (
        node_in_process(tmp_path, {**roi, 'image_reliability': 'reliable'}) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        frame = c.image(_frame(images[0]), times[0])
        rows_frame, depth_frame = c.decide(frame)
        # The region alone, with the whole image as the region (its scale checked: 64 mm).
        results = c.set_params(roi_x=0, roi_y=0, roi_width=0, roi_height=0)
        assert all(r.successful for r in results)
        rows_alone, depth_alone = c.decide(c.image(images[0], times[0]))
        # The same pixels through the same code: equal to float rounding.
        np.testing.assert_allclose(rows_frame, rows_alone, rtol=0, atol=1e-6)
        assert depth_frame == depth_alone
        # The whole 640 x 480 frame is 480 mm across, not the model's 64 mm: rejected.
        c.no_decision(frame)
        wait_until(lambda: c.counter('rejected.image_roi_scale') == 1, WAIT_S, 'image_roi_scale')

        # The roi topic overrides the parameters: the region again, then elsewhere.
        pub = c.create_publisher(RegionOfInterest, topics.ROI, topics.EVENT_QOS)
        wait_until(lambda: pub.get_subscription_count() > 0, WAIT_S, 'the roi subscription')

        def use_topic_roi(x: int, y: int, n: int) -> None:
            pub.publish(RegionOfInterest(x_offset=x, y_offset=y, width=64, height=64))
            line = f'region of interest from {topics.ROI}: x {x}, y {y}, 64 x 64 px'
            wait_until(lambda: node.log_text().count(line) >= n, WAIT_S, line)

        use_topic_roi(X, Y, 1)
        rows_topic, _ = c.decide(frame)
        np.testing.assert_allclose(rows_topic, rows_alone, rtol=0, atol=1e-6)
        use_topic_roi(0, 0, 1)  # the background: a different prediction (the crop matters)
        rows_other, _ = c.decide(frame)
        assert np.abs(rows_other[:, 1] - rows_alone[:, 1]).max() > 0.01
        # A topic region of the wrong scale is refused, counted, and the last one kept.
        pub.publish(RegionOfInterest(x_offset=X, y_offset=Y, width=200, height=200))
        wait_until(
            lambda: c.counter('rejected.roi_scale_mismatch') == 1, WAIT_S, 'roi_scale_mismatch'
        )
        np.testing.assert_array_equal(c.decide(frame)[0], rows_other)

        # A parameter change replaces the topic's region; one outside the frame is rejected.
        results = c.set_params(roi_x=600, roi_width=64, roi_height=64)
        assert all(r.successful for r in results), [r.reason for r in results]
        c.no_decision(frame)
        wait_until(
            lambda: c.counter('rejected.image_roi_outside') == 1, WAIT_S, 'image_roi_outside'
        )
        # A region of the wrong scale is refused with the reason; the old values stay.
        (r,) = c.set_params(roi_width=200)  # 64 px high: 64 mm, the shorter side
        assert r.successful, r.reason
        (r,) = c.set_params(roi_height=200)
        assert not r.successful and 'trained on 64 mm regions' in r.reason, r.reason
        (r,) = c.set_params(roi_mm_per_px=0.25)  # 64 px x 0.25 mm = 16 mm
        assert not r.successful and 'covers 16 mm' in r.reason, r.reason
        assert c.get_params('roi_height', 'roi_mm_per_px') == {
            'roi_height': 64,
            'roi_mm_per_px': 1.0,
        }
        results = c.set_params(
            roi_width=64, roi_x=X, roi_y=Y, roi_mm_per_px=1.1
        )  # 70.4 mm: within 20 %
        assert all(r.successful for r in results), [r.reason for r in results]
        np.testing.assert_allclose(c.decide(frame)[0], rows_alone, rtol=0, atol=1e-6)
        assert c.counter('rejected_total') == 3
        assert node.poll() is None
    assert node.stop() == 0


def test_a_region_of_the_wrong_scale_at_start_stops_the_node_with_exit_1() -> None:
    args = [
        f'model_path:={tiny_model()}',
        'roi_width:=320',
        'roi_height:=240',
        'roi_mm_per_px:=1.0',
    ]
    p = subprocess.run(
        [str(BIN / 'grasp_weight_node'), '--ros-args', *(a for v in args for a in ('-p', v))],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1, p.stderr
    assert 'cannot start: parameter roi_width refused: region of interest' in p.stderr, p.stderr
    assert 'covers 240 mm' in p.stderr and 'trained on 64 mm regions' in p.stderr, p.stderr
    assert 'Traceback' not in p.stderr
