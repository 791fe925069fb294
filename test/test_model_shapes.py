"""F, G and the preprocessing: shapes, invalid pixels, monotone mean, bounded sigma, fast twin."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as nnf
from hypothesis import given, settings
from hypothesis import strategies as st
from model_data import random_model, small_sessions

from trendid_ros.core.model import ModelConfig, ModelInputError
from trendid_ros.core.model.head import interp_weights
from trendid_ros.core.model.preprocess import image_level, preprocess

CFG = ModelConfig()


def test_preprocess_normalises_relative_to_the_centre_surface() -> None:
    img = np.full((2, 64, 80), 300.0, dtype=np.float32)  # non-square: cropped to 64 x 64
    img[0, :, :8] = 310.0  # a valley on the left edge (cropped away)
    img[1, 40:, :] = 320.0  # lower material in the bottom rows
    img[1, 0, 8] = np.nan  # the top-left pixel of the crop
    x, level = preprocess(img, CFG)
    assert x.shape == (2, 2, CFG.input_px, CFG.input_px)
    assert torch.all(x[0, 0] == 0)  # the cropped image is flat at the surface
    assert torch.all(x[0, 1] == 1)
    assert x[1, 0, -1].mean() == pytest.approx(2.0, abs=1e-5)  # 20 mm below, / 10 mm
    assert x[1, 1, 0, 0] < 1  # the invalid pixel lowers validity where it was
    assert level[0] == pytest.approx((300.0 - CFG.level_ref_mm) / CFG.level_scale_mm)


def test_preprocess_of_an_all_invalid_image_is_zero() -> None:
    x, level = preprocess(np.full((16, 16), np.nan, dtype=np.float32), CFG)
    assert x.shape == (1, 2, CFG.input_px, CFG.input_px)
    assert torch.all(x == 0) and float(level[0]) == 0.0


def _plain_preprocess(images: np.ndarray, cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The module docstring's formulas, written plainly (one torch op per step)."""
    d = torch.from_numpy(images)
    side = min(d.shape[1:])
    top, left = (d.shape[1] - side) // 2, (d.shape[2] - side) // 2
    d = d[:, top : top + side, left : left + side]
    valid = torch.isfinite(d)
    d = torch.where(valid, d, torch.full_like(d, float('nan')))
    half, c = max(1, round(cfg.surface_patch * side / 2)), side // 2
    centre = d[:, c - half : c + half, c - half : c + half].reshape(len(d), -1)
    med = torch.nanmedian(centre, dim=1).values
    whole = torch.nanmedian(d.reshape(len(d), -1), dim=1).values
    med = torch.where(torch.isfinite(med), med, whole)
    med = torch.where(torch.isfinite(med), med, torch.full_like(med, cfg.level_ref_mm))
    rel = ((d - med[:, None, None]) / cfg.depth_scale_mm).clamp(-5.0, 5.0)
    x = torch.stack([torch.where(valid, rel, torch.zeros_like(rel)), valid.float()], dim=1)
    x = nnf.interpolate(x, size=(cfg.input_px, cfg.input_px), mode='bilinear', antialias=True)
    return x, (med - cfg.level_ref_mm) / cfg.level_scale_mm


@pytest.mark.parametrize(('shape', 'tol'), [((4, 64, 64), 0.0), ((4, 480, 640), 1e-5)])
def test_preprocess_equals_the_plain_formulas_at_camera_sizes(
    shape: tuple[int, int, int], tol: float
) -> None:
    """The in-place, few-pass version (and its matrix resize of large frames) computes the
    same input: equal at the training size, to float32 rounding at 640 x 480; the level
    alone (`image_level`, what a model without a CNN computes) is the same level."""
    rng = np.random.default_rng(3)
    img = rng.normal(300.0, 15.0, shape).astype(np.float32)
    img[rng.random(shape) < 0.05] = np.nan
    img[rng.random(shape) < 0.01] = np.inf
    img[rng.random(shape) < 0.01] = -np.inf
    h, w = shape[1] // 2, shape[2] // 2
    img[1, h - 40 : h + 40, w - 40 : w + 40] = np.nan  # no reading in the centre
    img[2] = np.nan  # no reading at all
    x, level = preprocess(img, CFG)
    x0, level0 = _plain_preprocess(img, CFG)
    assert torch.equal(level, level0)
    assert torch.equal(image_level(img, CFG), level0)
    assert float((x - x0).abs().max()) <= tol


