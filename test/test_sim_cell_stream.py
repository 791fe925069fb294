"""`sim_cell` with a simulated load cell (scale_mode stream), over real DDS.

The test plays the node: it answers every image with 30 mm and records the scale's stream.
The settle rule over what arrived (at its header stamps, or at arrival for Float64) must
give back the weights the simulated cell grasped (the same SimCell, seed and depths, run
here), within 0.3 g, and count the bin's emptying as a negative step.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest
from geometry_msgs.msg import WrenchStamped
from node_harness import WAIT_S, log_on_failure, start_sim_cell, wait_until
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float64

from trendid_ros.core.scale import SettledStepDetector, StepKind
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.spinner import background_spinner

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEPTH_MM = 30.0
STEP_TOLERANCE_G = 0.3


class _Robot(Node):
    """Answers each image with DEPTH_MM; keeps the scale's samples (time, grams)."""

    def __init__(self, wrench: bool, **kwargs: Any) -> None:
        super().__init__('test_robot', **kwargs)
        self.images = 0
        self.samples: list[tuple[float, float]] = []
        self.lock = threading.Lock()
        self._depth = self.create_publisher(Float64, topics.INSERTION_DEPTH, topics.EVENT_QOS)
        self.create_subscription(Image, topics.IMAGE, self._on_image, topics.image_qos())
        self.create_subscription(
            Float64, topics.EXECUTED_DEPTH, lambda _m: None, topics.EVENT_LISTENER_QOS
        )
        self.create_subscription(
            WrenchStamped if wrench else Float64,
            topics.WEIGHT,
            self._on_weight,
            topics.SCALE_STREAM_QOS,
        )

    def _on_image(self, _msg: Image) -> None:
        with self.lock:
            self.images += 1
        self._depth.publish(Float64(data=DEPTH_MM))

    def _on_weight(self, msg: Float64 | WrenchStamped) -> None:
        if isinstance(msg, WrenchStamped):
            sample = (ros_messages.stamp_to_s(msg.header.stamp), ros_messages.wrench_to_g(msg))
        else:
            sample = (time.monotonic(), float(msg.data))
        with self.lock:
            self.samples.append(sample)


def _grasp_steps(robot: Any) -> int:
    with robot.lock:
        samples = list(robot.samples)
    det = SettledStepDetector()
    return sum(
        1 for t, g in samples if (e := det.add(t, g)) is not None and e.kind is StepKind.GRASP
    )


@pytest.mark.parametrize(('wrench', 'rate_hz'), [(False, 100.0), (True, 500.0)])
def test_sim_cell_streams_a_load_cell_whose_settled_steps_are_the_grasps(
    tmp_path: Any, wrench: bool, rate_hz: float
) -> None:
    grasps, seed = 5, 31
    params = {
        'grasps': grasps,
        'seed': seed,
        'scale_mode': 'stream',
        'scale_msg_type': 'wrench' if wrench else 'float64',
        'scale_rate_hz': rate_hz,
        'scale_empty_every': 3,
        'wait_for_trend': False,
        'calibrate_node': False,  # the test plays the robot side; no grasp_weight_node here
    }
    with background_spinner() as spinner:
        robot = _Robot(wrench, context=spinner.context)
        spinner.add(robot)
        spinner.start()
        with start_sim_cell(tmp_path, params) as cell, log_on_failure(cell):
            assert cell.wait(WAIT_S + 30 * grasps) == 0
            wait_until(lambda: robot.images >= grasps, WAIT_S, 'the images')
            # the last samples may still be on their way when the cell has exited: wait for
            # the reading to settle on the last grasp in what arrived (the event, not a time)
            wait_until(lambda: _grasp_steps(robot) >= grasps, WAIT_S, 'the settled steps')
        with robot.lock:
            samples = list(robot.samples)
    truth_cell = SimCell(SimConfig(image_px=64), 'f1', 'green_onion', seed)
    truth = []
    for _ in range(grasps):
        truth_cell.observe()
        truth.append(truth_cell.grasp(DEPTH_MM))
    det = SettledStepDetector()
    events = [e for t, g in samples if (e := det.add(t, g)) is not None]
    found = [e.step_g for e in events if e.kind is StepKind.GRASP]
    assert len(found) == grasps, events
    assert max(abs(f - w) for f, w in zip(found, truth, strict=True)) <= STEP_TOLERANCE_G
    assert det.report.events[StepKind.NEGATIVE] == 1  # the bin emptied after the third
    assert det.report.events[StepKind.UNSETTLED] == 0
