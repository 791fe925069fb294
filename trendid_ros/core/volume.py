"""Material volume under the gripper's footprint, per candidate insertion depth.

With heights H = floor_mm - D (`calibration`), the surface reference s and the tip plane of
depth a clipped at the tray floor, p(a) = max(s - a, 0):

    V(a)     = dA * sum_{x in F} max(H(x) - p(a), 0)             material above the plane [mm^3]
    V_cut(a) = dA * |F| * max(a - s, 0)                          what the floor cuts off   [mm^3]

dA = mm_per_px^2. Invalid pixels of F take the mean contribution of the valid ones (V is
scaled by |F| / |F valid|). For K depths at once the footprint's heights are sorted and
summed from the top once: with h sorted ascending, S_j = sum_{i >= j} h_i and
j(p) = #{h <= p}, V = dA (S_j(p) - p (P - j(p))), O(P log P + K) per frame.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import FloatArray

SURFACE_BELOW_FLOOR_MM = 5.0
"""A surface reference this far below the calibrated floor means a wrong floor distance."""


class VolumeInputError(ValueError):
    """An image the volume cannot be computed from (no valid pixel, floor nearer than surface)."""


@dataclass(frozen=True)
class FootprintVolumes:
    """Volumes of one frame at K depths (module formulas)."""

    volume_mm3: FloatArray
    """(K,) V(a_k), mm^3."""
    floor_cut_mm3: FloatArray
    """(K,) V_cut(a_k), mm^3."""
    surface_mm: float
    """Surface reference s, mm above the floor."""


@functools.lru_cache(maxsize=16)
def _masks(
    rows: int, cols: int, cal: CellCalibration
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(footprint, centre patch) masks of a rows x cols region."""
    ys = (np.arange(rows) - (rows - 1) / 2.0) * cal.mm_per_px
    xs = (np.arange(cols) - (cols - 1) / 2.0) * cal.mm_per_px
    t = math.radians(cal.footprint_angle_deg)
    # image y points down: a counter-clockwise angle on screen is -t in (x, y)
    u = xs[None, :] * math.cos(t) - ys[:, None] * math.sin(t)
    v = xs[None, :] * math.sin(t) + ys[:, None] * math.cos(t)
    foot = (np.abs(u) <= cal.footprint_length_mm / 2.0) & (
        np.abs(v) <= cal.footprint_width_mm / 2.0
    )
    half = max(1, round(cal.surface_patch_mm / 2.0 / cal.mm_per_px))
    patch = np.zeros((rows, cols), dtype=bool)
    cr, cc = rows // 2, cols // 2
    patch[max(cr - half, 0) : cr + half, max(cc - half, 0) : cc + half] = True
    return foot, patch


def surface_reference(heights_mm: FloatArray, cal: CellCalibration) -> float:
    """s: mean or median of the valid heights of the centre patch (NaN if it has none)."""
    _, patch = _masks(*heights_mm.shape, cal)
    h = heights_mm[patch]
    h = h[np.isfinite(h)]
    if h.size == 0:
        return math.nan
    return float(np.median(h) if cal.surface_ref == 'median' else h.mean())


def footprint_volumes(
    image_mm: npt.ArrayLike, cal: CellCalibration, depths_mm: npt.ArrayLike
) -> FootprintVolumes:
    """V(a_k) and V_cut(a_k) of one (H, W) depth image (module formulas)."""
    d = np.asarray(image_mm, dtype=np.float64)
    if d.ndim != 2:
        raise VolumeInputError(f'a depth image must be (H, W), got shape {d.shape}')
    a = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
    heights = cal.floor_mm - d
    foot, _ = _masks(*d.shape, cal)
    h = heights[foot]
    n_foot = h.size
    h = np.sort(h[np.isfinite(h)])
    if h.size == 0:
        raise VolumeInputError('the gripper footprint has no valid depth pixel')
    s = surface_reference(heights, cal)
    if not math.isfinite(s):
        s = float(np.median(h))
    if s < -SURFACE_BELOW_FLOOR_MM:
        raise VolumeInputError(
            f'the surface is {-s:.1f} mm below the calibrated floor ({cal.floor_mm:g} mm from '
            'the camera): the floor is nearer than the surface, check floor_mm'
        )
    plane = np.maximum(s - a, 0.0)
    suffix = np.concatenate([np.cumsum(h[::-1])[::-1], [0.0]])
    j = np.searchsorted(h, plane, side='right')
    area = cal.mm_per_px**2
    scale = n_foot / h.size
    volume = np.asarray(area * scale * (suffix[j] - plane * (h.size - j)), dtype=np.float64)
    cut: FloatArray = area * n_foot * np.maximum(a - s, 0.0)
    return FootprintVolumes(volume_mm3=volume, floor_cut_mm3=cut, surface_mm=s)


def footprint_volumes_batch(
    images_mm: npt.ArrayLike, cal: CellCalibration, depths_mm: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(B, K) V and (B, K) V_cut of a (B, H, W) batch; `footprint_volumes` per image."""
    imgs = np.asarray(images_mm)
    out = [footprint_volumes(im, cal, depths_mm) for im in imgs]
    k = np.asarray(depths_mm).size
    if not out:
        return np.zeros((0, k)), np.zeros((0, k))
    return np.stack([o.volume_mm3 for o in out]), np.stack([o.floor_cut_mm3 for o in out])
