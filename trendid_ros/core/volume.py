"""Material volume under the gripper's footprint, per candidate insertion depth.

With heights H = floor_mm - D (`calibration`), the surface reference s and the tip plane of
depth a clipped at the tray floor, p(a) = max(s - a, 0):

    V(a)     = dA * sum_{x in F} max(H(x) - p(a), 0)             material above the plane [mm^3]
    V_cut(a) = dA * |F| * max(a - s, 0)                          what the floor cuts off   [mm^3]

dA = mm_per_px^2. Invalid pixels of F take the mean contribution of the valid ones (V is
scaled by |F| / |F valid|). For K depths at once only the footprint's pixels are read (its
bounding box, cut from the frame, never the whole frame) and their depths sorted once, in
the image's own float type; with g = D - floor_mm ascending (g = -H) in float64,
m(p) = #{g < -p} = #{H > p} and

    V = dA |F| / |F valid| (-sum_{i < m(p)} g_i - p m(p)),

O(P log P + K) per frame (P = |F|); for large P the K prefix sums are summed piecewise (the
pieces between the m(p)), not as one running sum of all P values.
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


RUNNING_SUM_MAX = 4096
"""Footprints of at most this many valid pixels are summed as one running sum (faster there)."""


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


@dataclass(frozen=True)
class _Geometry:
    """Where the footprint and the centre patch lie in a rows x cols region."""

    box: tuple[slice, slice]
    """The footprint's bounding box."""
    mask: npt.NDArray[np.bool_] | None
    """The footprint within its box (None: the footprint fills it, an axis-aligned one)."""
    pixels: int
    """|F|, pixels of the footprint."""
    patch: tuple[slice, slice]
    """The centre patch."""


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
    patch = np.zeros((rows, cols), dtype=bool)
    patch[_patch_box(rows, cols, cal)] = True
    return foot, patch


def _patch_box(rows: int, cols: int, cal: CellCalibration) -> tuple[slice, slice]:
    """The centre patch of a rows x cols region as slices."""
    half = max(1, round(cal.surface_patch_mm / 2.0 / cal.mm_per_px))
    cr, cc = rows // 2, cols // 2
    return slice(max(cr - half, 0), cr + half), slice(max(cc - half, 0), cc + half)


@functools.lru_cache(maxsize=16)
def _geometry(rows: int, cols: int, cal: CellCalibration) -> _Geometry:
    """`_Geometry` of a rows x cols region (cached: the same for every frame of a cell)."""
    foot, _ = _masks(rows, cols, cal)
    r, c = np.flatnonzero(foot.any(axis=1)), np.flatnonzero(foot.any(axis=0))
    if r.size == 0:
        box = (slice(0, 0), slice(0, 0))
    else:
        box = (slice(int(r[0]), int(r[-1]) + 1), slice(int(c[0]), int(c[-1]) + 1))
    inner = foot[box]
    mask = None if bool(inner.all()) else inner
    if mask is not None:
        mask.flags.writeable = False
    return _Geometry(box, mask, int(np.count_nonzero(foot)), _patch_box(rows, cols, cal))


def _reference(heights_mm: FloatArray, cal: CellCalibration) -> float:
    """Mean or median (``cal.surface_ref``) of the finite values (NaN if there is none)."""
    h = heights_mm.reshape(-1)
    h = h[np.isfinite(h)]
    if h.size == 0:
        return math.nan
    return float(np.median(h) if cal.surface_ref == 'median' else h.mean())


def footprint_volumes(
    image_mm: npt.ArrayLike, cal: CellCalibration, depths_mm: npt.ArrayLike
) -> FootprintVolumes:
    """V(a_k) and V_cut(a_k) of one (H, W) depth image (module formulas)."""
    d = np.asarray(image_mm)
    if d.dtype not in (np.float32, np.float64):
        d = d.astype(np.float64)
    if d.ndim != 2:
        raise VolumeInputError(f'a depth image must be (H, W), got shape {d.shape}')
    a = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
    geo = _geometry(d.shape[0], d.shape[1], cal)
    box = d[geo.box]
    # ascending, NaN last; the finite ones lie between the infinities
    srt = np.sort(box, axis=None) if geo.mask is None else np.sort(box[geo.mask])
    lo = int(np.searchsorted(srt, -np.inf, side='right'))
    hi = int(np.searchsorted(srt, np.inf, side='left'))
    g = srt[lo:hi].astype(np.float64) - cal.floor_mm  # -H ascending
    if g.size == 0:
        raise VolumeInputError('the gripper footprint has no valid depth pixel')
    s = _reference(cal.floor_mm - d[geo.patch].astype(np.float64), cal)
    if not math.isfinite(s):
        s = -float(np.median(g))
    if s < -SURFACE_BELOW_FLOOR_MM:
        raise VolumeInputError(
            f'the surface is {-s:.1f} mm below the calibrated floor ({cal.floor_mm:g} mm from '
            'the camera): the floor is nearer than the surface, check floor_mm'
        )
    plane = np.maximum(s - a, 0.0)
    m = np.searchsorted(g, -plane, side='left')  # #{H > p}
    volume = cal.mm_per_px**2 * geo.pixels / g.size * (-_prefix_sums(g, m) - plane * m)
    cut: FloatArray = cal.mm_per_px**2 * geo.pixels * np.maximum(a - s, 0.0)
    return FootprintVolumes(volume_mm3=volume, floor_cut_mm3=cut, surface_mm=s)


def volume_problem(image_mm: npt.ArrayLike, cal: CellCalibration) -> str | None:
    """Why one (H, W) image has no footprint volume under ``cal`` (None: it has one).

    The rule a reader of recorded data applies to each image before training or scoring on
    it (the bag reader, the journal reader): such an image is one bad record, skipped and
    counted, not a reason to stop. The reasons are `footprint_volumes`' (no valid pixel under
    the footprint, a surface more than `SURFACE_BELOW_FLOOR_MM` below the calibrated floor).
    """
    try:
        footprint_volumes(image_mm, cal, (0.0,))
    except VolumeInputError as err:
        return f'no footprint volume: {err}'
    return None


def _prefix_sums(x: FloatArray, ends: npt.NDArray[np.intp]) -> FloatArray:
    """(K,) sum(x[:e]) for each e of ``ends``.

    A running sum up to `RUNNING_SUM_MAX` values, else numpy's (pairwise) sums of the pieces
    between the ends: the running sum of 86k values takes 0.9 ms, the 10 pieces 0.03 ms.
    """
    if len(x) <= RUNNING_SUM_MAX:
        running: FloatArray = np.concatenate([[0.0], np.cumsum(x)])[ends]
        return running
    order = np.argsort(ends, kind='stable')
    cuts = np.concatenate([[0], ends[order]])
    pieces = np.array([x[cuts[i] : cuts[i + 1]].sum() for i in range(len(order))])
    out = np.empty(len(ends))
    out[order] = np.cumsum(pieces)
    return out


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
