"""Inputs shared by the benchmarks: unseen simulated sessions and their image messages."""

from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import Image

from trendid_ros.bench.config import BenchConfig
from trendid_ros.core.session import ImageArray, Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.nodes import ros_messages


def unseen_sessions(cfg: BenchConfig) -> list[Session]:
    """Simulated sessions of another seed than the training data (45 grasps each)."""
    return generate_dataset(
        SimConfig(seed=cfg.test_seed, sessions_per_material=cfg.test_sessions_per_material)
    )


def resized(image_mm: ImageArray, shape: tuple[int, int] | None) -> ImageArray:
    """The image at (height, width) px, nearest neighbour (keeps NaN = invalid); None: as is."""
    if shape is None or image_mm.shape == shape:
        return image_mm
    out = cv2.resize(image_mm, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return np.asarray(out, dtype=np.float32)


def image_messages(session: Session, shape: tuple[int, int] | None = None) -> list[Image]:
    """``16UC1`` image messages of a session's images (header stamps are the caller's)."""
    return [ros_messages.mm_to_image(resized(im, shape), '16UC1') for im in session.images_mm]
