"""What G sees of an image: the raw feature vector by `ModelConfig.inputs` (config docstring).

    raw = [F(x); level; V(a_k) / s_V; V_cut(a_k) / s_V]     (parts by ``inputs``)

with a_k the head's K knot depths (`knot_depths`), V and V_cut the footprint volumes of the
native-resolution image under the cell calibration (`trendid_ros.core.volume`), s_V =
``volume_scale_mm3``. The model normalises raw with the training images' mean and std
(`GraspModel.features`); the std of a volume entry is floored at `VOLUME_STD_FLOOR` so that a
knot whose V_cut was always 0 in training does not turn a small cut into a huge input.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.session import FloatArray
from trendid_ros.core.volume import VolumeInputError, footprint_volumes

VOLUME_STD_FLOOR = 0.05
"""Smallest std of a volume feature in the normalisation, volume units (5% of s_V)."""


def knot_depths(cfg: ModelConfig) -> FloatArray:
    """(K,) knot depths a_k of G, mm: K points evenly over [depth_min_mm, depth_max_mm]."""
    out: FloatArray = np.linspace(cfg.depth_min_mm, cfg.depth_max_mm, cfg.knots)
    return out


def raw_volumes(
    images_mm: npt.ArrayLike, calibration: CellCalibration, cfg: ModelConfig
) -> FloatArray:
    """(B, 2K) [V(a_k); V_cut(a_k)] mm^3 of (B, H, W) depth images at the knots.

    ModelInputError with the reason for a calibration that does not fit the image region and
    for an image the volume cannot be computed from (naming its index in a batch).
    """
    images = np.asarray(images_mm, dtype=np.float32)
    if images.ndim == 2:
        images = images[None]
    if images.ndim != 3:
        raise ModelInputError(f'depth images must be (B, H, W), got shape {images.shape}')
    try:
        calibration.check_region(images.shape[1], images.shape[2])
    except CalibrationError as err:
        raise ModelInputError(f'cell calibration does not fit the image: {err}') from err
    depths = knot_depths(cfg)
    out = np.empty((len(images), 2 * cfg.knots))
    for i, image in enumerate(images):
        try:
            v = footprint_volumes(image, calibration, depths)
        except VolumeInputError as err:
            where = f'image {i}: ' if len(images) > 1 else ''
            raise ModelInputError(f'{where}no footprint volume: {err}') from err
        out[i, : cfg.knots] = v.volume_mm3
        out[i, cfg.knots :] = v.floor_cut_mm3
    return out


def volume_features(
    images_mm: npt.ArrayLike, calibration: CellCalibration, cfg: ModelConfig
) -> torch.Tensor:
    """(B, 2K) float32 volume features [V; V_cut] / s_V (`raw_volumes`)."""
    return torch.from_numpy(
        raw_volumes(images_mm, calibration, cfg) / cfg.volume_scale_mm3
    ).float()


def volume_scale(volumes_mm3: FloatArray, knots: int) -> float:
    """s_V from (T, 2K) training volumes: the mean V at the deepest knot (1 mm^3 at least)."""
    return max(float(np.mean(volumes_mm3[:, knots - 1])), 1.0) if len(volumes_mm3) else 1.0


def assemble(
    cfg: ModelConfig,
    cnn: torch.Tensor | None,
    level: torch.Tensor,
    volumes: torch.Tensor | None,
) -> torch.Tensor:
    """(B, Df) raw feature vectors from the parts ``inputs`` uses (others are ignored)."""
    if (cfg.uses_cnn and cnn is None) or (cfg.uses_volume and volumes is None):
        raise ModelInputError(f'a model with inputs {cfg.inputs!r} needs the parts it uses')
    parts = [cnn] if cfg.uses_cnn and cnn is not None else []
    parts.append(level[:, None])
    if cfg.uses_volume and volumes is not None:
        parts.append(volumes)
    return torch.cat(parts, dim=1)


def feature_std_floor(cfg: ModelConfig) -> torch.Tensor:
    """(Df,) lower bounds of the feature std: 1e-4, `VOLUME_STD_FLOOR` on volume entries."""
    floor = torch.full((cfg.feature_size,), 1e-4)
    if cfg.uses_volume:
        floor[-2 * cfg.knots :] = VOLUME_STD_FLOOR
    return floor