@pytest.mark.parametrize('shape', [(3,), (2, 3, 4, 5), (1, 0, 4)])
def test_preprocess_refuses_bad_shapes(shape: tuple[int, ...]) -> None:
    with pytest.raises(ModelInputError, match='depth images'):
        preprocess(np.zeros(shape, dtype=np.float32), CFG)


def test_features_and_predictions_have_the_documented_shapes() -> None:
    model = random_model()
    images = small_sessions()[0].images_mm[:5]
    f = model.features(images)
    assert f.shape == (5, model.feature_dim) and f.dtype == np.float32
    assert np.array_equal(f, model.features(images))  # deterministic (eval mode)
    depths = np.linspace(10, 50, 7)
    mu, sigma = model.predict(f, np.zeros((5, model.trend_dim)), depths)
    assert mu.shape == sigma.shape == (5, 7)
    mu_b, _ = model.predict(f, None, np.tile(depths, (5, 1)))
    assert mu_b.shape == (5, 7)
    with pytest.raises(ModelInputError):
        model.predict(f, np.zeros((4, model.trend_dim)), depths)
    with pytest.raises(ModelInputError):
        model.predict(f[:, :3], None, depths)


@given(
    seed=st.integers(0, 10_000),
    z=st.lists(st.floats(-5, 5), min_size=2, max_size=2),
    depths=st.lists(st.floats(-10, 80), min_size=2, max_size=20),
)
@settings(max_examples=40, deadline=None)
def test_mean_is_non_decreasing_in_depth_and_sigma_bounded(
    seed: int, z: list[float], depths: list[float]
) -> None:
    model = random_model(seed=seed % 7)
    rng = np.random.default_rng(seed)
    f = rng.normal(0, 3, (3, model.feature_dim))
    a = np.sort(np.asarray(depths))
    mu, sigma = model.predict(f, np.tile(z, (3, 1)), a)
    assert np.all(np.diff(mu, axis=1) >= -1e-6 * np.abs(mu).max())
    scale = CFG.weight_scale_g
    assert np.all(mu >= 0)
    assert np.all(sigma >= CFG.sigma_min * scale * (1 - 1e-6))
    assert np.all(sigma <= CFG.sigma_max * scale * (1 + 1e-6))


def test_interpolation_weights_sum_to_one_and_clamp() -> None:
    a = np.array([-5.0, 10.0, 27.3, 50.0, 99.0])
    w = interp_weights(a, CFG)
    assert w.shape == (5, CFG.knots)
    assert np.allclose(w.sum(1), 1.0)
    assert w[0, 0] == 1.0 and w[-1, -1] == 1.0  # outside the range: the end knots


def test_float64_twin_matches_the_torch_head_and_autograd() -> None:
    model = random_model(seed=3)
    rng = np.random.default_rng(0)
    d = model.trend_dim
    inputs = rng.normal(0, 2, (6, model.feature_dim + d))
    depths = rng.uniform(5, 55, 6)
    w = interp_weights(depths, model.config)
    mu, sigma, j_mu, j_s = model.head_arrays.with_jacobian(inputs, w, d)
    head = model.head.double()  # a float64 copy is not needed: compare against float32 too
    x = torch.tensor(inputs, requires_grad=True)
    t_mu, t_sigma = head(x, torch.tensor(depths)[:, None])
    (g_mu,) = torch.autograd.grad(t_mu.sum(), x, retain_graph=True)
    (g_s,) = torch.autograd.grad(t_sigma.sum(), x)
    model.head.float()
    assert np.allclose(mu, t_mu.detach().numpy()[:, 0], rtol=1e-12, atol=1e-12)
    assert np.allclose(sigma, t_sigma.detach().numpy()[:, 0], rtol=1e-12, atol=1e-12)
    assert np.allclose(j_mu, g_mu.numpy()[:, -d:], rtol=1e-10, atol=1e-12)
    assert np.allclose(j_s, g_s.numpy()[:, -d:], rtol=1e-10, atol=1e-12)
