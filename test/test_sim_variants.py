"""Physics variants: cells the calibration does not describe exactly, and an unchanged default.

Each variant's expected weight is recomputed here from the cell's true heightmap by the
formula of the `physics` docstring (an independent implementation, rtol 1e-12); the volume
the calibration gives (`core.volume`, which assumes the base cell) is close to the base
cell's captured volume and off for every variant; the default dataset is the one the shipped
bags hold, and ``base`` is the default bit for bit.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.bagio.reader import read_session
from trendid_ros.cli import evaluate, simulate
from trendid_ros.core.sim import (
    MATERIALS,
    PHYSICS_VARIANTS,
    SimCell,
    SimConfig,
    SimConfigError,
    generate_dataset,
)
from trendid_ros.core.sim.physics import (
    COMPACTION_EXPONENT,
    COMPACTION_REF_MM3,
    grasp_law,
)
from trendid_ros.core.volume import footprint_volumes

BAGS = Path(__file__).resolve().parents[1] / 'bags'
DEPTHS = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
FIELDS = ('images_mm', 'depths_mm', 'weights_g', 'times_s', 'latent', 'expected_g')


def _by_hand(cell: SimCell, variant: str) -> np.ndarray:
    """E[w] (K,) of the last observed region by the physics docstring's formulas."""
    cfg = cell.cfg
    h = cell.height_mm()
    g = cfg.gripper(cell.factory)
    n = cfg.image_px
    ax = (np.arange(n) - (n - 1) / 2.0) * cfg.mm_per_px
    x, y = ax[None, :], ax[:, None]
    if variant == 'round_jaws':
        foot = (2.0 * x / g.length_mm) ** 2 + (2.0 * y / g.width_mm) ** 2 <= 1.0
    else:
        foot = (np.abs(x) <= g.length_mm / 2.0) & (np.abs(y) <= g.width_mm / 2.0)
    half = max(1, round(cfg.surface_ref_mm / cfg.mm_per_px))
    patch = h[n // 2 - half : n // 2 + half, n // 2 - half : n // 2 + half]
    s = patch.max() if variant == 'surface_max' else patch.mean()
    v = np.array(
        [np.maximum(h[foot] - max(s - a, 0.0), 0.0).sum() * cfg.mm_per_px**2 for a in DEPTHS]
    )
    if variant == 'compaction':
        v = COMPACTION_REF_MM3 * (v / COMPACTION_REF_MM3) ** COMPACTION_EXPONENT
    law = grasp_law(cell.latent(), MATERIALS[cell.material], g)
    return np.asarray(law.expected_g(v))


@pytest.mark.parametrize('variant', PHYSICS_VARIANTS)
def test_each_variant_follows_its_formula(variant: str) -> None:
    cfg = replace(SimConfig(), physics_variant=variant)
    for factory, material, seed in (('f1', 'green_onion', 3), ('f3', 'chili', 4)):
        cell = SimCell(cfg, factory, material, seed)
        for _ in range(4):
            cell.observe()
            np.testing.assert_allclose(
                cell.expected_weight(DEPTHS), _by_hand(cell, variant), rtol=1e-12, atol=1e-12
            )
            cell.grasp(30.0)


def test_the_calibrated_volume_fits_the_base_cell_only() -> None:
    """Ratio of the captured volume (law inverted) to the calibration's V at 10..50 mm: 1
    (mean error < 2%) for base; for each variant off by more than 5% on average, or (the
    compaction law) by 15% from shallow to deep."""
    ratios = {}
    for variant in PHYSICS_VARIANTS:
        cfg = replace(SimConfig(), physics_variant=variant)
        cal = cfg.calibration('f2')
        cell = SimCell(cfg, 'f2', 'green_onion', 11)
        rows = []
        for _ in range(12):
            image, _ = cell.observe()
            law = grasp_law(cell.latent(), MATERIALS['green_onion'], cfg.gripper('f2'))
            c = law.capacity_mm3
            captured = -c * np.log1p(
                -cell.expected_weight(DEPTHS) / (law.density_g_mm3 * law.efficiency * c)
            )
            rows.append(captured / footprint_volumes(image, cal, DEPTHS).volume_mm3)
            cell.grasp(30.0)
        ratios[variant] = np.array(rows)
    assert np.abs(ratios['base'] - 1.0).mean() < 0.02
    assert ratios['round_jaws'].mean() < 0.9  # the ellipse holds pi / 4 of the rectangle
    assert ratios['surface_max'].mean() < 0.95  # a higher tip plane
    shallow, deep = ratios['compaction'][:, 0].mean(), ratios['compaction'][:, -1].mean()
    assert deep < 0.85 * shallow  # sub-linear in V (V_c ~ the volume at 10 mm)


def test_the_default_dataset_is_unchanged() -> None:
    """``base`` is the default bit for bit, and it is what the shipped bags hold (compared
    decoded, to the CPU's rounding, as test_bag_simulate does)."""
    cfg = SimConfig(sessions_per_material=2)
    default = generate_dataset(cfg)
    base = generate_dataset(replace(cfg, physics_variant='base'))
    for a, b in zip(default, base, strict=True):
        assert a.facts == b.facts and 'physics_variant' not in a.facts
        for field in FIELDS:
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    shipped = {p.name: read_session(p).session for p in BAGS.iterdir() if p.is_dir()}
    assert sorted(shipped) == sorted(s.name for s in default)
    for s in default:
        want = shipped[s.name]
        invalid = np.isnan(want.images_mm)
        np.testing.assert_array_equal(np.isnan(s.images_mm), invalid)
        off = np.abs(s.images_mm - want.images_mm)[~invalid]
        assert off.max() <= 1 and np.count_nonzero(off) <= 1e-4 * off.size
        for field in FIELDS[1:]:
            np.testing.assert_allclose(getattr(s, field), getattr(want, field), rtol=1e-12)


def test_a_variant_changes_the_weights_and_says_so() -> None:
    small = SimConfig(sessions_per_material=1, grasps_per_session=6)
    base = generate_dataset(small)
    for variant in PHYSICS_VARIANTS[1:]:
        other = generate_dataset(replace(small, physics_variant=variant))
        for a, b in zip(base, other, strict=True):
            assert b.facts['physics_variant'] == variant
            assert a.images_mm[0].tobytes() == b.images_mm[0].tobytes()  # the same tray
            assert not np.allclose(a.weights_g, b.weights_g)
    with pytest.raises(SimConfigError, match="unknown physics variant 'square'"):
        SimConfig(physics_variant='square')


def test_evaluate_and_simulate_take_the_variant(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    evaluate.configure(parser)
    args = parser.parse_args(['--out', 'r.json', '--physics-variant', 'round_jaws'])
    assert evaluate.config_from(args).sim.physics_variant == 'round_jaws'
    args = parser.parse_args(['--out', 'r.json', '--quick', '--physics-variant', 'compaction'])
    assert evaluate.config_from(args).sim.physics_variant == 'compaction'
    assert evaluate.config_from(parser.parse_args(['--out', 'r.json'])).sim == SimConfig()
    with pytest.raises(SystemExit):
        parser.parse_args(['--out', 'r.json', '--physics-variant', 'square'])
    parser = argparse.ArgumentParser()
    simulate.configure(parser)
    out = tmp_path / 'bags'
    argv = ['--out', str(out), '--sessions', '1', '--grasps', '3', '--materials', 'chili']
    assert simulate.run(parser.parse_args([*argv, '--physics-variant', 'surface_max'])) == 0
    (bag,) = out.iterdir()
    assert read_session(bag).session.facts['physics_variant'] == 'surface_max'
