"""The model-based methods under the prequential protocol: no label leaks, no forgetting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from test_eval_protocol import label_leaks

from trendid_ros.core.model import TrainConfig, select_and_train
from trendid_ros.core.model.estimation import EstimatorConfig
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.trend_tracker import TrackerConfig
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.evaluation.adapters import (
    FeatureCache,
    FinetuneAdapter,
    FinetuneConfig,
    HindsightAdapter,
    NoTrendAdapter,
    TrendAdapter,
    TrendGainAdapter,
    TrendGainConfig,
)
from trendid_ros.evaluation.competitors import (
    ContextConfig,
    ContextOnlyAdapter,
    GainAdapter,
    GainConfig,
    PopulationTrendAdapter,
    RlsAffineAdapter,
    RlsConfig,
)
from trendid_ros.evaluation.prequential import (
    MethodFactory,
    frozen,
    run_hindsight,
    run_prequential,
)
from trendid_ros.evaluation.tuning import ReplayAdapter, record

SIM = SimConfig(seed=3, sessions_per_material=3, grasps_per_session=14, n_factories=1)
"""One factory: the models' training calibration is every session's (features need none)."""


@pytest.fixture(scope='module')
def setup() -> tuple[list[Session], GraspModel, GraspModel]:
    torch.set_num_threads(1)
    data = generate_dataset(SIM)
    tc = TrainConfig(stage1_epochs=2, stage2_epochs=40, seed=1)
    model = select_and_train(data[:5], tc)
    base = select_and_train(
        data[:5], replace(tc, model=replace(tc.model, trend_dim=0)), base=model
    )
    return data, model, base


def _factories(model: GraspModel, base: GraspModel) -> dict[str, MethodFactory]:
    fm, fb = FeatureCache(model), FeatureCache(base)
    unit = model.config.time_unit_s
    gain = GainConfig()
    return {
        'trend': lambda _u: TrendAdapter(fm, TrackerConfig()),
        'static_trend': lambda _u: TrendAdapter(fm, TrackerConfig(static=True), online=False),
        'no_trend': lambda _u: NoTrendAdapter(fb),
        'finetune': lambda _u: FinetuneAdapter(fb, FinetuneConfig(1e-3, 5, 2, 1e-2)),
        'autotune': lambda _u: GainAdapter(NoTrendAdapter(fb), gain, unit),
        'trend_autotune': lambda _u: GainAdapter(PopulationTrendAdapter(fm), gain, unit),
        'trend_gain': lambda _u: GainAdapter(TrendAdapter(fm, TrackerConfig()), gain, unit, False),
        'rls_affine': lambda _u: RlsAffineAdapter(NoTrendAdapter(fb), RlsConfig()),
        'context_only': lambda _u: ContextOnlyAdapter(fm, ContextConfig(window=4)),
        'trend_ekf_gain': lambda _u: TrendGainAdapter(fm, TrendGainConfig()),
    }


ALL = [
    'trend',
    'static_trend',
    'no_trend',
    'finetune',
    'autotune',
    'trend_autotune',
    'trend_gain',
    'rls_affine',
    'context_only',
    'trend_ekf_gain',
]


@pytest.mark.parametrize('name', ALL)
def test_no_method_uses_a_label_before_predicting_it(
    setup: tuple[list[Session], GraspModel, GraspModel], name: str
) -> None:
    data, model, base = setup
    assert not label_leaks(_factories(model, base)[name], data[5], shots=3)


def test_online_trend_learns_and_frozen_does_not(
    setup: tuple[list[Session], GraspModel, GraspModel],
) -> None:
    data, model, base = setup
    make = _factories(model, base)['trend']
    online = run_prequential(make, data[5], shots=3)
    fixed = run_prequential(frozen(make), data[5], shots=3)
    np.testing.assert_array_equal(online.mu[0], fixed.mu[0])  # same shots, same first forecast
    assert not np.array_equal(online.mu[1:], fixed.mu[1:])  # online updates change the rest


def test_hindsight_sees_its_own_labels(
    setup: tuple[list[Session], GraspModel, GraspModel],
) -> None:
    """The hindsight floor is the one method that fits the labels it scores (by design)."""
    data, model, _ = setup
    make = lambda _u: HindsightAdapter(FeatureCache(model), EstimatorConfig())  # noqa: E731
    s = data[5]
    w = s.weights_g.copy()
    w[-1] += 5.0
    changed = Session(s.name, s.images_mm, s.depths_mm, w, s.times_s)
    a, b = run_hindsight(make, s, 3), run_hindsight(make, changed, 3)
    assert a.mu[-1] != b.mu[-1]


def test_adaptation_leaves_the_models_untouched(
    setup: tuple[list[Session], GraspModel, GraspModel],
) -> None:
    data, model, base = setup
    feats = model.features(data[0].images_mm)
    z = model.sessions[0].states[:, : model.trend_dim]
    before = model.predict(feats, z, data[0].depths_mm[:, None])
    before_base = base.predict(feats, None, data[0].depths_mm[:, None])
    for make in _factories(model, base).values():
        run_prequential(make, data[5], shots=3)
    after = model.predict(model.features(data[0].images_mm), z, data[0].depths_mm[:, None])
    after_base = base.predict(feats, None, data[0].depths_mm[:, None])
    for x, y in zip((*before, *before_base), (*after, *after_base), strict=True):
        np.testing.assert_array_equal(x, y)


def test_feature_cache_matches_the_model(
    setup: tuple[list[Session], GraspModel, GraspModel],
) -> None:
    data, model, _ = setup
    cache = FeatureCache(model)
    images = data[5].images_mm
    cache.prefetch(images[:4])
    direct = model.features(images).astype(np.float64)
    # Batches of 4 and of the whole session take other conv kernels (per batch size and
    # CPU): float32 features agree to a few ulp of their scale, not bit for bit.
    tol = {'rtol': 1e-4, 'atol': 1e-4 * float(np.abs(direct).max())}
    np.testing.assert_allclose(cache(list(images)), direct, **tol)
    np.testing.assert_allclose(cache.one(images[7]), direct[7], **tol)


@pytest.mark.parametrize('name', ['autotune', 'trend_gain'])
def test_replayed_gain_is_the_live_gain(
    setup: tuple[list[Session], GraspModel, GraspModel], name: str
) -> None:
    """Tuning replays a recorded base; the gain it scores is exactly the live adapter's."""
    data, model, base = setup
    fm, fb = FeatureCache(model), FeatureCache(base)
    unit, gain, learn_shots = model.config.time_unit_s, GainConfig(p0=0.05), name == 'autotune'

    def live_base(_u: object) -> NoTrendAdapter | TrendAdapter:
        return NoTrendAdapter(fb) if name == 'autotune' else TrendAdapter(fm, TrackerConfig())

    live = run_prequential(
        lambda u: GainAdapter(live_base(u), gain, unit, learn_shots), data[5], shots=3
    )
    rec = record(live_base, data[5], shots=3)
    replay = run_prequential(
        lambda _u: GainAdapter(ReplayAdapter(*rec), gain, unit, learn_shots), data[5], shots=3
    )
    np.testing.assert_allclose(replay.mu, live.mu, rtol=1e-12)
    np.testing.assert_allclose(replay.sigma, live.sigma, rtol=1e-12)


def test_finetune_sigma_stays_above_its_floor(
    setup: tuple[list[Session], GraspModel, GraspModel],
) -> None:
    data, _, base = setup
    fb = FeatureCache(base)
    cfg = FinetuneConfig(3e-2, 200, 50, 0.0, sigma_floor=0.5)
    preds = run_prequential(lambda _u: FinetuneAdapter(fb, cfg), data[5], shots=3)
    _, sigma0 = base.predict(fb(list(data[5].images_mm)), None, data[5].depths_mm[:, None])
    assert np.all(preds.sigma >= 0.5 * sigma0[3:, 0] * (1 - 1e-5))
