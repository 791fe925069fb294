"""Model inputs: footprint volumes beside (or instead of) the CNN, under the cell calibration."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from model_data import SMALL_SIM, TRAIN_SESSIONS, random_model, small_sessions

from trendid_ros.core.model import GraspModel, ModelConfig, TrainConfig, select_and_train
from trendid_ros.core.model.checkpoint import save_checkpoint
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError
from trendid_ros.core.model.inputs import knot_depths, raw_volumes
from trendid_ros.core.volume import footprint_volumes_batch
from trendid_ros.evaluation.adapters import FeatureCache
from trendid_ros.nodes.engine import decide
from trendid_ros.nodes.params import NodeParams

REPO = Path(__file__).resolve().parents[1]
NO_TRAINING = TrainConfig(stage1_epochs=0, stage2_epochs=0, seed=2)
"""Units, volume scale, normalisation and calibrations from the data; weights untrained."""


def _untrained(inputs: str, sessions: tuple = ()) -> GraspModel:
    cfg = replace(NO_TRAINING, model=replace(NO_TRAINING.model, inputs=inputs))
    return select_and_train(sessions or small_sessions()[:3], cfg)


@pytest.mark.parametrize(('inputs', 'size'), [('cnn', 17), ('volume', 19), ('both', 35)])
def test_features_have_the_documented_parts(inputs: str, size: int) -> None:
    # f = [F(x) (16); level (1); V(a_k) / s_V (9); V_cut(a_k) / s_V (9)], parts by inputs.
    model = random_model(ModelConfig(inputs=inputs))
    cal = model.calibration
    assert cal is not None
    images = small_sessions()[0].images_mm[:5]
    f = model.features(images)
    assert model.feature_dim == model.config.feature_size == size
    assert f.shape == (5, size) and f.dtype == np.float32
    if inputs != 'cnn':  # mean 0, std 1: the volume entries are V / s_V themselves
        v, cut = footprint_volumes_batch(images, cal, knot_depths(model.config))
        scale = model.config.volume_scale_mm3
        np.testing.assert_allclose(f[:, -18:-9], v / scale, rtol=1e-6)
        np.testing.assert_allclose(f[:, -9:], cut / scale, rtol=1e-6, atol=1e-7)
    mu, sigma = model.predict(f, None, [10.0, 30.0, 50.0])
    assert mu.shape == sigma.shape == (5, 3) and np.isfinite(mu).all()


def test_inputs_is_checked() -> None:
    with pytest.raises(ModelConfigError, match=r"inputs must be one of .* got 'depth'"):
        ModelConfig(inputs='depth')
    with pytest.raises(ModelConfigError, match='inputs must be a string'):
        ModelConfig.from_dict({'inputs': 3})


def test_cnn_model_ignores_the_calibration() -> None:
    model = random_model(ModelConfig(inputs='cnn'), calibrations=())
    images = small_sessions()[0].images_mm[:3]
    other = replace(SMALL_SIM.calibration('f2'), floor_mm=900.0)
    assert np.array_equal(model.features(images), model.features(images, other))


def test_a_calibration_is_required_unless_training_had_one() -> None:
    s = small_sessions()[0]
    cals = (SMALL_SIM.calibration('f1'), SMALL_SIM.calibration('f2'))
    several = random_model(calibrations=cals)
    with pytest.raises(ModelInputError, match=r'trained on 2 cell calibrations.*is required'):
        several.features(s.images_mm[:2])
    none = random_model(ModelConfig(inputs='volume'), calibrations=())
    with pytest.raises(ModelInputError, match='trained on 0 cell calibrations'):
        none.features(s.images_mm[:2])
    given = several.features(s.images_mm[:2], cals[1])
    one = random_model(calibrations=cals[1:])
    assert np.array_equal(one.features(s.images_mm[:2]), given)  # the training one
    assert not np.array_equal(several.features(s.images_mm[:2], cals[0]), given)


def test_images_without_a_volume_are_refused_with_the_reason() -> None:
    model = random_model(ModelConfig(inputs='volume'))
    images = small_sessions()[0].images_mm[:3].copy()
    images[1, 16:48, 8:56] = np.nan  # the whole footprint invalid
    with pytest.raises(ModelInputError, match=r'image 1: no footprint volume: .*no valid depth'):
        model.features(images)
    with pytest.raises(ModelInputError, match='floor is nearer than the surface'):
        model.features(np.full((1, 64, 64), 450.0, np.float32))  # 50 mm below the floor
    with pytest.raises(ModelInputError, match=r'does not fit the image: .*larger than the region'):
        model.features(small_sessions()[0].images_mm[:1, :20, :20])


def test_training_uses_each_sessions_own_calibration() -> None:
    sessions = small_sessions()[:3]
    assert len({s.calibration for s in sessions}) > 1  # several factories
    model = _untrained('both', sessions)
    assert model.calibrations == tuple(dict.fromkeys(s.calibration for s in sessions))
    assert model.calibration is None
    assert [t.calibration for t in model.sessions] == [s.calibration for s in sessions]
    cfg = model.config
    raw = np.concatenate([raw_volumes(s.images_mm, s.calibration, cfg) for s in sessions])
    assert cfg.volume_scale_mm3 == pytest.approx(raw[:, cfg.knots - 1].mean(), rel=1e-12)
    mean = model.feature_mean.numpy()[-2 * cfg.knots :]
    np.testing.assert_allclose(mean, raw.mean(0) / cfg.volume_scale_mm3, rtol=1e-5, atol=1e-7)
    std = model.feature_std.numpy()[-2 * cfg.knots :]
    assert np.all(std >= 0.05 - 1e-7)  # floored: V_cut is 0 at shallow knots in training


def test_volume_training_needs_every_sessions_calibration() -> None:
    a, b = small_sessions()[:2]
    bare = [a, replace(b, calibration=None)]
    with pytest.raises(ModelInputError, match=f'session {b.name} has no cell calibration'):
        _untrained('volume', tuple(bare))
    cnn = _untrained('cnn', tuple(bare))
    assert cnn.calibrations == (a.calibration,)


def test_checkpoint_round_trip_keeps_inputs_and_calibrations(tmp_path: Path) -> None:
    sessions = small_sessions()[:3]
    model = _untrained('both', sessions)
    path = tmp_path / 'both.pt'
    model.save(path)
    raw = torch.load(path, weights_only=True)
    assert raw['version'] == 2 and raw['config']['inputs'] == 'both'
    assert raw['calibrations'] == [c.to_dict() for c in model.calibrations]
    back = GraspModel.load(path)
    assert back.config == model.config and back.calibrations == model.calibrations
    assert [t.calibration for t in back.sessions] == [s.calibration for s in sessions]
    s = small_sessions()[-1]
    assert np.array_equal(
        back.features(s.images_mm, s.calibration), model.features(s.images_mm, s.calibration)
    )


def test_checkpoints_from_before_volumes_load_as_cnn(tmp_path: Path) -> None:
    # the shipped default.pt of before volumes, written by checkpoint format version 1
    old_shipped = GraspModel.load(REPO / 'test' / 'data' / 'format1_cnn.pt')
    assert old_shipped.config.inputs == 'cnn' and old_shipped.calibrations == ()
    assert old_shipped.features(small_sessions()[0].images_mm[:2]).shape == (2, 17)
    model = _untrained('cnn')
    path = tmp_path / 'v1.pt'
    save_checkpoint(model, path)
    blob = torch.load(path, weights_only=True)
    config = {k: v for k, v in blob['config'].items() if k not in ('inputs', 'volume_scale_mm3')}
    sessions = [{k: v for k, v in t.items() if k != 'calibration'} for t in blob['sessions']]
    old = {**blob, 'version': 1, 'config': config, 'sessions': sessions}
    del old['calibrations']
    torch.save(old, path)
    back = GraspModel.load(path)
    assert back.config.inputs == 'cnn' and back.calibrations == ()
    images = small_sessions()[-1].images_mm
    assert np.array_equal(back.features(images), model.features(images))


def test_the_node_engine_decides_with_the_checkpoint_calibration() -> None:
    # A volume model trained on one cell: the node's decision path (no calibration given).
    one = tuple(s for s in small_sessions() if s.facts['factory'] == 'f1')[:2]
    model = _untrained('both', one)
    assert model.calibration == one[0].calibration
    from trendid_ros.core.model import TrendTracker

    posterior = TrendTracker(model).posterior
    d = decide(model, posterior, one[0].images_mm[0], 0.0, NodeParams(), np.random.default_rng(0))
    want = model.features(one[0].images_mm[:1], one[0].calibration)[0]
    assert np.array_equal(d.feat, want)
    mu, sigma = posterior.predict(model, want, d.depths_mm, 0.0)
    assert np.array_equal(d.mu_g, mu) and np.array_equal(d.sigma_g, sigma)


def _online_errors(model: GraspModel, shots: int = 5) -> np.ndarray:
    """|mu - E[w]| of the online Trend on the unseen sessions' grasps after the shots."""
    from trendid_ros.core.model import TrendTracker

    errs = []
    for s in small_sessions()[TRAIN_SESSIONS:]:
        assert s.expected_g is not None
        f = model.features(s.images_mm, s.calibration)
        tracker = TrendTracker(model)
        tracker.add_many(f[:shots], s.depths_mm[:shots], s.weights_g[:shots], s.times_s[:shots])
        for i in range(shots, len(s)):
            mu, _ = tracker.posterior.predict(model, f[i], s.depths_mm[i : i + 1], s.times_s[i])
            errs.append(abs(mu[0] - s.expected_g[i]))
            tracker.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
    return np.array(errs)


