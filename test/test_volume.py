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
