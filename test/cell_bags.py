"""Bags as a real cell records them, written with the ``rosbags`` writer (no project code).

From a simulated session (its images, executed depths and weights, the ground truth), a cell
whose camera streams at ``camera_hz`` and whose scale publishes once per grasp or streams its
reading (the simulated load cell, :mod:`trendid_ros.core.sim.load_cell`). Timing of grasp i
(``t_i`` on the camera's frame grid, ``GAP_S`` apart)::

    frames      every 1 / camera_hz s, stamped on the grid, logged LATENCY_S later; a frame
                stamped before t_i + EXECUTED_S shows scene i (the tray before grasp i), after
                it scene i + 1
    executed    logged at t_i + EXECUTED_S (grasp i used the last frame before it)
    weight      per grasp: logged at t_i + WEIGHT_S; stream: the mass lands at t_i + PLACE_S
                and the load cell streams all along

One frame per cycle (camera_hz 0): scene i once, stamped at ``paired_stamp(i)``, the frame a
streaming camera's grasp pairs with, so the two bags label the same grasps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from trendid_ros.bagio.layout import TYPESTORE, TopicConfig
from trendid_ros.core.roi import Roi
from trendid_ros.core.session import Session
from trendid_ros.core.sim.load_cell import LoadCell, LoadCellConfig

T = TYPESTORE.types
G = 9.80665
T0 = 1_772_000_000.0
"""First grasp, UNIX s (2026)."""
GAP_S = 6.0
LATENCY_S = 0.035
EXECUTED_S = 1.6
WEIGHT_S = 3.2
PLACE_S = 2.2
CELL = TopicConfig(
    image='/camera/depth/image_rect_raw',
    executed_depth='/robot/executed_depth',
    weight='/scale/weight',
    roi='/camera/depth/roi',
)
FLOOR_MM = 450.0
"""Depth of the frame around the tray region (the cell's floor)."""


@dataclass(frozen=True)
class CellBag:
    """How the cell records (module docstring)."""

    camera_hz: float = 5.0
    """Frame rate; 0: one frame per cycle."""
    scale: Literal['per_grasp', 'stream'] = 'per_grasp'
    """How the scale publishes."""
    wrench: bool = False
    """WrenchStamped (force.z N, stamped) instead of Float64 grams."""
    load_cell: LoadCellConfig = field(default_factory=LoadCellConfig)
    """The streaming scale."""
    frame: tuple[int, int] | None = None
    """(height, width) of a full camera frame the region sits in; None: the region alone."""
    region_at: tuple[int, int] = (0, 0)
    """(x, y) of the region in the frame."""
    roi_topic: bool = False
    """Record the region on the roi topic (once, at the start)."""
    stamp_offset_s: float = 0.0
    """One frame per cycle: its stamp after t_i (``paired_stamp`` of a streaming camera makes
    the same grasps), s."""
    storage: Literal['mcap', 'sqlite3'] = 'mcap'
    """rosbag2 storage plugin."""
    topics: TopicConfig = CELL
    """Topic names."""


def grasp_time(i: int) -> float:
    return T0 + GAP_S * i


def paired_offset_s(camera_hz: float) -> float:
    """Stamp of the last frame logged before a grasp's executed depth, after t_i, s."""
    if camera_hz <= 0:
        return 0.0
    period = 1.0 / camera_hz
    return float(np.floor((EXECUTED_S - LATENCY_S) / period - 1e-9)) * period


def paired_stamp(i: int, camera_hz: float) -> float:
    """Stamp of the frame grasp i pairs with (the last logged before its executed depth)."""
    return grasp_time(i) + paired_offset_s(camera_hz)


def header(t_s: float, frame: str) -> Any:
    ns = round((t_s - T0) * 1e9) + round(T0) * 10**9
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
        frame_id=frame,
    )


def image_16uc1(t_s: float, mm: np.ndarray) -> Any:
    h, w = mm.shape
    px = np.where(np.isfinite(mm), np.clip(np.rint(mm), 1, 65535), 0).astype('<u2')
    return T['sensor_msgs/msg/Image'](
        header=header(t_s, 'camera_depth_optical_frame'),
        height=h,
        width=w,
        encoding='16UC1',
        is_bigendian=0,
        step=2 * w,
        data=px.view(np.uint8).ravel(),
    )


