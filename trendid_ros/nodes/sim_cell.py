# mypy: disable-error-code="no-untyped-call"
"""``sim_cell``: a simulated SCARA cell as a live cell over ROS topics.

The cell is any :class:`~trendid_ros.core.cell_protocol.GraspCell`: the closed-form
:class:`SimCell` (``world_file`` empty) or the MuJoCo :class:`WorldCell` of a world file
(``world_file``: config/worlds/*.yaml, docs/WORLD.md); its calibration is the cell's
(``cell.calibration``), the depth range it clips to the simulator's (``SimConfig`` or the world
file's ``session``), the image size the world file's camera (``image_px`` is then ignored).

First (``calibrate_node``) it sets the node's cell calibration parameters to its factory's
(``cell.calibration``: scale, floor, footprint, surface reference) in one atomic
``set_parameters_atomically`` call and waits until the node accepts them, so a node that serves
cells of several factories in turn (the demo's) computes each one's footprint volumes with its
own gripper. One cycle: observe the next candidate region and publish its ``depth/camera_info``
(a pinhole camera whose scale at the tray floor is the factory's mm_per_px: fx = fy = floor_mm
/ mm_per_px) and then its depth image on ``depth/image_raw`` (header stamp = the simulated
time, so the Trend sees the cell's real time gaps); wait for ``grasp/insertion_depth``; grasp
at that depth (clipped to the cell's range); publish ``grasp/executed_depth`` (optional) and
then ``scale/weight``; once the node's ``trend/state`` for that grasp came (``wait_for_trend``;
at most ``decision_timeout_s``) and ``period_s`` of wall time passed, the next image. Waiting
for the update, as a real cell's seconds-long cycle does, makes every decision use the Trend of
all the grasps before it however loaded the machine is. An image with no answer within
``decision_timeout_s`` is published again (best-effort delivery may drop it). After ``grasps``
cycles (0: never) the node waits up to 1 s for its last weight to be acknowledged (the reader
acknowledges on the writer's next heartbeat, so this often times out although the weight was
delivered at once) and exits 0.

``scale_mode`` ``stream``: the scale is a simulated load cell
(:class:`~trendid_ros.core.sim.load_cell.LoadCell`: second-order ring-down, noise, vibration,
drift) publishing its reading on ``scale/weight`` every 1 / ``scale_rate_hz`` s of wall time
from the start (a WrenchStamped stamped with the sample's time on the node's clock); the
grasped food lands on it ``scale_place_s`` after the grasp, and the next image comes no
sooner than ``scale_cycle_s`` after the landing (and, with ``wait_for_trend``, after the
node's update, which follows its settle rule). ``scale_empty_every`` N: the bin is emptied
(a negative step) ``scale_cycle_s`` after every N-th landing. The run ends ``scale_cycle_s``
after the last landing.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rclpy.utilities import ok, try_shutdown
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64, Float64MultiArray

from trendid_ros import rosenv
from trendid_ros.core.cell_protocol import GraspCell
from trendid_ros.core.sim import SimCell, SimConfig, SimConfigError
from trendid_ros.core.sim.load_cell import LoadCell, LoadCellConfig
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.cell_calibration import as_params

_LOAD_CELL = LoadCellConfig()

PARAMETERS: dict[str, tuple[Any, str]] = {
    'world_file': (
        '',
        'World file (YAML, docs/WORLD.md): the MuJoCo granular cell; empty: the closed-form '
        'simulator.',
    ),
    'factory': ('f1', 'Factory (robot and gripper): f1, f2 or f3 (a world file: its grippers).'),
    'material': ('green_onion', 'Material: green_onion or chili.'),
    'seed': (1000, 'Seed of the environment (tray, latent drift, noise, timing).'),
    'condition': (-1, "Index of the material's latent condition; -1: drawn from the seed."),
    'date': ('', 'ISO date of the session (its start time); empty: the simulator default.'),
    'start_s': (
        0.0,
        'UNIX time of the first image, s (e.g. a lot following another in the same shift); '
        '0: from date.',
    ),
    'grasps': (45, 'Cycles to run before exiting; 0: run until stopped.'),
    'period_s': (0.0, 'Wall-clock seconds between a weight and the next image; 0: at once.'),
    'decision_timeout_s': (2.0, 'Publish the image again if no depth came within this, s.'),
    'wait_for_trend': (
        True,
        "Before the next image, wait (at most decision_timeout_s) for the node's trend/state "
        'after the weight.',
    ),
    'image_encoding': ('16UC1', 'Depth image encoding: 16UC1 (mm) or 32FC1 (m).'),
    'image_px': (
        64,
        'Side of the simulated depth image, pixels (closed-form only: a world file states its '
        "camera's).",
    ),
    'scale_msg_type': ('float64', 'scale/weight type: float64 (g) or wrench (force.z, N).'),
    'publish_executed_depth': (
        True,
        'Publish grasp/executed_depth before each weight (the weight once the node has it).',
    ),
    'scale_mode': (
        'per_grasp',
        'scale/weight: per_grasp (one message per grasp, its weight) or stream (a simulated '
        "load cell's reading at scale_rate_hz, each grasp a step that rings down and settles).",
    ),
    'scale_rate_hz': (_LOAD_CELL.rate_hz, 'stream: samples per second.'),
    'scale_noise_g': (_LOAD_CELL.noise_g, 'stream: white noise of each sample, g (std).'),
    'scale_place_s': (0.3, 'stream: wall seconds from the grasp to the food landing.'),
    'scale_cycle_s': (
        1.5,
        'stream: shortest wall time from a landing to the next image, s (the scale rings '
        'down meanwhile).',
    ),
    'scale_empty_every': (
        0,
        'stream: empty the bin scale_cycle_s after every N-th landing (a negative step); '
        '0: never.',
    ),
    'calibrate_node': (
        True,
        "Before the first image, set the node's cell calibration parameters to this factory's "
        '(grasp_weight_predictor/set_parameters_atomically in this namespace) and wait until '
        'it accepts them; a refusal ends the cell (exit 1).',
    ),
    'min_subscribers': (
        1,
        'Start once this many subscribers listen on scale/weight and grasp/executed_depth '
        '(the node, plus any monitor).',
    ),
}
"""Name: (default, description) of every parameter."""


class SimCellNode(Node):
    """The cell loop (module docstring), driven by a 10 ms timer and the depth callback."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sim_cell', **kwargs)
        p = {
            name: self.declare_parameter(name, d, _describe(doc)).value
            for name, (d, doc) in PARAMETERS.items()
        }
        self.p = p
        """Parameter values (read at start)."""
        if p['image_encoding'] not in ('16UC1', '32FC1'):
            raise SimConfigError(f'image_encoding {p["image_encoding"]!r}: 16UC1 or 32FC1')
        if p['scale_msg_type'] not in ('float64', 'wrench'):
            raise SimConfigError(f'scale_msg_type {p["scale_msg_type"]!r}: float64 or wrench')
        if p['scale_mode'] not in ('per_grasp', 'stream'):
            raise SimConfigError(f'scale_mode {p["scale_mode"]!r}: per_grasp or stream')
        self.cell, self.depth_range = build_cell(p)
        """The simulated cell, and the insertion depths it clips to (mm)."""
        if p['start_s'] > 0:
            self.cell.t_s = float(p['start_s'])  # the first observation is stamped with it
        self.calibration = self.cell.calibration
        """The factory's cell calibration (at this image size)."""
        self._pub_image = self.create_publisher(Image, topics.IMAGE, topics.PUBLISHER_IMAGE_QOS)
        self._pub_camera = self.create_publisher(
            CameraInfo, topics.CAMERA_INFO, topics.PUBLISHER_IMAGE_QOS
        )
        self.failed = ''
        """Why the cell ended early (the node refused the calibration); '' if it did not."""
        self._calibrated = not p['calibrate_node']
        self._calibrating: Future | None = None
        self._set_client = self.create_client(
            SetParametersAtomically, f'{topics.NODE_NAME}/set_parameters_atomically'
        )
        self._pub_exec = self.create_publisher(
            Float64, topics.EXECUTED_DEPTH, topics.ORDERED_EVENT_QOS
        )
        weight_type = WrenchStamped if p['scale_msg_type'] == 'wrench' else Float64
        weight_qos = topics.SCALE_STREAM_QOS if p['scale_mode'] == 'stream' else topics.EVENT_QOS
        self._pub_weight = self.create_publisher(weight_type, topics.WEIGHT, weight_qos)
        self._sub_depth = self.create_subscription(
            Float64, topics.INSERTION_DEPTH, self._on_depth, topics.EVENT_QOS
        )
        self._trends = 0
        self._trends_at_weight: int | None = None  # trend/state count when the weight went
        self.create_subscription(
            Float64MultiArray, topics.TREND, self._on_trend, topics.TREND_LISTENER_QOS
        )
        self.done = 0
        """Cycles completed."""
        self.finished = False
        """True once ``grasps`` cycles are done."""
        self._image: Image | None = None
        self._sent_at = 0.0
        self._next_at = 0.0
        self._retries = 0
        self._weighed_at = 0.0
        self._scale: LoadCell | None = None
        """The load cell (stream mode); its clock: wall seconds since the start."""
        self._t0 = time.monotonic()
        self._stamp0_ns = self.get_clock().now().nanoseconds
        self._landings = 0
        self._finish_at = math.inf
        if p['scale_mode'] == 'stream':
            self._scale = LoadCell(
                LoadCellConfig(
                    rate_hz=float(p['scale_rate_hz']), noise_g=float(p['scale_noise_g'])
                ),
                seed=int(p['seed']),
            )
        self.create_timer(0.01, self._tick)
        self.get_logger().info(
            f'cell {p["world_file"] or "closed-form"} {p["factory"]} {p["material"]} '
            f'seed {p["seed"]} condition '
            f'{self.cell.condition}: {p["grasps"] or "unlimited"} grasps, waiting for the node'
        )

    def _calibrate(self) -> None:
        """Ask the node to take the factory's calibration (once its service is there)."""
        if self._calibrating is not None or not self._set_client.service_is_ready():
            return
        request = SetParametersAtomically.Request()
        request.parameters = [
            Parameter(name, value=value).to_parameter_msg()
            for name, value in as_params(self.calibration).items()
        ]
        self._calibrating = self._set_client.call_async(request)
        self._calibrating.add_done_callback(self._on_calibrated)

    def _on_calibrated(self, future: Future) -> None:
        response = future.result()
        result = getattr(response, 'result', None)
        if result is not None and result.successful:
            self._calibrated = True
            self.get_logger().info(f'the node took the {self.p["factory"]} cell calibration')
            return
        reason = result.reason if result is not None else 'no answer'
        self.failed = f'the node refused the {self.p["factory"]} cell calibration: {reason}'
        self.get_logger().error(self.failed)
        self.finished = True

    def _ready(self) -> bool:
        if not self._calibrated:
            self._calibrate()
            return False
        return (
            self._pub_image.get_subscription_count() > 0
            and self._sub_depth.get_publisher_count() > 0
            and self._pub_weight.get_subscription_count() >= self.p['min_subscribers']
            and (
                not self.p['publish_executed_depth']
                or self._pub_exec.get_subscription_count() >= self.p['min_subscribers']
            )
        )

    def _tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if self._scale is not None:
            self._stream(now)
            if now >= self._finish_at:
                self._finish()
                return
        if self.p['grasps'] and self.done >= self.p['grasps']:
            return  # stream: the last step is settling
        if self._image is None:
            if now >= self._next_at and self._updated(now) and self._ready():
                if not self.done and not self._retries:
                    self.get_logger().info('the node is there: starting')
                self._observe()
        elif now - self._sent_at > self.p['decision_timeout_s']:
            self._retries += 1
            self.get_logger().warning(
                f'no insertion depth within {self.p["decision_timeout_s"]} s; '
                f'publishing the image again ({self._retries} so far)'
            )
            self._send_image()

    def _on_trend(self, _msg: Float64MultiArray) -> None:
        self._trends += 1

    def _updated(self, now: float) -> bool:
        """The node published its Trend after the last weight (or it never will in time)."""
        return (
            self._trends_at_weight is None
            or self._trends > self._trends_at_weight
            or now - self._weighed_at > self.p['decision_timeout_s']
        )

    def _observe(self) -> None:
        image_mm, t_s = self.cell.observe()
        msg = ros_messages.mm_to_image(image_mm, self.p['image_encoding'])
        msg.header.stamp = ros_messages.s_to_stamp(t_s)
        msg.header.frame_id = 'depth_camera'
        self._image = msg
        self._send_image()

    def _send_image(self) -> None:
        assert self._image is not None
        self._sent_at = time.monotonic()
        cal, image = self.calibration, self._image
        info = ros_messages.camera_info_msg(cal.mm_per_px, cal.floor_mm, image.height, image.width)
        info.header = image.header
        self._pub_camera.publish(info)
        self._pub_image.publish(image)

    def _stream(self, now: float) -> None:
        """Publish the load cell's samples due by now (module docstring)."""
        assert self._scale is not None
        times, grams = self._scale.read_until(now - self._t0)
        for t, g in zip(times, grams, strict=True):
            if self.p['scale_msg_type'] == 'wrench':
                w = ros_messages.g_to_wrench(float(g))
                w.header.stamp = ros_messages.s_to_stamp(self._stamp0_ns / 1e9 + float(t))
                w.header.frame_id = 'scale'
                self._pub_weight.publish(w)
            else:
                self._pub_weight.publish(Float64(data=float(g)))

    def _land(self, weight: float) -> None:
        """Stream mode: the grasped food lands on the load cell; when the next image may come."""
        assert self._scale is not None
        place, cycle = float(self.p['scale_place_s']), float(self.p['scale_cycle_s'])
        land = time.monotonic() + place
        self._scale.place(land - self._t0, weight)
        self._landings += 1
        wait = cycle
        every = int(self.p['scale_empty_every'])
        if every and self._landings % every == 0:
            self._scale.place(land + cycle - self._t0, -self._scale.content_g())
            wait += cycle
        self._weighed_at = land
        self._next_at = land + wait + self.p['period_s']
        if self.p['grasps'] and self.done + 1 >= self.p['grasps']:
            self._finish_at = land + wait

    def _finish(self) -> None:
        self.finished = True
        t0 = time.monotonic()
        acked = self._pub_weight.wait_for_all_acked(Duration(seconds=1.0))
        self.get_logger().info(
            f'{self.done} grasps done (last messages acknowledged: {acked}, '
            f'{time.monotonic() - t0:.2f} s)'
        )

    def _on_depth(self, msg: Float64) -> None:
        if self._image is None or self.finished:
            return  # an answer to an image already grasped (a repeat): nothing to do
        depth = float(msg.data)
        if not math.isfinite(depth):
            self.get_logger().warning(f'ignoring insertion depth {depth}')
            return
        depth = float(np.clip(depth, *self.depth_range))
        weight = self.cell.grasp(depth)
        stamp = self._image.header.stamp
        self._image = None
        if self.p['publish_executed_depth']:  # the node has it before the weight
            topics.publish_in_order(
                self._pub_exec, Float64(data=depth), self.p['decision_timeout_s']
            )
        if self.p['wait_for_trend']:
            self._trends_at_weight, self._weighed_at = self._trends, time.monotonic()
        if self._scale is not None:
            self._land(weight)
            self.done += 1
            return
        if self.p['scale_msg_type'] == 'wrench':
            w = ros_messages.g_to_wrench(weight)
            w.header.stamp = stamp
            w.header.frame_id = 'scale'
            self._pub_weight.publish(w)
        else:
            self._pub_weight.publish(Float64(data=weight))
        self.done += 1
        self._next_at = time.monotonic() + self.p['period_s']
        if self.p['grasps'] and self.done >= self.p['grasps']:
            self._finish()


