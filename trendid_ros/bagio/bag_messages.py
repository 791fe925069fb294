"""Bag message <-> array conversion: REP-118 depth images, weights, timestamps.

Images: ``16UC1`` is depth in mm with 0 = invalid; ``32FC1`` is depth in m with NaN (also
+-inf and values <= 0) = invalid. The session form is float32 mm with NaN = invalid, so
writing 16UC1 rounds to the nearest mm (valid pixels clipped to [1, 65535]) and reading gives
back exactly the written integers. Weights: ``Float64`` grams, or ``WrenchStamped`` with
grams = 1000 * force.z / g, g = 9.80665 m/s^2.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from trendid_ros.bagio.errors import BagMessageError
from trendid_ros.bagio.layout import (
    FLOAT64_TYPE,
    IMAGE_TYPE,
    STANDARD_GRAVITY,
    TYPESTORE,
    WRENCH_TYPE,
    ImageEncoding,
    ScaleMsgType,
)
from trendid_ros.core.session import ImageArray

_Image = TYPESTORE.types[IMAGE_TYPE]
_Header = TYPESTORE.types['std_msgs/msg/Header']
_Time = TYPESTORE.types['builtin_interfaces/msg/Time']
_Float64 = TYPESTORE.types[FLOAT64_TYPE]
_Wrench = TYPESTORE.types['geometry_msgs/msg/Wrench']
_WrenchStamped = TYPESTORE.types[WRENCH_TYPE]
_Vector3 = TYPESTORE.types['geometry_msgs/msg/Vector3']


def seconds_to_ns(t_s: float) -> int:
    """Nanoseconds nearest to t_s, exactly (so ``ns_to_seconds`` gives t_s back bit for bit)."""
    if not np.isfinite(t_s) or t_s < 0:
        raise ValueError(f'time {t_s} s cannot be a ROS timestamp (finite and >= 0 required)')
    return round(Fraction(t_s) * 10**9)


def ns_to_seconds(t_ns: int) -> float:
    """t_ns / 1e9, correctly rounded."""
    return t_ns / 10**9


def _stamp(t_ns: int) -> Any:
    return _Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)


def stamp_ns(header: Any) -> int:
    """Header stamp in nanoseconds."""
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def image_msg(image_mm: ImageArray, t_ns: int, encoding: ImageEncoding, frame_id: str) -> Any:
    """A ``sensor_msgs/msg/Image`` of a (H, W) float32 mm image (NaN invalid), little endian."""
    h, w = image_mm.shape
    valid = np.isfinite(image_mm)
    if encoding == '16UC1':
        pixels = np.where(valid, np.clip(np.rint(image_mm), 1, 65535), 0).astype('<u2')
    else:
        pixels = np.where(valid, image_mm / np.float32(1000.0), np.nan).astype('<f4')
    return _Image(
        header=_Header(stamp=_stamp(t_ns), frame_id=frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * pixels.itemsize,
        data=np.frombuffer(pixels.tobytes(), dtype=np.uint8),
    )


_PIXEL_TYPES = {'16UC1': 'u2', 'mono16': 'u2', '32FC1': 'f4'}


def image_mm(msg: Any) -> ImageArray:
    """(H, W) float32 mm, NaN invalid, of a ``16UC1``/``mono16``/``32FC1`` image message."""
    code = _PIXEL_TYPES.get(msg.encoding)
    if code is None:
        raise BagMessageError(
            f'image encoding {msg.encoding!r} is not a depth encoding (16UC1, mono16, 32FC1)'
        )
    dtype = np.dtype(('>' if msg.is_bigendian else '<') + code)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * dtype.itemsize or len(data) < h * step:
        raise BagMessageError(
            f'image {w}x{h} {msg.encoding} has step {step} and {len(data)} bytes of data'
        )
    rows = data[: h * step].reshape(h, step)[:, : w * dtype.itemsize]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    if code == 'u2':
        return np.where(pixels == 0, np.nan, pixels).astype(np.float32)
    mm = pixels.astype(np.float32) * np.float32(1000.0)
    return np.where(np.isfinite(mm) & (mm > 0), mm, np.nan).astype(np.float32)


def float64_msg(value: float) -> Any:
    """A ``std_msgs/msg/Float64``."""
    return _Float64(data=float(value))


def weight_msg(weight_g: float, t_ns: int, kind: ScaleMsgType, frame_id: str) -> Any:
    """The scale's message for a weight in grams."""
    if kind == 'float64':
        return float64_msg(weight_g)
    zero = _Vector3(x=0.0, y=0.0, z=0.0)
    force = _Vector3(x=0.0, y=0.0, z=weight_g / 1000.0 * STANDARD_GRAVITY)
    return _WrenchStamped(
        header=_Header(stamp=_stamp(t_ns), frame_id=frame_id),
        wrench=_Wrench(force=force, torque=zero),
    )


def weight_g(msg: Any, kind: ScaleMsgType) -> float:
    """Grams of a scale message: Float64 grams, or 1000 * force.z / g of a WrenchStamped."""
    if kind == 'float64':
        return float(msg.data)
    return float(msg.wrench.force.z) * 1000.0 / STANDARD_GRAVITY
