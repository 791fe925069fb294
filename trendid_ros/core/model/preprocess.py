"""Depth image of the grasp region -> network input, normalised relative to the local surface.

For an image D (mm from the camera, NaN = invalid) with valid mask v, the local surface under
the gripper is m = median of the valid D in the central patch of side surface_patch x side
(the whole image if that patch has no valid pixel), and

    x = clip((D - m) / depth_scale_mm, -5, 5) * v     relief channel (0 where invalid)
    level = (m - level_ref_mm) / level_scale_mm          distance to the surface, one number

so the insertion depth a reaches the relief x = a / depth_scale_mm. The image is
centre-cropped to a square, and [x; v] is resized to input_px x input_px (bilinear with
antialiasing; from a side >= 4 input_px as the same map's matrix products, `resize_matrix`).
An image with no valid pixel gives x = 0, v = 0, level = 0.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as nnf

from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.errors import ModelInputError

RELIEF_CLIP = 5.0
"""Bound of the relief channel, in depth_scale_mm units."""


MATMUL_FACTOR = 4
"""Images at least this many times the input size are resized by `resize_matrix` products."""


@functools.lru_cache(maxsize=8)
def resize_matrix(n: int, size: int) -> torch.Tensor:
    """(size, n) weights of the bilinear antialiased 1-D resize n -> size, torch's own.

    The 2-D resize is separable, X' = W X W^T: the same linear map as `interpolate`, as two
    matrix products (two BLAS calls instead of a filter loop: 2x faster for a 480 px side;
    sums in another order, so equal to it to float32 rounding, ~1e-6 relative).
    """
    # rows k = 0..n-1 of n images 8 px wide (torch's kernel treats a 1 px width apart)
    rows = torch.eye(n, dtype=torch.float32)[:, None, :, None].expand(n, 1, n, 8)
    out = nnf.interpolate(rows.contiguous(), size=(size, 8), mode='bilinear', antialias=True)
    return out[:, 0, :, 0].T.contiguous()


def as_image_batch(images_mm: npt.ArrayLike) -> torch.Tensor:
    """(B, H, W) float32 tensor of depth images (a single (H, W) image becomes B = 1)."""
    arr = np.asarray(images_mm, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise ModelInputError(f'depth images must be (B, H, W), got shape {arr.shape}')
    if not arr.flags.writeable:  # e.g. a memory-mapped cache entry: torch wants its own
        arr = arr.copy()
    return torch.from_numpy(np.ascontiguousarray(arr))


def preprocess(images_mm: npt.ArrayLike, cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Network input (B, 2, S, S) and surface level (B,) of depth images (module formulas)."""
    x, med = surface_input(images_mm, cfg)
    return x, surface_level(med, cfg)


def surface_level(med: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Surface level (m - level_ref_mm) / level_scale_mm, 0 where m is NaN (no valid pixel)."""
    med = torch.where(torch.isfinite(med), med, torch.full_like(med, cfg.level_ref_mm))
    return (med - cfg.level_ref_mm) / cfg.level_scale_mm


def surface_input(images_mm: npt.ArrayLike, cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Network input x (B, 2, S, S) and surface medians m (B,), NaN where no pixel is valid.

    x does not depend on ``level_ref_mm`` (an image without a valid pixel has x = 0), so x
    can be computed, and cached, before the data set's units are known (`surface_level`).

    Few passes over the pixels (a 640 x 480 frame is 60x a 64 x 64 one): the medians see NaN
    for invalid pixels in the central patch only (the whole image only where that patch has
    no valid pixel), and the relief and the mask are computed in place in the network input's
    buffer (v = 0 (D - m) + 1 is 1 where D is finite and NaN, then 0, where it is not).
    """
    d = _square(as_image_batch(images_mm))
    b, side = d.shape[0], d.shape[1]
    med = _surface_median(d, cfg)
    x = torch.empty((b, 2, side, side), dtype=torch.float32)
    rel, v = x[:, 0], x[:, 1]
    torch.sub(d, med[:, None, None], out=rel)  # finite where d is (m is NaN: no finite d)
    torch.mul(rel, 0.0, out=v).add_(1.0).nan_to_num_(nan=0.0)  # 1 where finite, else NaN -> 0
    rel.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)  # invalid pixels -> 0 (and stay 0)
    rel.div_(cfg.depth_scale_mm).clamp_(-RELIEF_CLIP, RELIEF_CLIP)
    if side >= MATMUL_FACTOR * cfg.input_px:
        w_ = resize_matrix(side, cfg.input_px)
        x = torch.matmul(w_, torch.matmul(x, w_.T))
    elif side != cfg.input_px:
        x = nnf.interpolate(x, size=(cfg.input_px, cfg.input_px), mode='bilinear', antialias=True)
    return x, med


def image_level(images_mm: npt.ArrayLike, cfg: ModelConfig) -> torch.Tensor:
    """(B,) surface level of depth images, `preprocess`'s second output without its first.

    What a model without a CNN (inputs ``volume``) needs of `preprocess`: the centre patch's
    median only (a 640 x 480 frame: 0.05 ms instead of 0.7 ms for the whole network input).
    """
    return surface_level(_surface_median(_square(as_image_batch(images_mm)), cfg), cfg)


def _square(d: torch.Tensor) -> torch.Tensor:
    """The centred square of side min(H, W) of (B, H, W) images (a view)."""
    h, w = d.shape[1], d.shape[2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    return d[:, top : top + side, left : left + side]


def _surface_median(d: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """(B,) m of (B, S, S) squares (module formulas), NaN where no pixel is valid."""
    side = d.shape[1]
    half = max(1, round(cfg.surface_patch * side / 2))
    c = side // 2
    med = _nan_median(d[:, c - half : c + half, c - half : c + half])
    empty = ~torch.isfinite(med)
    if bool(empty.any()):
        med[empty] = _nan_median(d[empty])
    return med


def _nan_median(d: torch.Tensor) -> torch.Tensor:
    """(B,) median of the finite values of each image (B, ...), NaN where there is none."""
    flat = d.reshape(len(d), -1)
    flat = torch.where(torch.isfinite(flat), flat, torch.full_like(flat, float('nan')))
    return torch.nanmedian(flat, dim=1).values