def build_cell(p: dict[str, Any]) -> tuple[GraspCell, tuple[float, float]]:
    """The cell the parameters describe (`PARAMETERS`) and its depth range, mm.

    A ``world_file``: a :class:`WorldCell` of that world (its file and field named in a
    ``WorldFileError`` on a bad file, factory or material); else a :class:`SimCell`.
    """
    condition = None if p['condition'] < 0 else int(p['condition'])
    date = p['date'] or None
    if p['world_file']:
        from trendid_ros.core.world import WorldCell, load_world  # mujoco only when asked

        world = load_world(p['world_file'])
        cell = WorldCell(world, p['factory'], p['material'], int(p['seed']), condition, date)
        return cell, (world.session.depth_min_mm, world.session.depth_max_mm)
    cfg = SimConfig(image_px=int(p['image_px']))
    sim = SimCell(cfg, p['factory'], p['material'], int(p['seed']), condition, date)
    return sim, (cfg.depth_min_mm, cfg.depth_max_mm)


def _describe(doc: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=doc, read_only=True)


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy form): run the cell until done or SIGINT/SIGTERM."""
    code = 0
    node: SimCellNode | None = None
    rosenv.use_fastdds_profile()  # before rclpy: loopback UDP, big SHM segments
    try:
        rclpy.init(args=args)
        node = SimCellNode()
        while ok() and not node.finished:
            rclpy.spin_once(node, timeout_sec=0.1)
        if node.failed:
            print(f'sim_cell: {node.failed}', file=sys.stderr)
            code = 1
    except (SimConfigError, ValueError) as e:
        print(f'sim_cell: cannot start: {e}', file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
