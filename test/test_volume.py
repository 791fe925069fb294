"""Footprint volume from a depth image: against the simulator's true V(a), and synthetic truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.core.sim.physics import footprint_mask, visible_volume
from trendid_ros.core.volume import VolumeInputError, footprint_volumes, footprint_volumes_batch

DEPTHS = np.linspace(10.0, 50.0, 9)


@pytest.mark.parametrize('factory', ['f1', 'f2', 'f3'])
def test_matches_the_simulator_true_volume(factory: str) -> None:
    # The image holds the volume: from the noisy, quantised camera image and the factory's
    # calibration, V matches the true V of the true heightmap to 1.5% of its mean (measured
    # 0.5-0.6%: the camera rounds to 1 mm and drops 0.4% of pixels).
    cfg = SimConfig()
    cell = SimCell(cfg, factory, 'green_onion', seed=3)
    cal = cfg.calibration(factory)
    mask = footprint_mask(cfg, cfg.gripper(factory))
    errs, means = [], []
    for _ in range(30):
        image, _t = cell.observe()
        truth = visible_volume(cell.height_mm(), mask, DEPTHS, cfg)
        got = footprint_volumes(image, cal, DEPTHS).volume_mm3
        errs.append(np.abs(got - truth))
        means.append(truth)
        cell.grasp(30.0)
    assert float(np.mean(errs)) <= 0.015 * float(np.mean(means))


def test_flat_layer_exact() -> None:
    # A flat layer 20 mm thick, footprint 10 x 6 mm at 1 mm/px: V = 60 * min(a, 20) mm^3,
    # V_cut = 60 * max(a - 20, 0).
    cal = CellCalibration(
        mm_per_px=1.0, floor_mm=300.0, footprint_length_mm=10.0, footprint_width_mm=6.0
    )
    image = np.full((32, 32), 280.0, dtype=np.float32)
    out = footprint_volumes(image, cal, DEPTHS)
    area = 10 * 6
    np.testing.assert_allclose(out.volume_mm3, area * np.minimum(DEPTHS, 20.0), rtol=1e-12)
    np.testing.assert_allclose(out.floor_cut_mm3, area * np.maximum(DEPTHS - 20.0, 0.0))
    assert out.surface_mm == pytest.approx(20.0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    angle=st.floats(-90.0, 90.0),
    ref=st.sampled_from(['mean', 'median']),
)
def test_sorted_sums_equal_the_direct_sum(seed: int, angle: float, ref: str) -> None:
    rng = np.random.default_rng(seed)
    cal = CellCalibration(
        mm_per_px=0.8,
        floor_mm=350.0,
        footprint_length_mm=20.0,
        footprint_width_mm=9.0,
        footprint_angle_deg=angle,
        surface_ref=ref,
    )
    image = (350.0 - rng.uniform(0.0, 60.0, (40, 48))).astype(np.float32)
    out = footprint_volumes(image, cal, DEPTHS)
    # direct formula with an explicit rotated-rectangle test per pixel
    ys = (np.arange(40) - 19.5) * 0.8
    xs = (np.arange(48) - 23.5) * 0.8
    t = math.radians(angle)
    u = xs[None, :] * math.cos(t) - ys[:, None] * math.sin(t)
    v = xs[None, :] * math.sin(t) + ys[:, None] * math.cos(t)
    foot = (np.abs(u) <= 10.0) & (np.abs(v) <= 4.5)
    h = 350.0 - image.astype(np.float64)
    plane = np.maximum(out.surface_mm - DEPTHS, 0.0)
    direct = np.maximum(h[foot][None, :] - plane[:, None], 0.0).sum(axis=1) * 0.64
    np.testing.assert_allclose(out.volume_mm3, direct, rtol=1e-9, atol=1e-6)
    assert np.all(np.diff(out.volume_mm3) >= -1e-9)


def test_invalid_pixels_take_the_mean_contribution() -> None:
    cal = CellCalibration(floor_mm=300.0, footprint_length_mm=10.0, footprint_width_mm=10.0)
    image = np.full((20, 20), 270.0, dtype=np.float32)
    image[10, 10] = np.nan
    out = footprint_volumes(image, cal, [10.0])
    assert out.volume_mm3[0] == pytest.approx(100 * 10.0)


def test_refusals_name_the_problem() -> None:
    cal = CellCalibration(floor_mm=300.0)
    with pytest.raises(VolumeInputError, match='no valid depth pixel'):
        footprint_volumes(np.full((64, 64), np.nan), cal, DEPTHS)
    with pytest.raises(VolumeInputError, match='floor is nearer than the surface'):
        footprint_volumes(np.full((64, 64), 320.0), cal, DEPTHS)
    with pytest.raises(CalibrationError, match='footprint_width_mm'):
        CellCalibration(footprint_width_mm=0.0)
    with pytest.raises(CalibrationError, match='larger than the region'):
        CellCalibration(footprint_length_mm=80.0).check_region(64, 64)
    with pytest.raises(CalibrationError, match='unknown calibration field'):
        CellCalibration.from_dict({'mm_per_px': 1.0, 'focal': 3.0})


def test_batch_equals_single() -> None:
    cfg = SimConfig()
    cell = SimCell(cfg, 'f2', 'chili', seed=5)
    images = np.stack([cell.observe()[0] for _ in range(4)])
    cal = cfg.calibration('f2')
    v, cut = footprint_volumes_batch(images, cal, DEPTHS)
    assert v.shape == cut.shape == (4, 9)
    np.testing.assert_array_equal(v[2], footprint_volumes(images[2], cal, DEPTHS).volume_mm3)


def _full_frame_formula(
    image: np.ndarray, cal: CellCalibration, depths: np.ndarray
) -> tuple[np.ndarray, float, int] | None:
    """V(a_k), s and |F| by the module formulas over the whole frame in float64 (the code
    before it cut the footprint's box out and sorted only there); None: it has no volume."""
    rows, cols = image.shape
    ys = (np.arange(rows) - (rows - 1) / 2.0) * cal.mm_per_px
    xs = (np.arange(cols) - (cols - 1) / 2.0) * cal.mm_per_px
    t = math.radians(cal.footprint_angle_deg)
    u = xs[None, :] * math.cos(t) - ys[:, None] * math.sin(t)
    v = xs[None, :] * math.sin(t) + ys[:, None] * math.cos(t)
    foot = (np.abs(u) <= cal.footprint_length_mm / 2) & (np.abs(v) <= cal.footprint_width_mm / 2)
    half = max(1, round(cal.surface_patch_mm / 2.0 / cal.mm_per_px))
    patch = np.zeros_like(foot)
    r, c = rows // 2, cols // 2
    patch[max(r - half, 0) : r + half, max(c - half, 0) : c + half] = True
    heights = cal.floor_mm - image.astype(np.float64)
    h = heights[foot]
    valid = h[np.isfinite(h)]
    p = heights[patch]
    p = p[np.isfinite(p)]
    if valid.size == 0:
        return None
    if p.size:
        s = float(np.median(p) if cal.surface_ref == 'median' else p.mean())
    else:
        s = float(np.median(valid))
    if s < -5.0:
        return None
    plane = np.maximum(s - depths, 0.0)
    above = np.maximum(valid[None, :] - plane[:, None], 0.0).sum(axis=1)
    return cal.mm_per_px**2 * h.size / valid.size * above, s, h.size


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(6, 90),
    cols=st.integers(6, 90),
    mm_per_px=st.floats(0.05, 2.0),
    size=st.tuples(st.floats(0.1, 1.0), st.floats(0.1, 1.0), st.floats(0.05, 1.0)),
    angle=st.floats(-180.0, 180.0),
    ref=st.sampled_from(['mean', 'median']),
    invalid=st.sampled_from([0.0, 0.01, 0.3, 0.9, 1.0]),
    dtype=st.sampled_from([np.float32, np.float64]),
    quantum=st.sampled_from([0.0, 1.0]),
)
def test_equals_the_full_frame_formula(
    seed: int,
    rows: int,
    cols: int,
    mm_per_px: float,
    size: tuple[float, float, float],
    angle: float,
    ref: str,
    invalid: float,
    dtype: type,
    quantum: float,
) -> None:
    # Random frames (NaN and +-inf pixels, NaN centre patches, quantised or not), calibrations
    # (scale, rotated footprints, patch, reference) and unsorted depths: the cut-out, sorted
    # path equals the whole-frame float64 formula to 1e-9 of max(|V|, dA |F| mm), and refuses
    # exactly the frames that formula has no volume for.
    rng = np.random.default_rng(seed)
    side = min(rows, cols) * mm_per_px
    cal = CellCalibration(
        mm_per_px=mm_per_px,
        floor_mm=float(rng.uniform(100.0, 900.0)),
        footprint_length_mm=size[0] * side,
        footprint_width_mm=size[1] * side,
        footprint_angle_deg=angle,
        surface_patch_mm=size[2] * side,
        surface_ref=ref,
    )
    relief = rng.uniform(-10.0, 80.0, (rows, cols))
    if quantum:
        relief = np.round(relief)
    image = (cal.floor_mm - relief).astype(dtype)
    bad = rng.random((rows, cols)) < invalid
    image[bad] = rng.choice([np.nan, np.nan, np.inf, -np.inf], size=int(bad.sum()))
    if rng.random() < 0.2:  # an invalid centre patch: s falls back to the footprint's median
        image[rows // 2 - 1 : rows // 2 + 1, cols // 2 - 1 : cols // 2 + 1] = np.nan
    depths = rng.uniform(-5.0, 90.0, 9)
    want = _full_frame_formula(image, cal, depths)
    if want is None:
        with pytest.raises(VolumeInputError):
            footprint_volumes(image, cal, depths)
        return
    out = footprint_volumes(image, cal, depths)
    v, s, n_foot = want
    assert out.surface_mm == pytest.approx(s, rel=1e-12, abs=1e-9)
    scale = np.maximum(np.abs(v), cal.mm_per_px**2 * n_foot)  # dA |F| x 1 mm
    np.testing.assert_array_less(np.abs(out.volume_mm3 - v), 1e-9 * scale + 1e-300)
