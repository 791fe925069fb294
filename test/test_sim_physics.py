"""Grasp physics: concept shift, geometry, monotonicity, noise, learnable structure."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trendid_ros.core.session import Session
from trendid_ros.core.sim import (
    LATENT_NAMES,
    SimCell,
    SimConfig,
    generate_dataset,
    noise_std_g,
    session_cell,
)
from trendid_ros.core.sim.config import LATENT_HIGH, LATENT_LOW

CFG = SimConfig()
DEPTHS = np.array([10.0, 20.0, 30.0, 40.0, 50.0])


@pytest.fixture(scope='module')
def dataset() -> list[Session]:
    return generate_dataset(CFG)


@pytest.mark.parametrize('material', CFG.materials)
@pytest.mark.parametrize('factory', CFG.factories)
def test_concept_shift(dataset: list[Session], material: str, factory: str) -> None:
    """One image, one depth: the sessions' latent states move E[w] by at least +-25 %."""
    cell = SimCell(CFG, factory, material, seed=123)
    cell.observe()
    mine = [s for s in dataset if s.facts['material'] == material]
    starts = np.stack([cell.expected_weight(DEPTHS, s.latent[0]) for s in mine])  # type: ignore[index]
    med = np.median(starts, axis=0)
    assert np.all(starts.max(axis=0) / med >= 1.25)
    assert np.all(starts.min(axis=0) / med <= 0.75)


def test_concept_shift_within_session(dataset: list[Session]) -> None:
    """Drift alone changes E[w] of a fixed image by a few percent or more in most sessions."""
    cell = SimCell(CFG, 'f1', 'green_onion', seed=123)
    cell.observe()
    change = []
    for s in dataset:
        if s.facts['material'] != 'green_onion' or s.latent is None:
            continue
        first, last = (cell.expected_weight([30.0], s.latent[i])[0] for i in (0, -1))
        change.append(abs(last / first - 1))
    assert np.median(change) >= 0.03


def _geometry_cv(material: str, factory: str, dataset: list[Session]) -> np.ndarray:
    """CV over the dataset's regions of E[w] at a fixed latent (the material's median)."""
    idx = [i for i, s in enumerate(dataset) if s.facts['material'] == material]
    latent = np.median(np.concatenate([dataset[i].latent for i in idx]), axis=0)
    weights = []
    for i in idx:
        env = session_cell(CFG, i)
        cell = SimCell(CFG, factory, material, env.seed, env.condition, env.date)
        for depth in dataset[i].depths_mm:
            cell.observe()
            weights.append(cell.expected_weight(DEPTHS, latent))
            cell.grasp(float(depth))
    w = np.array(weights)
    cv: np.ndarray = w.std(axis=0) / w.mean(axis=0)
    return cv


@pytest.mark.parametrize('factory', CFG.factories)
def test_geometry_matters(dataset: list[Session], factory: str) -> None:
    """Fixed latent and depth: E[w] varies across regions with CV >= 0.15."""
    for material in CFG.materials:
        assert np.all(_geometry_cv(material, factory, dataset) >= 0.15)


def test_monotone_in_depth_and_non_negative() -> None:
    depths = np.linspace(0.0, 80.0, 161)
    for factory in CFG.factories:
        for material in CFG.materials:
            cell = SimCell(CFG, factory, material, seed=11)
            for _ in range(10):
                cell.observe()
                e = cell.expected_weight(depths)
                assert np.all(np.diff(e) >= 0.0)
                assert e[0] >= 0.0
                assert cell.grasp(50.0) >= 0.0


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    u=st.tuples(*(st.floats(0.0, 1.0) for _ in LATENT_NAMES)),
    factory=st.sampled_from(CFG.factories),
    material=st.sampled_from(CFG.materials),
)
def test_monotone_for_any_latent(
    seed: int, u: tuple[float, ...], factory: str, material: str
) -> None:
    low, high = np.array(LATENT_LOW), np.array(LATENT_HIGH)
    latent = low + np.array(u) * (high - low)
    cell = SimCell(CFG, factory, material, seed=seed)
    cell.observe()
    e = cell.expected_weight(np.linspace(0.0, 100.0, 51), latent)
    assert np.all(np.isfinite(e)) and e[0] >= 0.0
    assert np.all(np.diff(e) >= 0.0)


def test_weights_never_negative_at_zero_depth() -> None:
    cell = SimCell(CFG, 'f2', 'chili', seed=5)
    weights = []
    for _ in range(200):
        cell.observe()
        weights.append(cell.grasp(0.0))
    assert min(weights) >= 0.0


def test_noise_model() -> None:
    cell = SimCell(CFG, 'f1', 'green_onion', seed=2)
    cell.observe()
    e = cell.expected_weight(DEPTHS)
    np.testing.assert_allclose(cell.noise_std(DEPTHS), 0.15 + 0.05 * e)
    np.testing.assert_allclose(noise_std_g(e, CFG), 0.15 + 0.05 * e)


def test_typical_weight_magnitudes(dataset: list[Session]) -> None:
    """Median E[w] grows several-fold over the depth range and spans the target."""
    d = np.concatenate([s.depths_mm for s in dataset])
    e = np.concatenate([s.expected_g for s in dataset if s.expected_g is not None])
    shallow, deep = np.median(e[d < 15.0]), np.median(e[d > 45.0])
    assert 2.0 < shallow < CFG.target_weight_g < deep < 20.0
    assert deep / shallow > 2.5


def test_unseen_effects_are_two_dimensional(dataset: list[Session]) -> None:
    """Within 15 grasps, E[w] = a C (1 - exp(-V / C)) with V the *f1* footprint volume fits
    every factory's and latent's weights to within the weight noise (rel. RMS < 5 %)."""
    from trendid_ros.core.sim.physics import footprint_mask, visible_volume

    ref = footprint_mask(CFG, CFG.gripper('f1'))
    resid = []
    for i in range(0, len(dataset), 3):
        cell = session_cell(CFG, i)
        v, e = [], []
        for depth in dataset[i].depths_mm[:15]:
            cell.observe()
            d = np.array([depth])
            v.append(visible_volume(cell.height_mm(), ref, d, CFG)[0])
            e.append(cell.expected_weight(d)[0])
            cell.grasp(float(depth))
        va, ea = np.array(v), np.array(e)
        best = np.inf
        for c in np.geomspace(5e3, 1e6, 60):
            f = -c * np.expm1(-va / c)
            a = (f @ ea) / (f @ f)
            best = min(best, float(np.sqrt(np.mean(((a * f - ea) / ea) ** 2))))
        resid.append(best)
    assert np.mean(resid) < 0.05
