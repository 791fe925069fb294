"""Depth image of the grasp region -> network input, normalised relative to the local surface.

For an image D (mm from the camera, NaN = invalid) with valid mask v, the local surface under
the gripper is m = median of the valid D in the central patch of side surface_patch x side
(the whole image if that patch has no valid pixel), and

    x = clip((D - m) / depth_scale_mm, -5, 5) * v     relief channel (0 where invalid)
    level = (m - level_ref_mm) / level_scale_mm          distance to the surface, one number

so the insertion depth a reaches the relief x = a / depth_scale_mm. The image is
centre-cropped to a square, and [x; v] is resized to input_px x input_px (bilinear with
antialiasing). An image with no valid pixel gives x = 0, v = 0, level = 0.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as nnf

from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.errors import ModelInputError

RELIEF_CLIP = 5.0
"""Bound of the relief channel, in depth_scale_mm units."""


def as_image_batch(images_mm: npt.ArrayLike) -> torch.Tensor:
    """(B, H, W) float32 tensor of depth images (a single (H, W) image becomes B = 1)."""
    arr = np.asarray(images_mm, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise ModelInputError(f'depth images must be (B, H, W), got shape {arr.shape}')
    return torch.from_numpy(np.ascontiguousarray(arr))


def preprocess(images_mm: npt.ArrayLike, cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Network input (B, 2, S, S) and surface level (B,) of depth images (module formulas)."""
    d = as_image_batch(images_mm)
    _, h, w = d.shape
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    d = d[:, top : top + side, left : left + side]
    valid = torch.isfinite(d)
    d = torch.where(valid, d, torch.full_like(d, float('nan')))
    half = max(1, round(cfg.surface_patch * side / 2))
    c = side // 2
    centre = d[:, c - half : c + half, c - half : c + half]
    med = torch.nanmedian(centre.reshape(len(d), -1), dim=1).values
    whole = torch.nanmedian(d.reshape(len(d), -1), dim=1).values
    med = torch.where(torch.isfinite(med), med, whole)
    med = torch.where(torch.isfinite(med), med, torch.full_like(med, cfg.level_ref_mm))
    rel = ((d - med[:, None, None]) / cfg.depth_scale_mm).clamp(-RELIEF_CLIP, RELIEF_CLIP)
    rel = torch.where(valid, rel, torch.zeros_like(rel))
    x = torch.stack([rel, valid.to(rel.dtype)], dim=1)
    if side != cfg.input_px:
        x = nnf.interpolate(x, size=(cfg.input_px, cfg.input_px), mode='bilinear', antialias=True)
    level = (med - cfg.level_ref_mm) / cfg.level_scale_mm
    return x, level