def test_volumes_predict_held_out_grasps_better_than_the_cnn() -> None:
    """At a small training budget (6 sessions x 24 grasps, 12 + 300 epochs), the online Trend
    of a volume model is closer to the simulator's expected weight E[w] on the unseen sessions
    than the CNN-only model's: MAE <= 0.7x (measured 0.44x at seed 1, 0.33x and 0.43x at seeds
    2 and 3: 0.68 against 1.53 g)."""
    torch.set_num_threads(1)
    errs = {}
    for inputs in ('cnn', 'volume'):
        tc = TrainConfig(stage1_epochs=12, stage2_epochs=300, seed=1)
        tc = replace(tc, model=replace(tc.model, inputs=inputs))
        errs[inputs] = float(
            _online_errors(select_and_train(small_sessions()[:TRAIN_SESSIONS], tc)).mean()
        )
    assert errs['volume'] <= 0.7 * errs['cnn'], errs


def test_feature_cache_computes_each_image_with_its_cells_calibration() -> None:
    a, b = small_sessions()[:2]
    assert a.calibration != b.calibration
    model = _untrained('both', (a, b))
    cache = FeatureCache(model)
    cache.prefetch(a.images_mm, a.calibration)
    tol = {'rtol': 1e-4, 'atol': 1e-4}  # batch sizes take other conv kernels (float32 ulps)
    np.testing.assert_allclose(
        cache(list(a.images_mm[:3])), model.features(a.images_mm[:3], a.calibration), **tol
    )
    with pytest.raises(ModelInputError, match='a cell calibration is required'):
        cache.one(b.images_mm[0])  # not prefetched, and the cache has no calibration
    at_b = cache.at(b.calibration)
    np.testing.assert_allclose(
        at_b.one(b.images_mm[0]), model.features(b.images_mm[:1], b.calibration)[0], **tol
    )
    assert np.array_equal(cache.one(b.images_mm[0]), at_b.one(b.images_mm[0]))  # shared memo
