"""The law head (inputs ``law``): the volume law with the Trend inside it, its float64 twin,
its checkpoint and a short training on simulated sessions against their ground truth."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import torch
from model_data import TRAIN_SESSIONS, random_model, small_sessions

from trendid_ros.core.model import (
    GraspModel,
    ModelConfig,
    TrainConfig,
    TrendTracker,
    select_and_train,
)
from trendid_ros.core.model.head import C_MIN, LAW_REL_MAX, interp_weights
from trendid_ros.core.model.inputs import knot_depths

LAW = ModelConfig(inputs='law')


def _law_model(
    residual: float = LAW.law_residual, seed: int = 3, capacity_trend: bool = True
) -> GraspModel:
    """A random law model whose volume read-out is a non-trivial normalisation."""
    cfg = replace(LAW, law_residual=residual, law_capacity_trend=capacity_trend)
    model = random_model(cfg, seed=seed)
    n, df = LAW.knots, LAW.feature_size
    mean = torch.zeros(df)
    std = torch.ones(df)
    mean[1 : 1 + n] = torch.linspace(0.1, 1.2, n)
    std[1 : 1 + n] = torch.linspace(0.05, 0.4, n)
    model.head.normalise(mean, std)
    return GraspModel(
        model.config,
        model.extractor,
        model.head,
        model.feature_mean,
        model.feature_std,
        model.prior,
        calibrations=model.calibrations,
    )


def _inputs(model: GraspModel, rows: int, seed: int = 0) -> np.ndarray:
    """[f; z] with volume entries that rise with depth (as V(a) does) and random the rest."""
    rng = np.random.default_rng(seed)
    out = rng.normal(0, 1.5, (rows, model.feature_dim + model.trend_dim))
    n = model.config.knots
    v_raw = np.cumsum(rng.uniform(0, 0.3, (rows, n)), axis=1)
    mean = model.head.vol_mean.double().numpy()
    std = model.head.vol_std.double().numpy()
    out[:, 1 : 1 + n] = (v_raw - mean) / std
    return out


def test_law_layout_is_the_volume_features_without_the_cnn() -> None:
    assert LAW.uses_law and LAW.uses_volume and not LAW.uses_cnn
    assert LAW.feature_size == 1 + 2 * LAW.knots
    assert not ModelConfig(inputs='volume').uses_law
    head = _law_model().head
    assert head.mlp[-1].out_features == 2 * LAW.knots + 2
    assert {'vol_mean', 'vol_std'} <= set(head.state_dict())


def test_law_mean_is_monotone_nonnegative_and_within_the_residual_bound() -> None:
    model = _law_model(seed=5)
    x = torch.tensor(_inputs(model, 64, seed=1), dtype=torch.float32)
    mu_k, sigma_k = model.head.knots(x)
    assert mu_k.shape == sigma_k.shape == (64, LAW.knots)
    assert bool((mu_k >= 0).all()) and bool((torch.diff(mu_k, dim=1) >= -1e-6).all())
    cfg = LAW
    assert bool((sigma_k >= cfg.sigma_min - 1e-6).all())  # a floor plus a share of the mean
    assert bool((sigma_k <= cfg.sigma_min + LAW_REL_MAX * mu_k + 1e-6).all())
    # the bare law of the same MLP outputs: mu within (1 -+ b) of it
    out = model.head.mlp(x)
    n = cfg.knots
    g = torch.nn.functional.softplus(out[:, 2 * n : 2 * n + 1])
    c = torch.nn.functional.softplus(out[:, 2 * n + 1 :]) + C_MIN
    law = g * c * (1 - torch.exp(-model.head.law_volumes(x) / c))
    b = cfg.law_residual
    assert bool((mu_k >= (1 - b) * law - 1e-5).all()) and bool(
        (mu_k <= (1 + b) * law + 1e-5).all()
    )
    # between knots, linear interpolation keeps the order: a grid of depths
    a = torch.linspace(cfg.depth_min_mm - 5, cfg.depth_max_mm + 5, 41)
    mu, _ = model.head(x, a)
    assert bool((torch.diff(mu, dim=1) >= -1e-6).all())


def test_bare_law_is_the_formula_on_the_raw_volumes() -> None:
    model = _law_model(residual=0.0, seed=2)
    inputs = _inputs(model, 8, seed=4)
    x = torch.tensor(inputs)
    head = model.head.double()
    out = head.mlp(x)
    n = LAW.knots
    g = torch.nn.functional.softplus(out[:, 2 * n]).numpy()[:, None]
    c = torch.nn.functional.softplus(out[:, 2 * n + 1]).numpy()[:, None] + C_MIN
    v = head.vol_mean.numpy() + head.vol_std.numpy() * inputs[:, 1 : 1 + n]  # raw, rising
    mu_k, _ = head.knots(x)
    model.head.float()
    assert np.allclose(mu_k.detach().numpy(), g * c * (1 - np.exp(-v / c)), rtol=1e-10)
    assert np.allclose(knot_depths(LAW), head.knot_mm.numpy())


@pytest.mark.parametrize(
    ('residual', 'capacity_trend'),
    [(0.0, True), (LAW.law_residual, True), (0.9, True), (LAW.law_residual, False)],
)
def test_law_twin_matches_the_torch_head_and_autograd(
    residual: float, capacity_trend: bool
) -> None:
    model = _law_model(residual, seed=7, capacity_trend=capacity_trend)
    d = model.trend_dim
    inputs = _inputs(model, 12, seed=2)
    rng = np.random.default_rng(3)
    depths = rng.uniform(5, 55, 12)
    w = interp_weights(depths, model.config)
    mu, sigma, j_mu, j_s = model.head_arrays.with_jacobian(inputs, w, d)
    mu_k, sigma_k = model.head_arrays.curves(inputs)
    head = model.head.double()
    x = torch.tensor(inputs, requires_grad=True)
    t_mu, t_sigma = head(x, torch.tensor(depths)[:, None])
    (g_mu,) = torch.autograd.grad(t_mu.sum(), x, retain_graph=True)
    (g_s,) = torch.autograd.grad(t_sigma.sum(), x)
    t_mu_k, t_sigma_k = head.knots(x)
    model.head.float()
    assert np.allclose(mu, t_mu.detach().numpy()[:, 0], rtol=1e-12, atol=1e-12)
    assert np.allclose(sigma, t_sigma.detach().numpy()[:, 0], rtol=1e-12, atol=1e-12)
    assert np.allclose(mu_k, t_mu_k.detach().numpy(), rtol=1e-12, atol=1e-12)
    assert np.allclose(sigma_k, t_sigma_k.detach().numpy(), rtol=1e-12, atol=1e-12)
    assert np.abs(j_mu).max() > 1e-6  # the Trend moves the law
    assert np.allclose(j_mu, g_mu.numpy()[:, -d:], rtol=1e-9, atol=1e-12)
    assert np.allclose(j_s, g_s.numpy()[:, -d:], rtol=1e-9, atol=1e-12)


def test_a_capacity_without_the_trend_is_the_capacity_at_z_zero(tmp_path: Path) -> None:
    """law_capacity_trend off: c is G's capacity output at [f; 0], whatever z is; the gain and
    the residual still follow z; the checkpoint keeps the setting."""
    model = _law_model(seed=5, capacity_trend=False)
    head, d, n = model.head.double(), model.trend_dim, LAW.knots
    x = torch.tensor(_inputs(model, 6, seed=4))
    at_zero = x.clone()
    at_zero[:, -d:] = 0.0
    with torch.no_grad():
        mu_k, _ = head.knots(x)
        out, out0 = head.mlp(x), head.mlp(at_zero)
    g = torch.nn.functional.softplus(out[:, 2 * n : 2 * n + 1])
    c = torch.nn.functional.softplus(out0[:, 2 * n + 1 : 2 * n + 2]) + C_MIN
    h = c * -torch.expm1(-head.law_volumes(x) / c)
    dh = torch.diff(h, dim=-1, prepend=torch.zeros_like(h[:, :1]))
    law = g * torch.cumsum(dh * (1.0 + LAW.law_residual * torch.tanh(out[:, :n])), dim=-1)
    model.head.float()
    assert torch.allclose(mu_k, law, rtol=1e-12, atol=1e-12)
    model.save(tmp_path / 'law.pt')
    assert GraspModel.load(tmp_path / 'law.pt').config.law_capacity_trend is False


def test_law_checkpoint_round_trip(tmp_path: Path) -> None:
    model = _law_model(seed=11)
    path = tmp_path / 'law.pt'
    model.save(path)
    back = GraspModel.load(path)
    assert back.config.inputs == 'law' and back.config.law_residual == LAW.law_residual
    for key, value in model.head.state_dict().items():
        assert torch.equal(value, back.head.state_dict()[key]), key
    inputs = _inputs(model, 5, seed=9)
    a = np.linspace(12.0, 48.0, 7)
    f = inputs[:, : model.feature_dim].astype(np.float32)
    z = inputs[:, model.feature_dim :].astype(np.float32)
    for got, want in zip(back.predict(f, z, a), model.predict(f, z, a), strict=True):
        assert np.array_equal(got, want)


@lru_cache(maxsize=1)
def _trained_law() -> GraspModel:
    torch.set_num_threads(1)
    tc = TrainConfig(model=ModelConfig(inputs='law'), stage1_epochs=12, stage2_epochs=300, seed=1)
    return select_and_train(small_sessions()[:TRAIN_SESSIONS], tc)


@pytest.mark.slow
def test_trained_law_tracks_the_simulators_expected_weight_on_unseen_sessions() -> None:
    """After 5 shots the law model's mean is within 0.4 g MAE of the simulator's expected
    weight E[w | depth] on unseen sessions (their grasp noise alone is larger), and its
    monotone mean rises with depth on every unseen image."""
    model = _trained_law()
    assert model.config.inputs == 'law'
    errors, rising = [], []
    for s in small_sessions()[TRAIN_SESSIONS:]:
        assert s.expected_g is not None
        f = model.features(s.images_mm, s.calibration)
        tracker = TrendTracker(model)
        tracker.add_many(f[:5], s.depths_mm[:5], s.weights_g[:5], s.times_s[:5])
        for i in range(5, len(s)):
            mu, _ = tracker.posterior.predict(model, f[i], s.depths_mm[i : i + 1], s.times_s[i])
            errors.append(abs(float(mu[0]) - float(s.expected_g[i])))
            tracker.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
        curve, _ = model.predict(f, None, np.linspace(5.0, 60.0, 23))
        rising.append(bool(np.all(np.diff(curve, axis=1) >= -1e-4)))
    mae = float(np.mean(errors))
    assert mae < 0.4, mae
    assert all(rising)


@pytest.mark.slow
def test_law_model_over_a_base_reads_the_raw_volumes_back() -> None:
    """A no-trend law model over a law base (the evaluation's ``no_trend``): its fresh head
    takes the base's normalisation, so it reads the same raw volumes as the base's head."""
    base = _trained_law()
    tc = TrainConfig(model=replace(LAW, trend_dim=0), stage1_epochs=0, stage2_epochs=150, seed=2)
    flat = select_and_train(small_sessions()[:TRAIN_SESSIONS], tc, base=base)
    assert flat.config.inputs == 'law' and flat.trend_dim == 0
    assert torch.equal(flat.head.vol_mean, base.head.vol_mean)
    assert torch.equal(flat.head.vol_std, base.head.vol_std)
    s = small_sessions()[0]
    f = torch.as_tensor(base.features(s.images_mm, s.calibration))
    assert torch.allclose(flat.head.law_volumes(f), base.head.law_volumes(f))
