"""The simulated dataset: shape, timing, facts, determinism, textures, drift, noise."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from trendid_ros.core.session import Session
from trendid_ros.core.sim import LATENT_NAMES, SimConfig, generate_dataset, session_plans

CFG = SimConfig()


@pytest.fixture(scope='module')
def dataset() -> list[Session]:
    return generate_dataset(CFG)


def _same_bytes(a: list[Session], b: list[Session]) -> bool:
    return all(
        x.name == y.name
        and x.facts == y.facts
        and all(
            getattr(x, k).tobytes() == getattr(y, k).tobytes()
            for k in ('images_mm', 'depths_mm', 'weights_g', 'times_s', 'latent', 'expected_g')
        )
        for x, y in zip(a, b, strict=True)
    )


def test_paper_shape(dataset: list[Session]) -> None:
    assert len(dataset) == 20
    assert len({s.name for s in dataset}) == 20
    for s in dataset:
        assert len(s) == 45
        assert s.images_mm.shape == (45, 64, 64)
        assert s.images_mm.dtype == np.float32
        assert s.latent is not None and s.latent.shape == (45, len(LATENT_NAMES))
        assert s.expected_g is not None and s.expected_g.shape == (45,)
        assert s.name == f'{s.facts["factory"]}_{s.facts["material"]}_{s.facts["date"]}'
    for material in CFG.materials:
        mine = [s for s in dataset if s.facts['material'] == material]
        assert len(mine) == 10
        assert {s.facts['factory'] for s in mine} == {'f1', 'f2', 'f3'}
        dates = [s.facts['date'] for s in mine]
        assert dates == sorted(dates) and len(set(dates)) == 10


def test_times_depths_weights(dataset: list[Session]) -> None:
    gaps = np.concatenate([np.diff(s.times_s) for s in dataset])
    assert np.all(gaps >= CFG.cycle_s)
    assert 20.0 <= np.median(gaps) <= 60.0  # tens of seconds
    assert np.mean(gaps > CFG.pause_s[0]) > 0.01  # occasional longer pauses
    depths = np.concatenate([s.depths_mm for s in dataset])
    assert depths.min() >= CFG.depth_min_mm and depths.max() <= CFG.depth_max_mm
    # uniform exploration: mean within 4 standard errors of the midpoint
    se = (CFG.depth_max_mm - CFG.depth_min_mm) / np.sqrt(12 * len(depths))
    assert abs(depths.mean() - (CFG.depth_min_mm + CFG.depth_max_mm) / 2) < 4 * se
    for s in dataset:
        assert np.all(s.weights_g >= 0)
        assert np.all(np.isfinite(s.weights_g))
        # the robot moves and removes material: no two consecutive images are equal
        diff = np.nanmean(np.abs(np.diff(s.images_mm, axis=0)), axis=(1, 2))
        assert np.all(diff > 1.0)


def test_images_look_like_a_camera(dataset: list[Session]) -> None:
    images = np.stack([s.images_mm for s in dataset])
    invalid = np.isnan(images).mean()
    assert 0.002 < invalid < 0.08
    valid = images[~np.isnan(images)]
    assert np.all(np.mod(valid, CFG.depth_quantum_mm) == 0)  # 16UC1-like whole mm
    # the food surface lies between the floor (400 mm) and the camera
    assert valid.min() > 250.0 and valid.max() < CFG.camera_height_mm + 5.0


def test_weight_noise_level(dataset: list[Session]) -> None:
    w = np.concatenate([s.weights_g for s in dataset])
    e = np.concatenate([s.expected_g for s in dataset if s.expected_g is not None])
    rel = (w - e) / e
    assert 0.04 < rel.std() < 0.10  # target relative noise ~5-8 %
    z = (w - e) / (CFG.noise_floor_g + CFG.noise_rel * e)
    assert abs(z.mean()) < 0.15 and 0.9 < z.std() < 1.1


def test_determinism_per_seed() -> None:
    small = SimConfig(seed=7, sessions_per_material=2, grasps_per_session=6)
    a, b = generate_dataset(small), generate_dataset(small)
    assert _same_bytes(a, b)
    other = generate_dataset(SimConfig(seed=8, sessions_per_material=2, grasps_per_session=6))
    for x, y in zip(a, other, strict=True):
        assert x.weights_g.tobytes() != y.weights_g.tobytes()
        assert x.images_mm.tobytes() != y.images_mm.tobytes()


def test_options_change_sizes() -> None:
    cfg = SimConfig(
        materials=('chili',),
        n_factories=2,
        sessions_per_material=3,
        grasps_per_session=5,
        image_px=32,
    )
    ds = generate_dataset(cfg)
    assert len(ds) == 3
    assert {s.facts['factory'] for s in ds} <= {'f1', 'f2'}
    for s in ds:
        assert s.images_mm.shape == (5, 32, 32)
        assert np.all(s.weights_g >= 0)


def _laplacian(image: np.ndarray) -> float:
    x = image.astype(np.float64)
    lap = 4 * x[1:-1, 1:-1] - x[:-2, 1:-1] - x[2:, 1:-1] - x[1:-1, :-2] - x[1:-1, 2:]
    return float(np.nanmean(np.abs(lap)))


def test_material_textures_differ(dataset: list[Session]) -> None:
    """Onion rings hold more fine detail than chili discs: mean |Laplacian| of the image."""
    stat = {
        m: np.array(
            [_laplacian(i) for s in dataset if s.facts['material'] == m for i in s.images_mm]
        )
        for m in CFG.materials
    }
    onion, chili = stat['green_onion'], stat['chili']
    assert np.median(onion) > 1.4 * np.median(chili)
    threshold = np.sqrt(np.median(onion) * np.median(chili))
    accuracy = (np.mean(onion > threshold) + np.mean(chili <= threshold)) / 2
    assert accuracy >= 0.95


def test_conditions_recur() -> None:
    """Every condition recurs on several dates; across seeds, conditions meet several factories."""
    cross_factory: list[bool] = []
    for seed in range(5):
        cfg = SimConfig(seed=seed)
        seen: dict[tuple[str, int], list[tuple[str, str]]] = defaultdict(list)
        for p in session_plans(cfg):
            seen[p.material, p.condition].append((p.date, p.factory))
        assert len(seen) == 8  # 2 materials x 4 conditions, all used
        for uses in seen.values():
            assert len({d for d, _ in uses}) >= 2
        cross_factory.extend(len({f for _, f in uses}) >= 2 for uses in seen.values())
    assert np.mean(cross_factory) >= 0.6


def test_start_states_cluster_by_condition(dataset: list[Session]) -> None:
    """Sessions of one condition start closer to each other than to other conditions."""
    scale = np.array([0.1, 0.1, 2.0])
    for material in CFG.materials:
        mine = [s for s in dataset if s.facts['material'] == material]
        x = np.stack([s.latent[0] / scale for s in mine if s.latent is not None])
        c = np.array([int(s.facts['condition']) for s in mine])
        dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
        same = dist[(c[:, None] == c[None]) & ~np.eye(len(c), dtype=bool)]
        other = dist[c[:, None] != c[None]]
        assert same.mean() < 0.5 * other.mean()


def test_latent_drift_smooth_not_constant_velocity(dataset: list[Session]) -> None:
    drying, wiggly = [], []
    for s in dataset:
        assert s.latent is not None
        t = (s.times_s - s.times_s[0]) / 3600.0
        m = s.latent[:, 0]
        drying.append(m[-1] - m[0])
        # deviation from the best straight line, relative to the total change
        fit = np.polyval(np.polyfit(t, m, 1), t)
        wiggly.append(np.std(m - fit) / max(np.ptp(m), 1e-9))
        # smooth: per-grasp steps are small next to the physical range of moisture
        assert np.max(np.abs(np.diff(m))) < 0.05
    assert np.mean(np.array(drying) < 0) >= 0.8  # mostly drying
    assert np.median(wiggly) > 0.02  # not a constant velocity
