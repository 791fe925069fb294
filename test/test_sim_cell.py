"""`SimCell`: the interactive cycle, reproducing sessions, errors, closed-loop targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trendid_ros.core.sim import (
    SimCell,
    SimCellError,
    SimConfig,
    SimConfigError,
    cell_from_facts,
    generate_dataset,
    session_cell,
    session_plans,
)

CFG = SimConfig()


def test_cycle() -> None:
    cell = SimCell(CFG, 'f1', 'green_onion', seed=1)
    img, t0 = cell.observe()
    assert img.shape == (64, 64) and img.dtype == np.float32
    assert cell.latent().shape == (3,)
    w = cell.grasp(30.0)
    assert w >= 0.0
    img2, t1 = cell.observe()
    assert t1 - t0 >= CFG.cycle_s
    assert not np.array_equal(img, img2, equal_nan=True)


def test_cycle_errors() -> None:
    cell = SimCell(CFG, 'f1', 'chili', seed=1)
    with pytest.raises(SimCellError):
        cell.grasp(20.0)
    cell.observe()
    with pytest.raises(ValueError, match='depth'):
        cell.grasp(-1.0)
    cell.grasp(20.0)
    with pytest.raises(SimCellError):
        cell.grasp(20.0)  # one grasp per observed image
    with pytest.raises(SimConfigError, match='f9'):
        SimCell(CFG, 'f9', 'chili', seed=1)
    with pytest.raises(SimConfigError, match='tofu'):
        SimCell(CFG, 'f1', 'tofu', seed=1)
    with pytest.raises(ValueError, match='condition'):
        SimCell(CFG, 'f1', 'chili', seed=1, condition=9)


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'n_factories': 4}, 'n_factories'),
        ({'materials': ('tofu',)}, 'tofu'),
        ({'depth_min_mm': 50.0, 'depth_max_mm': 10.0}, 'depth_min_mm'),
        ({'region_mm': 32.0}, 'does not fit'),
        ({'image_px': 4}, 'image_px'),
        ({'grasps_per_session': 0}, 'grasps_per_session'),
    ],
)
def test_config_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(SimConfigError, match=match):
        SimConfig(**kwargs)  # type: ignore[arg-type]


def test_cell_reproduces_dataset_session() -> None:
    cfg = SimConfig(seed=3, sessions_per_material=2, grasps_per_session=12)
    ds = generate_dataset(cfg)
    for i in (0, 3):
        s = ds[i]
        for cell in (session_cell(cfg, i), cell_from_facts(cfg, s.facts)):
            for j in range(len(s)):
                img, t = cell.observe()
                assert img.tobytes() == s.images_mm[j].tobytes()
                assert t == s.times_s[j]
                assert cell.latent().tobytes() == s.latent[j].tobytes()  # type: ignore[index]
                assert cell.grasp(float(s.depths_mm[j])) == s.weights_g[j]
    with pytest.raises(ValueError, match='condition'):
        cell_from_facts(cfg, {'factory': 'f1', 'material': 'chili', 'seed': '1', 'date': 'x'})


def test_environment_does_not_depend_on_actions() -> None:
    """Two policies on one seed see the same times and latent trajectory."""
    a, b = (SimCell(CFG, 'f3', 'green_onion', seed=9) for _ in range(2))
    for j in range(45):
        _, ta = a.observe()
        _, tb = b.observe()
        assert ta == tb
        np.testing.assert_array_equal(a.latent(), b.latent())
        a.grasp(10.0)
        b.grasp(50.0 if j % 2 else 25.0)


def test_grasps_deplete_and_refill_the_tray() -> None:
    cell = SimCell(CFG, 'f2', 'chili', seed=4)
    levels = []
    for _ in range(80):
        cell.observe()
        levels.append(cell.fill_level())
        cell.grasp(50.0)
    assert levels[0] == pytest.approx(1.0, abs=0.02)
    assert min(levels) < CFG.refill_level + 0.02  # material is removed ...
    assert max(np.diff(levels)) > 0.1  # ... and refilled


def _p_in_tolerance(mu: np.ndarray, sd: np.ndarray, target: float, tol: float) -> np.ndarray:
    erf = np.vectorize(math.erf)
    hi, lo = (target + tol - mu) / (sd * math.sqrt(2)), (target - tol - mu) / (sd * math.sqrt(2))
    out: np.ndarray = 0.5 * (erf(hi) - erf(lo))
    return out


def test_recommended_target_is_reachable() -> None:
    """With the physics oracle, most grasps can hit target +- tolerance in the depth range."""
    depths = np.linspace(CFG.depth_min_mm, CFG.depth_max_mm, 41)
    reachable, success = [], []
    for plan in session_plans(CFG):
        cell = plan.cell(CFG)
        for _ in range(CFG.grasps_per_session):
            cell.observe()
            mu, sd = cell.expected_weight(depths), cell.noise_std(depths)
            reachable.append(mu[0] <= CFG.target_weight_g <= mu[-1])
            best = int(np.argmax(_p_in_tolerance(mu, sd, CFG.target_weight_g, CFG.tolerance_g)))
            w = cell.grasp(float(depths[best]))
            success.append(abs(w - CFG.target_weight_g) <= CFG.tolerance_g)
    assert np.mean(reachable) >= 0.8
    assert np.mean(success) >= 0.75
