"""The plant's volume x density competitor against simulator ground truth.

A simulated cell whose latent state stands still (no drift, no wiggle) has one true density
per volume response: with capacity C_f -> inf the grasp law is E[w] = rho eta V exactly
linear, so the filter must find rho eta; with a small C_f and (m, d) = (0, d0) it is
rho eta C_f (1 - exp(-V / C_f)), so the prior fit must find C = C_f.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from trendid_ros.core.metrics import Scores
from trendid_ros.core.session import Session
from trendid_ros.core.sim import MATERIALS, Condition, GripperSpec, SimCell, SimConfig
from trendid_ros.core.sim.physics import grasp_law
from trendid_ros.evaluation.prequential import Unlabelled, run_prequential
from trendid_ros.evaluation.volume_density import (
    DensityConfig,
    DensityPrior,
    VolumeDensityAdapter,
    VolumeDensityError,
    fit_density_prior,
)

STILL = replace(
    SimConfig(),
    start_jitter=(0.0, 0.0, 0.0),
    wiggle_rel=0.0,
    wiggle_floor_per_h=(0.0, 0.0, 0.0),
)
"""No latent drift: one density per environment."""
ONION = MATERIALS['green_onion']
"""The material of every test cell."""


def _session(cfg: SimConfig, seed: int, latent: tuple[float, float, float], n: int) -> Session:
    """n grasps at uniform depths on a still cell at this latent state."""
    cell = SimCell(cfg, 'f1', 'green_onion', seed, prototype=Condition(latent, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(seed)
    images, times, depths, weights = [], [], [], []
    for _ in range(n):
        image, t = cell.observe()
        depth = float(rng.uniform(cfg.depth_min_mm, cfg.depth_max_mm))
        images.append(image)
        times.append(t)
        depths.append(depth)
        weights.append(cell.grasp(depth))
    return Session(
        f'still_{seed}',
        np.stack(images),
        np.array(depths),
        np.array(weights),
        np.array(times),
        calibration=cfg.calibration('f1'),
    )


def _gripper(capacity_mm3: float) -> SimConfig:
    return replace(STILL, grippers=(GripperSpec(36.0, 24.0, 0.9, capacity_mm3),), n_factories=1)


def _true_gain_g_cm3(cfg: SimConfig, latent: tuple[float, float, float]) -> float:
    law = grasp_law(np.array(latent), ONION, cfg.grippers[0])
    return 1000.0 * law.density_g_mm3 * law.efficiency


def test_the_filter_finds_the_density_of_a_linear_cell_with_honest_sigma() -> None:
    """Prior 40% off; after 60 grasps rho is within 2% of rho eta and the 90% intervals cover
    about 90% (the scale noise model r_0 + r_1 mu is the simulator's own)."""
    cfg = _gripper(1e12)
    latent = (0.12, 0.45, 6.0)
    truth = _true_gain_g_cm3(cfg, latent)
    session = _session(cfg, 3, latent, 60)
    prior = DensityPrior('linear', 0.6 * truth, (0.3 * truth) ** 2, float('inf'), 10)
    dc = DensityConfig(q=0.0, noise_abs_g=cfg.noise_floor_g, noise_rel=cfg.noise_rel)
    adapters: list[VolumeDensityAdapter] = []

    def make(u: Unlabelled) -> VolumeDensityAdapter:
        adapters.append(VolumeDensityAdapter.for_inputs(u, prior, dc, 30.0))
        return adapters[-1]

    pred = run_prequential(make, session, 5)
    (adapter,) = adapters
    assert adapter.rho == pytest.approx(truth, rel=0.02)
    assert adapter.var < (0.02 * truth) ** 2
    late = pred.index >= 20
    scores = Scores.of(pred.y[late], pred.mu[late], pred.sigma[late])
    assert 0.8 <= scores.coverage90 <= 1.0
    assert 0.5 < adapter.scale2 < 2.0
    rel = np.abs(pred.y[late] - pred.mu[late]) / pred.y[late]
    assert np.median(rel) < 0.06  # the simulator's noise alone is ~5% (+ 0.15 g)


def test_the_filter_follows_a_density_step_when_it_may_drift() -> None:
    """Two still cells back to back (density x 1.3 at grasp 30): with q > 0 the estimate
    follows within 5% after 30 more grasps, with q = 0 it stays between the two."""
    cfg = _gripper(1e12)
    a, b = (0.10, 0.40, 6.0), (0.10, 0.52, 6.0)
    first, second = _session(cfg, 4, a, 30), _session(cfg, 5, b, 30)
    t0 = first.times_s[-1] + 30.0 - second.times_s[0]
    grasps = [first.grasp(i) for i in range(30)] + [
        replace(second.grasp(i), t_s=second.times_s[i] + t0) for i in range(30)
    ]
    truth = _true_gain_g_cm3(cfg, b)
    prior = DensityPrior('linear', _true_gain_g_cm3(cfg, a), 1e-4, float('inf'), 10)
    found = {}
    for q in (0.0, 1e-2):
        dc = DensityConfig(q=q, noise_abs_g=cfg.noise_floor_g, noise_rel=cfg.noise_rel)
        adapter = VolumeDensityAdapter(cfg.calibration('f1'), prior, dc, 30.0)
        adapter.learn(grasps)
        found[q] = adapter.rho
    assert found[1e-2] == pytest.approx(truth, rel=0.05)
    assert found[0.0] < 0.95 * truth


def test_the_prior_fit_finds_the_gripper_capacity() -> None:
    """Three still cells at (m, d) = (0, d0) with C_f = 30 cm^3: C within 10%, the
    population density within 3% of rho eta (every session has the same)."""
    latent = (0.0, 0.45, ONION.particle_ref_mm)
    cfg = _gripper(30000.0)
    sessions = [_session(cfg, seed, latent, 45) for seed in (6, 7, 8)]
    sat = fit_density_prior(sessions, 'saturating')
    assert sat.capacity_cm3 == pytest.approx(30.0, rel=0.1)
    assert sat.rho_g_cm3 == pytest.approx(_true_gain_g_cm3(cfg, latent), rel=0.03)
    assert sat.sessions == 3 and np.sqrt(sat.var) < 0.05 * sat.rho_g_cm3
    linear = fit_density_prior(sessions, 'linear')
    assert linear.capacity_cm3 == float('inf') and linear.rho_g_cm3 < sat.rho_g_cm3
    assert 'capacity_cm3' in sat.describe() and 'capacity_cm3' not in linear.describe()


def test_sessions_without_a_calibration_are_refused_by_name() -> None:
    cfg = _gripper(1e12)
    session = _session(cfg, 9, (0.1, 0.4, 6.0), 3)
    bare = replace(session, calibration=None)
    with pytest.raises(VolumeDensityError, match='still_9 has no cell calibration'):
        fit_density_prior([session, bare], 'linear')
    prior = fit_density_prior([session, session], 'linear')
    with pytest.raises(VolumeDensityError, match='still_9 has no cell calibration'):
        VolumeDensityAdapter.for_inputs(Unlabelled.of(bare), prior, DensityConfig(), 30.0)
    with pytest.raises(VolumeDensityError, match='>= 2 sessions'):
        fit_density_prior([session], 'linear')
    with pytest.raises(ValueError, match='shape'):
        fit_density_prior([session, session], 'cubic')
    with pytest.raises(ValueError, match='volume_density'):
        DensityConfig(noise_abs_g=0.0)
