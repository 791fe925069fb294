"""The node's input messages as checked values; what it refuses raises InputRejectedError.

The error's ``reason`` is the diagnostics key the node counts the refusal under, its ``detail``
is logged (throttled). Images (:func:`image_of`): readable (:func:`ros_messages.image_to_mm`),
inside the region of interest (``image_roi_outside``), the region at the model's trained scale
(``image_roi_scale``, :func:`trendid_ros.core.roi.scale_problem`), at least
``min_valid_fraction`` valid pixels (``image_invalid``), stamps not going backwards
(``image_time_backwards``). Executed depths within the model's trained range +- the margin the
depth parameters get (``executed_depth_out_of_range``; a non-finite one is left to the pairer).
Weights finite (``weight_not_finite``), non-negative (``weight_negative``), at most
``max_weight_g`` (``weight_absurd``). A region from ``depth/roi`` at the model's scale
(``roi_scale_mismatch``). The scale is the one the cell states (``camera_info``, else
``roi_mm_per_px``; `cell_calibration.stated_mm_per_px`). A lot start's ids of at most
``MAX_ID`` characters (``lot_start_malformed``).
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Image, RegionOfInterest
from std_msgs.msg import Float64
from trendid_interfaces.msg import LotStart

from trendid_ros.core.roi import Roi, RoiError, crop, scale_problem
from trendid_ros.core.session import ImageArray
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.fleet_link import MAX_ID
from trendid_ros.nodes.params import RANGE_MARGIN, NodeParams
from trendid_ros.nodes.ros_messages import InputRejectedError


def image_of(
    msg: Image,
    roi: Roi,
    p: NodeParams,
    model_region_mm: float,
    last_stamp_s: float,
    mm_per_px: float,
) -> tuple[ImageArray, float]:
    """The region ``roi`` of a depth image, mm, and its stamp, s (after ``last_stamp_s``).

    ``mm_per_px``: the scale the cell states (0: none, the region's scale is not checked).
    """
    try:
        image = crop(ros_messages.image_to_mm(msg), roi)
    except RoiError as e:
        raise InputRejectedError('image_roi_outside', str(e)) from e
    why = scale_problem(min(image.shape), mm_per_px, model_region_mm, p.roi_scale_tolerance)
    if why is not None:
        raise InputRejectedError('image_roi_scale', f'region {roi.text()}: {why}')
    valid = np.count_nonzero(np.isfinite(image)) / image.size  # 4x bool .mean()
    if valid < max(p.min_valid_fraction, 1e-12):
        raise InputRejectedError(
            'image_invalid',
            f'{valid:.1%} valid pixels (min_valid_fraction {p.min_valid_fraction:g})',
        )
    stamp = ros_messages.stamp_to_s(msg.header.stamp)
    if stamp < last_stamp_s:
        raise InputRejectedError(
            'image_time_backwards',
            f'stamp {stamp:.6f} s is before the last one {last_stamp_s:.6f} s',
        )
    return image, stamp


def executed_depth_of(msg: Float64, model_range_mm: tuple[float, float]) -> float:
    """An executed depth, mm, within the model's trained range and its margin."""
    depth = float(msg.data)
    lo, hi = model_range_mm
    margin = RANGE_MARGIN * (hi - lo)  # the margin the depth parameters get
    if math.isfinite(depth) and not lo - margin <= depth <= hi + margin:
        raise InputRejectedError(
            'executed_depth_out_of_range',
            f'{depth} mm outside the model trained range [{lo:g}, {hi:g}] +- {margin:.3g} mm',
        )
    return depth


def weight_of(msg: Float64 | WrenchStamped, max_weight_g: float, stream: bool = False) -> float:
    """A weight, g (a ``WrenchStamped``'s force converted), in 0..max_weight_g.

    ``stream``: a load cell's reading, which may sit below 0 (a tared scale drifts) or carry
    the bin's content: only a non-finite value is refused here (the settle rule judges it).
    """
    grams = ros_messages.wrench_to_g(msg) if isinstance(msg, WrenchStamped) else float(msg.data)
    reason = None
    if not math.isfinite(grams):
        reason = 'weight_not_finite'
    elif stream:
        return grams
    elif grams < 0:
        reason = 'weight_negative'
    elif grams > max_weight_g:
        reason = 'weight_absurd'
    if reason is not None:
        raise InputRejectedError(reason, f'{grams} g (valid: 0..max_weight_g {max_weight_g:g})')
    return grams


def scale_reading(
    msg: Float64 | WrenchStamped, max_weight_g: float, scale_mode: str
) -> tuple[float, float | None]:
    """(grams, own stamp s or None) of a scale message (`weight_of`; stamp: stream only).

    A stream sample's own time is a WrenchStamped's header stamp (None: a Float64, or an
    unset stamp: the sample is timed by its arrival).
    """
    stream = scale_mode == 'stream'
    grams = weight_of(msg, max_weight_g, stream)
    if not stream or not isinstance(msg, WrenchStamped):
        return grams, None
    t = ros_messages.stamp_to_s(msg.header.stamp)
    return grams, t if t > 0 else None


def roi_of(
    msg: RegionOfInterest, kept: Roi, p: NodeParams, model_region_mm: float, mm_per_px: float
) -> Roi:
    """A region from ``depth/roi``, at the model's scale when sized (else ``kept`` stays).

    ``mm_per_px``: the scale the cell states (0: none, not checked).
    """
    roi = Roi(int(msg.x_offset), int(msg.y_offset), int(msg.width), int(msg.height))
    if not (roi.width and roi.height):
        return roi
    why = scale_problem(
        min(roi.width, roi.height), mm_per_px, model_region_mm, p.roi_scale_tolerance
    )
    if why is not None:
        raise InputRejectedError(
            'roi_scale_mismatch', f'region {roi.text()}: {why}; kept {kept.text()}'
        )
    return roi


def check_lot_start(msg: LotStart) -> None:
    """A lot start whose material and batch ids have at most ``MAX_ID`` characters."""
    for name in ('material', 'batch'):
        if len(getattr(msg, name)) > MAX_ID:
            raise InputRejectedError(
                'lot_start_malformed', f'{name} longer than {MAX_ID} characters'
            )