def _weight_msg(t_s: float, grams: float, wrench: bool) -> Any:
    if not wrench:
        return T['std_msgs/msg/Float64'](data=float(grams))
    v = T['geometry_msgs/msg/Vector3']
    return T['geometry_msgs/msg/WrenchStamped'](
        header=header(t_s, 'loadcell'),
        wrench=T['geometry_msgs/msg/Wrench'](
            force=v(x=0.0, y=0.0, z=grams / 1000 * G), torque=v(x=0.0, y=0.0, z=0.0)
        ),
    )


def _framed(image: np.ndarray, cfg: CellBag) -> np.ndarray:
    if cfg.frame is None:
        return image
    out = np.full(cfg.frame, FLOOR_MM, np.float32)
    x, y = cfg.region_at
    h, w = image.shape
    out[y : y + h, x : x + w] = image
    return out


def write_cell_bag(path: Path, session: Session, cfg: CellBag) -> list[float]:
    """Record the session as the cell does (module docstring); the stream's true masses.

    The session's grasps get the module's timing (its own times are not used).
    """
    tc = cfg.topics
    scale_type = 'geometry_msgs/msg/WrenchStamped' if cfg.wrench else 'std_msgs/msg/Float64'
    types = {
        tc.image: 'sensor_msgs/msg/Image',
        tc.executed_depth: 'std_msgs/msg/Float64',
        tc.weight: scale_type,
    }
    if cfg.roi_topic:
        types[tc.roi] = 'sensor_msgs/msg/RegionOfInterest'
    n = len(session)
    events: list[tuple[float, str, Any]] = []  # (log time, topic, message)
    if cfg.roi_topic:
        h, w = session.images_mm.shape[1:]
        x, y = cfg.region_at
        roi = T['sensor_msgs/msg/RegionOfInterest'](
            x_offset=x, y_offset=y, height=h, width=w, do_rectify=False
        )
        events.append((grasp_time(0) - 2.0, tc.roi, roi))
    if cfg.camera_hz > 0:
        period = 1.0 / cfg.camera_hz
        end = grasp_time(n - 1) + WEIGHT_S + 1.0
        for k in range(int(np.floor((end - grasp_time(0)) / period)) + 1):
            stamp = grasp_time(0) + k * period
            scene = min(
                (i for i in range(n) if stamp < grasp_time(i) + EXECUTED_S - LATENCY_S),
                default=n - 1,
            )
            msg = image_16uc1(stamp, _framed(session.images_mm[scene], cfg))
            events.append((stamp + LATENCY_S, tc.image, msg))
    else:
        for i in range(n):
            stamp = grasp_time(i) + cfg.stamp_offset_s
            msg = image_16uc1(stamp, _framed(session.images_mm[i], cfg))
            events.append((stamp + LATENCY_S, tc.image, msg))
    for i in range(n):
        f64 = T['std_msgs/msg/Float64'](data=float(session.depths_mm[i]))
        events.append((grasp_time(i) + EXECUTED_S, tc.executed_depth, f64))
    masses = [float(w) for w in session.weights_g]
    if cfg.scale == 'per_grasp':
        for i in range(n):
            t = grasp_time(i) + WEIGHT_S
            events.append((t, tc.weight, _weight_msg(t, masses[i], cfg.wrench)))
    else:
        cell = LoadCell(cfg.load_cell, seed=n, t0_s=grasp_time(0) - 2.0)
        for i in range(n):
            cell.place(grasp_time(i) + PLACE_S, masses[i])
        times, grams = cell.read_until(grasp_time(n - 1) + GAP_S)
        for t, g in zip(times, grams, strict=True):
            events.append((float(t) + 0.002, tc.weight, _weight_msg(float(t), g, cfg.wrench)))
    events.sort(key=lambda e: e[0])
    plugin = StoragePlugin.MCAP if cfg.storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, m, typestore=TYPESTORE) for t, m in types.items()}
        for t_s, topic, msg in events:
            raw = TYPESTORE.serialize_cdr(msg, types[topic])
            w.write(conns[topic], round((t_s - T0) * 1e9) + round(T0) * 10**9, raw)
    return masses


def region(cfg: CellBag, session: Session) -> Roi:
    """The region of interest of the cell's frames (where the session's images sit)."""
    h, w = session.images_mm.shape[1:]
    return Roi(cfg.region_at[0], cfg.region_at[1], w, h)


def calibration_file(folder: Path, factory: str = 'f1') -> Path:
    """The simulated factory's cell calibration as the YAML file an integrator writes."""
    from trendid_ros.core.sim import SimConfig

    cal = SimConfig().calibration(factory)
    path = folder / f'calibration_{factory}.yaml'
    path.write_text(''.join(f'{k}: {v!r}\n' for k, v in cal.to_dict().items()))
    return path
