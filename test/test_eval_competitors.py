"""The competitors' estimators on synthetic data with a known answer, and the plant metrics."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.model.errors import ModelConfigError
from trendid_ros.core.session import Grasp
from trendid_ros.evaluation.competitors import (
    GainAdapter,
    GainConfig,
    GainFilter,
    RlsAffineAdapter,
    RlsConfig,
)
from trendid_ros.evaluation.experiment import plant_metrics
from trendid_ros.evaluation.prequential import Query
from trendid_ros.evaluation.tuning import inner_split

IMAGE = np.zeros((4, 4), dtype=np.float32)


class Constant:
    """A base model that predicts N(mu, sigma^2) whatever the grasp; learns nothing."""

    def __init__(self, mu: float, sigma: float) -> None:
        self.mu, self.sigma = mu, sigma

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        k = len(query.depths_mm)
        return np.full(k, self.mu), np.full(k, self.sigma)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        pass


def _grasps(y: FloatArray) -> list[Grasp]:
    return [Grasp(IMAGE, 10.0, float(w), 15.0 * i) for i, w in enumerate(y)]


def test_gain_filter_recovers_a_constant_gain() -> None:
    rng = np.random.default_rng(0)
    f = GainFilter(GainConfig(q_v=0.0, q_g=1e-6, p0=0.5), time_unit_s=15.0)
    for i in range(400):
        f.update(5.0, 0.2, 1.3 * (5.0 + 0.2 * rng.standard_normal()), 15.0 * i)
    assert f.gain == pytest.approx(1.3, abs=0.01)  # std of the estimate ~ 0.003
    mean, std = f.predict(np.array([5.0]), np.array([0.2]), 15.0 * 400)
    assert mean[0] == pytest.approx(6.5, abs=0.05)
    assert std[0] == pytest.approx(1.3 * 0.2, rel=0.05)  # sigma scaled by the gain


def test_gain_filter_follows_a_drift_and_widens_sigma_with_its_variance() -> None:
    f = GainFilter(GainConfig(q_v=1e-4, q_g=1e-4, p0=0.1), time_unit_s=1.0)
    _, std0 = f.predict(np.array([5.0]), np.array([0.2]), 0.0)
    assert std0[0] ** 2 == pytest.approx(1.1 * 0.04 + 25 * 0.1)  # (g^2 + P) s^2 + mu^2 P
    for i in range(200):
        f.update(5.0, 0.05, (1.0 + 0.002 * i) * 5.0, float(i))
    assert f.gain == pytest.approx(1.398, abs=0.02)
    assert f.mean[1] == pytest.approx(0.002, abs=5e-4)


def test_gain_config_rejects_bad_values() -> None:
    with pytest.raises(ModelConfigError, match='gain filter'):
        GainConfig(p0=0.0)
    with pytest.raises(ModelConfigError, match='time unit'):
        GainFilter(GainConfig(), 0.0)


def test_gain_adapter_learns_from_the_base_prediction() -> None:
    adapter = GainAdapter(Constant(4.0, 0.1), GainConfig(q_g=1e-6, p0=1.0), 15.0)
    adapter.learn(_grasps(np.full(50, 6.0)))
    mean, _ = adapter.predict(Query(50, IMAGE, 750.0, np.array([10.0, 11.0])))
    np.testing.assert_allclose(mean, [6.0, 6.0], atol=0.02)
    shots_to_base = GainAdapter(Constant(4.0, 0.1), GainConfig(), 15.0, learn_shots=False)
    shots_to_base.learn(_grasps(np.full(5, 6.0)))
    assert shots_to_base.filter.gain == 1.0


def test_rls_recovers_an_affine_map_and_forgets() -> None:
    rng = np.random.default_rng(1)

    class Varying(Constant):
        def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
            m = 3.0 + (query.t_s / 15.0) % 7
            return np.full(len(query.depths_mm), m), np.full(len(query.depths_mm), 0.1)

    rls = RlsAffineAdapter(Varying(0.0, 0.1), RlsConfig(forgetting=0.98, p0_offset_g=1.0))
    mu = 3.0 + np.arange(200) % 7
    y = 0.5 + 1.2 * mu + 0.1 * rng.standard_normal(200)
    rls.learn(_grasps(y))
    np.testing.assert_allclose(rls.theta, [0.5, 1.2], atol=0.1)
    y2 = -0.5 + 0.8 * mu  # the plant changes: forgetting follows it
    rls.learn(_grasps(y2))
    np.testing.assert_allclose(rls.theta, [-0.5, 0.8], atol=0.05)


def test_plant_metrics_by_hand() -> None:
    w = np.array([5.0, 6.0, 7.0, 6.5])
    m = plant_metrics(w, target_g=6.0, tol_g=0.75)
    assert m['cv'] == pytest.approx(np.std(w) / np.mean(w))
    assert m['giveaway_g'] == pytest.approx((0 + 0 + 1.0 + 0.5) / 4)
    assert m['underfill_rate'] == pytest.approx(0.25)  # 5.0 < 5.25


def test_inner_split_partitions_the_training_sessions() -> None:
    train, held = inner_split(18, 4, seed=3)
    assert len(held) == 4 and sorted(train + held) == list(range(18))
    assert inner_split(18, 4, seed=3) == (train, held)
    with pytest.raises(ValueError, match='inner split'):
        inner_split(5, 4, seed=0)
