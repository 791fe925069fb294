"""Trend state-space and estimation on a random frozen model with a known Trend path."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest
import torch
from model_data import random_model

from trendid_ros.core.model import (
    BoundsConfig,
    EstimatorConfig,
    GraspModel,
    ModelConfigError,
    ModelInputError,
    TrackerConfig,
    TrendBounds,
    TrendPosterior,
    TrendTracker,
    fit_trend,
)
from trendid_ros.core.model.config import TrendLossConfig
from trendid_ros.core.model.estimation import (
    Labelled,
    TrendProblem,
    population_prior,
    scaled_loss,
)
from trendid_ros.core.model.trend import process_noise, rollout, transition


def test_rollout_matches_the_recursion() -> None:
    rng = np.random.default_rng(0)
    d, n = 3, 9
    state0 = rng.normal(size=2 * d)
    eps = rng.normal(size=(n - 1, d))
    dt = rng.uniform(0.1, 3, n - 1)
    z, v = rollout(torch.tensor(state0), torch.tensor(eps), torch.tensor(dt))
    state = state0.copy()
    b = np.vstack([np.zeros((d, d)), np.eye(d)])
    for i in range(n):
        if i:
            state = transition(float(dt[i - 1]), d).numpy() @ state + b @ eps[i - 1]
        assert np.allclose(z[i].numpy(), state[:d]) and np.allclose(v[i].numpy(), state[d:])


def test_process_noise_is_the_limit_of_many_small_steps() -> None:
    q, tau, d, m = 0.3, 2.5, 2, 4000
    h = tau / m
    a = transition(h, d).numpy()
    b = np.vstack([np.zeros((d, d)), np.eye(d)])
    cov = np.zeros((2 * d, 2 * d))
    for _ in range(m):
        cov = a @ cov @ a.T + q * h * b @ b.T
    assert np.allclose(cov, process_noise(tau, q, d).numpy(), rtol=2e-3, atol=1e-9)


def _truth(model: GraspModel, n: int, seed: int) -> dict[str, np.ndarray]:
    """Grasps drawn from the model itself along a constant-velocity Trend path."""
    rng = np.random.default_rng(seed)
    d = model.trend_dim
    times = np.cumsum(rng.uniform(20, 40, n))
    tau = (times - times[0]) / model.config.time_unit_s
    z0, v = rng.normal(0, 0.7, d), rng.normal(0, 0.005, d)
    z = z0 + tau[:, None] * v
    feats = rng.normal(0, 1, (n, model.feature_dim))
    depths = rng.uniform(10, 50, n)
    mu, sigma = model.predict(feats, z, depths[:, None])
    weights = mu[:, 0] + sigma[:, 0] * rng.standard_normal(n)
    return {'feats': feats, 'depths': depths, 'weights': weights, 'times': times, 'z': z}


def _fit(model: GraspModel, t: dict[str, np.ndarray], n: int | None = None):
    sl = slice(None, n)
    return fit_trend(model, t['feats'][sl], t['depths'][sl], t['weights'][sl], t['times'][sl])


def test_fit_recovers_a_known_trend_path_with_honest_uncertainty() -> None:
    model = random_model(seed=4)
    inside, errors = [], []
    for seed in range(12):
        t = _truth(model, 40, seed)
        post = _fit(model, t)
        err = post.states[:, :2] - t['z']
        sd = np.sqrt(np.diagonal(post.covs[:, :2, :2], axis1=1, axis2=2))
        inside.append(np.mean(np.abs(err) <= 1.645 * sd))
        errors.append(np.abs(err).mean())
    # the path spans ~1.4 Trend units; its estimate is within a few hundredths
    assert np.mean(errors) < 0.08
    assert 0.7 <= np.mean(inside) <= 1.0  # nominal 0.9 (priors are not the truth's process)


def test_gradient_matches_finite_differences() -> None:
    model = random_model(seed=5)
    t = _truth(model, 12, 0)
    data = Labelled.of(model, t['feats'], t['depths'], t['weights'], t['times'])
    problem = TrendProblem(model, data, *population_prior(model))
    theta = problem.initial() + np.random.default_rng(1).normal(0, 1e-2, (13, 2))
    _, grad, hess = problem.derivatives(theta)
    h = 1e-6
    num = np.array(
        [
            (
                problem.derivatives(theta + h * e.reshape(theta.shape))[0]
                - problem.derivatives(theta - h * e.reshape(theta.shape))[0]
            )
            / (2 * h)
            for e in np.eye(theta.size)
        ]
    )
    assert np.allclose(grad, num, rtol=1e-4, atol=1e-4 * np.abs(grad).max())
    assert np.linalg.eigvalsh(hess).min() > 0  # the Gauss-Newton matrix is positive definite


def test_trend_uncertainty_grows_with_the_horizon() -> None:
    model = random_model(seed=4)
    t = _truth(model, 6, 3)
    post = _fit(model, t)
    f, a = t['feats'][0], np.array([30.0])
    sig = [post.predict(model, f, a, post.t_s + h)[1][0] for h in (0.0, 300.0, 3000.0)]
    assert sig[0] < sig[1] < sig[2]
    _, base = model.predict(f[None], post.Z[None, :2], a)
    assert sig[0] >= base[0, 0] * 0.999  # never below G's own sigma at the state


def test_hindsight_prediction_uses_the_smoothed_state() -> None:
    model = random_model(seed=4)
    t = _truth(model, 20, 5)
    post = _fit(model, t)
    i = 7
    mean, cov = post.state_at(np.array([t['times'][i]]))
    assert np.allclose(mean[0], post.states[i]) and np.allclose(cov[0], post.covs[i])
    mu, _ = post.predict(model, t['feats'][i], [t['depths'][i]], t['times'][i])
    mu_z, _ = model.predict(t['feats'][i : i + 1], post.states[i : i + 1, :2], [t['depths'][i]])
    assert mu[0] == pytest.approx(mu_z[0, 0], rel=0.05)


def test_tracker_matches_the_batch_fit_and_changes_nothing_else() -> None:
    model = random_model(seed=4)
    before = {k: v.clone() for k, v in model.head.state_dict().items()}
    t = _truth(model, 30, 7)
    tracker = TrendTracker(model, TrackerConfig(max_iters=20))
    for i in range(30):
        post = tracker.add(t['feats'][i], t['depths'][i], t['weights'][i], t['times'][i])
    batch = _fit(model, t)
    assert post.n_grasps == 30
    assert np.abs(post.states[:, :2] - batch.states[:, :2]).max() < 0.02
    after = model.head.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not post.states.flags.writeable and not post.covs.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        post.loss = 0.0  # type: ignore[misc]


def test_tracker_window_slides_without_forgetting_the_trend() -> None:
    model = random_model(seed=4)
    t = _truth(model, 36, 8)
    small = TrendTracker(model, TrackerConfig(window=12, max_iters=20))
    for i in range(36):
        post = small.add(t['feats'][i], t['depths'][i], t['weights'][i], t['times'][i])
    assert post.n_grasps == 12
    full = _fit(model, t)
    assert np.abs(post.Z[:2] - full.Z[:2]).max() < 0.05
    assert np.abs(post.Z[:2] - t['z'][-1]).max() < 0.15


def test_tracker_refuses_bad_grasps_and_keeps_its_state() -> None:
    model = random_model(seed=4)
    t = _truth(model, 5, 9)
    tracker = TrendTracker(model)
    tracker.add_many(t['feats'][:4], t['depths'][:4], t['weights'][:4], t['times'][:4])
    snap = tracker.posterior
    with pytest.raises(ModelInputError, match='older'):
        tracker.add(t['feats'][4], 30.0, 5.0, t['times'][0])
    with pytest.raises(ModelInputError, match='non-finite'):
        tracker.add(t['feats'][4], 30.0, float('nan'), t['times'][4])
    with pytest.raises(ModelInputError, match='feats'):
        tracker.add(t['feats'][4][:3], 30.0, 5.0, t['times'][4])
    assert tracker.posterior is snap
    tracker.reset()
    assert tracker.posterior.n_grasps == 0
    assert np.array_equal(tracker.posterior.Z, model.prior.mean)


def test_static_fit_has_no_velocity() -> None:
    model = random_model(seed=4)
    t = _truth(model, 10, 10)
    post = fit_trend(
        model, t['feats'], t['depths'], t['weights'], t['times'], EstimatorConfig(static=True)
    )
    assert np.all(post.states[:, 2:] == 0)
    assert np.allclose(post.states[:, :2], post.states[0, :2])
    assert post.process_noise_rate == 0.0


def test_zero_prior_weights_stay_solvable() -> None:
    cfg = dataclasses.replace(
        random_model().config, trend_loss=TrendLossConfig(beta=0, gamma=0, zeta=0)
    )
    model = random_model(cfg, seed=4)
    t = _truth(model, 8, 11)
    post = _fit(model, t)
    assert np.all(np.isfinite(post.states)) and np.all(np.isfinite(post.covs))


def test_noise_scale_widens_the_process_priors_and_one_is_the_trained_form() -> None:
    model = random_model(seed=4)
    lc = model.config.trend_loss
    assert scaled_loss(model, 1.0) is lc
    wide = scaled_loss(model, 3.0)
    assert wide.sigma_eps == pytest.approx(3.0 * lc.sigma_eps)
    assert wide.sigma_v == pytest.approx(3.0 * lc.sigma_v)
    assert wide.process_noise_rate == pytest.approx(9.0 * lc.process_noise_rate)
    t = _truth(model, 12, 9)
    posts = []
    for scale in (1.0, 3.0):
        tracker = TrendTracker(model, TrackerConfig(noise_scale=scale))
        assert tracker.posterior.process_noise_rate == pytest.approx(
            scale**2 * lc.process_noise_rate
        )
        for i in range(12):
            post = tracker.add(t['feats'][i], t['depths'][i], t['weights'][i], t['times'][i])
        posts.append(post)
    default = TrendTracker(model)
    for i in range(12):
        same = default.add(t['feats'][i], t['depths'][i], t['weights'][i], t['times'][i])
    np.testing.assert_array_equal(same.states, posts[0].states)
    # looser process priors: the newest state is less certain
    assert np.trace(posts[1].cov) > np.trace(posts[0].cov)
    with pytest.raises(ModelConfigError, match='noise_scale'):
        TrackerConfig(noise_scale=0.0)


def _posterior(states: np.ndarray, covs: np.ndarray) -> TrendPosterior:
    n = len(states)
    return TrendPosterior(
        times_s=np.arange(n, dtype=np.float64),
        states=states,
        covs=covs,
        prior_mean=np.zeros(4),
        prior_cov=np.eye(4),
        process_noise_rate=0.0,
        time_unit_s=30.0,
        loss=0.0,
        iterations=0,
    )


def test_trained_range_by_its_formulas() -> None:
    """Trained z in [0, 1] x [0, 0.5] (u = 1), m = 3, H = 10, h = 1, c = 1 (bounds docstring);
    prior diag(0.2, 0.1, 1e-4, 1e-4): its z variance 1 time unit ahead 0.2 + 1e-4."""
    cfg = BoundsConfig(cov_factor=1.0)
    bounds = TrendBounds(np.zeros(2), np.array([1.0, 0.5]), 1.0, 0.2 + 1e-4, cfg)
    cov = np.diag([0.1, 0.1, 1e-4, 1e-4])[None]

    def state(z0: float, v0: float = 0.0) -> TrendPosterior:
        return _posterior(np.array([[z0, 0.2, v0, 0.0]]), cov)

    assert bounds.excess(state(3.9)).mean_spans == pytest.approx(2.9)
    assert bounds.violation(state(3.9)) is None
    assert 'z[0]' in (bounds.violation(state(4.1)) or '')
    assert bounds.violation(state(-3.05)) is not None  # below lo - m u = -3
    assert bounds.violation(state(0.5, 0.349)) is None  # z + 10 zdot = 3.99
    assert 'velocity' in (bounds.violation(state(0.5, 0.36)) or '')  # 4.1
    # lambda_max of the z block 1 time unit ahead: 0.1 + v vs the prior's 0.2 + 1e-4
    for v, inside in ((0.1, True), (0.11, False)):
        wide = _posterior(np.array([[0.5, 0.2, 0.0, 0.0]]), np.diag([0.1, 0.1, v, 1e-4])[None])
        assert bounds.excess(wide).var_ratio == pytest.approx((0.1 + v) / (0.2 + 1e-4))
        assert (bounds.violation(wide) is None) == inside
    default = replace(bounds, cfg=BoundsConfig())  # c = 25: a z sd 5x the prior's passes
    assert default.violation(_posterior(np.zeros((1, 4)), np.diag([4.9, 0.1, 0, 0])[None])) is None
    assert default.violation(_posterior(np.zeros((1, 4)), np.diag([5.1, 0.1, 0, 0])[None]))
    assert bounds.violation(_posterior(np.zeros((0, 4)), np.zeros((0, 4, 4)))) is None
    free = TrendBounds.of(random_model(seed=4), BoundsConfig())  # no trained trajectories
    assert free.low is None and free.violation(state(100.0)) is None
    with pytest.raises(ModelConfigError, match='trend bounds'):
        BoundsConfig(cov_factor=0.0)
    with pytest.raises(ModelConfigError, match='trend bounds'):
        BoundsConfig(margin=-1.0)


def test_a_posterior_no_wider_than_its_prior_passes_the_covariance_bound() -> None:
    """One grasp barely informs a random model: the posterior is the prior, and passes."""
    model = random_model(seed=4)
    t = _truth(model, 3, 11)
    for scale in (1.0, 8.0):
        tracker = TrendTracker(model, TrackerConfig(noise_scale=scale))
        tracker.add(t['feats'][0], t['depths'][0], t['weights'][0], t['times'][0])
        assert tracker.rollbacks == {'out_of_range': 0, 'diverged': 0, 'failed': 0}
        assert tracker.bounds is not None
        assert tracker.bounds.excess(tracker.posterior).var_ratio <= 1.0 + 1e-6


@pytest.mark.parametrize('d', [1, 2, 3])
def test_largest_eigenvalue_in_closed_form(d: int) -> None:
    from trendid_ros.core.model.bounds import _lambda_max

    a = np.random.default_rng(d).normal(size=(50, d, d))
    m = a @ a.transpose(0, 2, 1)
    np.testing.assert_allclose(_lambda_max(m), np.linalg.eigvalsh(m)[:, -1], rtol=1e-10)
