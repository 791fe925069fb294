"""Inputs shared by the benchmarks: unseen simulated sessions and their image messages."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
from sensor_msgs.msg import Image

from trendid_ros.bench.config import BenchConfig
from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import ImageArray, Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.nodes import ros_messages


def unseen_sessions(cfg: BenchConfig) -> list[Session]:
    """Simulated sessions of another seed than the training data (45 grasps each)."""
    return generate_dataset(
        SimConfig(seed=cfg.test_seed, sessions_per_material=cfg.test_sessions_per_material)
    )


def upscale_factor(image_shape: tuple[int, int], shape: tuple[int, int] | None) -> float:
    """The factor f of `resized`: the largest scale at which the image fits the frame."""
    if shape is None:
        return 1.0
    return min(shape[0] / image_shape[0], shape[1] / image_shape[1])


def resized(image_mm: ImageArray, shape: tuple[int, int] | None) -> ImageArray:
    """The image in a (height, width) frame, centred (None: as is).

    Scaled by f (`upscale_factor`; nearest neighbour, which keeps NaN = invalid) and
    edge-padded to the frame: the same tray region at mm_per_px / f, as a finer camera sees
    it (64 x 64 at 1 mm/px -> 480 x 480 at 0.133 mm/px inside 640 x 480): the model's centre
    crop, its surface patch and the footprint see the same scene at f^2 times the pixels.
    """
    if shape is None or image_mm.shape == shape:
        return image_mm
    f = upscale_factor(image_mm.shape, shape)
    h, w = round(image_mm.shape[0] * f), round(image_mm.shape[1] * f)
    out = cv2.resize(image_mm, (w, h), interpolation=cv2.INTER_NEAREST)
    top, left = (shape[0] - h) // 2, (shape[1] - w) // 2
    pad = ((top, shape[0] - h - top), (left, shape[1] - w - left))
    return np.ascontiguousarray(np.pad(out, pad, mode='edge'), dtype=np.float32)


def scaled_calibration(cal: CellCalibration, f: float) -> CellCalibration:
    """The calibration of images `resized` by f: the same cell at mm_per_px / f."""
    return replace(cal, mm_per_px=cal.mm_per_px / f)


def image_messages(session: Session, shape: tuple[int, int] | None = None) -> list[Image]:
    """``16UC1`` image messages of a session's images (header stamps are the caller's)."""
    return [ros_messages.mm_to_image(resized(im, shape), '16UC1') for im in session.images_mm]
