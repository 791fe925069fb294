"""The joint Trend-gain filter on grasps drawn from a model along a known Trend path and gain."""

from __future__ import annotations

import numpy as np
import pytest
from model_data import random_model
from test_model_trend import _truth

from trendid_ros.core.model import ModelConfigError, ModelInputError
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.evaluation.adapters import TrendGainConfig, TrendGainFilter

NO_GAIN = TrendGainConfig(q_l=0.0, p0_l=0.0)


def _run(model: GraspModel, t: dict[str, np.ndarray], cfg: TrendGainConfig, gain: float = 1.0):
    """Filter the grasps (weights times gain); the prequential errors and the filter."""
    f = TrendGainFilter(model, cfg)
    errors = []
    for i in range(len(t['times'])):
        y = gain * t['weights'][i]
        mu, _ = f.predict(t['feats'][i], [t['depths'][i]], t['times'][i])
        errors.append(abs(mu[0] - y))
        f.update(t['feats'][i], t['depths'][i], y, t['times'][i])
    return np.array(errors), f


def test_filter_tracks_a_known_trend_path_without_a_gain() -> None:
    model = random_model(seed=4)
    d = model.trend_dim
    finals = []
    for seed in range(6):
        t = _truth(model, 40, seed)
        _, f = _run(model, t, NO_GAIN)
        assert f.gain == 1.0 and f.cov[-1, -1] == 0.0
        finals.append(np.abs(f.mean[:d] - t['z'][-1]).max())
    assert np.median(finals) < 0.15  # as the LM tracker's window test


def test_filter_learns_a_gain_the_trend_cannot_express() -> None:
    model = random_model(seed=4)
    t = _truth(model, 60, 3)
    cfg = TrendGainConfig(q_l=1e-5, p0_l=0.1)
    err_gain, f = _run(model, t, cfg, gain=1.4)
    err_trend, _ = _run(model, t, NO_GAIN, gain=1.4)
    assert f.gain == pytest.approx(1.4, rel=0.08)
    assert err_gain[20:].mean() < err_trend[20:].mean()


def test_prediction_widens_with_the_state_uncertainty() -> None:
    model = random_model(seed=4)
    t = _truth(model, 5, 1)
    f = TrendGainFilter(model, TrendGainConfig(p0_l=0.05))
    _, s_prior = f.predict(t['feats'][0], [20.0, 30.0], t['times'][0])
    for i in range(5):
        f.update(t['feats'][i], t['depths'][i], t['weights'][i], t['times'][i])
    _, s_now = f.predict(t['feats'][0], [20.0, 30.0], t['times'][4])
    _, s_later = f.predict(t['feats'][0], [20.0, 30.0], t['times'][4] + 3600.0)
    assert np.all(s_now < s_prior) and np.all(s_later > s_now)


def test_bad_configs_and_inputs_are_refused() -> None:
    with pytest.raises(ModelConfigError, match='noise_scale'):
        TrendGainConfig(noise_scale=0.0)
    with pytest.raises(ModelConfigError, match='iters'):
        TrendGainConfig(iters=0)
    model = random_model(seed=4)
    f = TrendGainFilter(model, TrendGainConfig())
    before = f.mean.copy()
    with pytest.raises(ModelInputError, match='non-finite'):
        f.update(np.zeros(model.feature_dim), 20.0, float('nan'), 0.0)
    np.testing.assert_array_equal(f.mean, before)
