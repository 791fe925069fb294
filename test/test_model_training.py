"""Training on simulated sessions, few-shot adaptation to unseen ones, and no forgetting."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from model_data import TRAIN_SESSIONS, quick_model, small_sessions

from trendid_ros.cli.main import main
from trendid_ros.cli.train import state_mm_per_px
from trendid_ros.core.model import GraspModel, TrainConfig, TrendTracker, select_and_train
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.session import Session

pytestmark = pytest.mark.slow


def _in_sample_nll(model: GraspModel, sessions: tuple[Session, ...]) -> float:
    """Mean Gaussian NLL (nats) of the training grasps at their trained Trend states."""
    out = []
    for s, trained in zip(sessions, model.sessions, strict=True):
        mu, sigma = model.predict(
            model.features(s.images_mm, s.calibration),
            trained.states[:, : model.trend_dim],
            s.depths_mm[:, None],
        )
        r = (s.weights_g - mu[:, 0]) / sigma[:, 0]
        out.append(0.5 * r * r + np.log(sigma[:, 0]) + 0.5 * np.log(2 * np.pi))
    return float(np.concatenate(out).mean())


def test_training_reduces_the_nll() -> None:
    train = small_sessions()[:TRAIN_SESSIONS]
    untrained = select_and_train(train, TrainConfig(stage1_epochs=0, stage2_epochs=0))
    trained = quick_model()
    before, after = _in_sample_nll(untrained, train), _in_sample_nll(trained, train)
    assert after < before - 0.5, (before, after)
    assert trained.info['samples'] == sum(len(s) for s in train)
    assert [t.name for t in trained.sessions] == [s.name for s in train]


def _prequential(model: GraspModel, s: Session, shots: int) -> tuple[np.ndarray, np.ndarray]:
    """Absolute errors of the Trend (few-shot, then online) and of z = None on grasps >= shots."""
    f = model.features(s.images_mm, s.calibration)
    tracker = TrendTracker(model)
    tracker.add_many(f[:shots], s.depths_mm[:shots], s.weights_g[:shots], s.times_s[:shots])
    trend = []
    for i in range(shots, len(s)):
        mu, _ = tracker.posterior.predict(model, f[i], s.depths_mm[i : i + 1], s.times_s[i])
        trend.append(abs(mu[0] - s.weights_g[i]))
        tracker.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
    mu0, _ = model.predict(f[shots:], None, s.depths_mm[shots:, None])
    return np.array(trend), np.abs(mu0[:, 0] - s.weights_g[shots:])


def test_few_shot_trend_beats_the_population_trend_on_unseen_sessions() -> None:
    model = quick_model()
    errs = [_prequential(model, s, 5) for s in small_sessions()[TRAIN_SESSIONS:]]
    trend = np.concatenate([e[0] for e in errs]).mean()
    none = np.concatenate([e[1] for e in errs]).mean()
    assert trend < 0.8 * none, (trend, none)


def test_adaptation_never_changes_training_predictions() -> None:
    model = quick_model()
    train = small_sessions()[:TRAIN_SESSIONS]
    state = {k: v.clone() for k, v in model.head.state_dict().items()}
    state |= {f'F.{k}': v.clone() for k, v in model.extractor.state_dict().items()}

    def predictions() -> list[np.ndarray]:
        out = []
        for s, trained in zip(train, model.sessions, strict=True):
            mu, sigma = model.predict(
                model.features(s.images_mm, s.calibration),
                trained.states[:, :2],
                s.depths_mm[:, None],
            )
            out += [mu, sigma]
        return out

    before = predictions()
    for s in small_sessions()[TRAIN_SESSIONS:]:
        f = model.features(s.images_mm, s.calibration)
        tracker = TrendTracker(model)
        for i in range(len(s)):
            tracker.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
    after = predictions()
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    now = model.head.state_dict() | {f'F.{k}': v for k, v in model.extractor.state_dict().items()}
    assert all(torch.equal(state[k], now[k]) for k in state)
    assert not any(p.requires_grad for p in model.head.parameters())


def test_no_trend_model_over_the_same_features() -> None:
    model = quick_model()
    train = small_sessions()[:TRAIN_SESSIONS]
    cfg = TrainConfig(model=replace(model.config, trend_dim=0), stage2_epochs=100)
    flat = select_and_train(train, cfg, base=model)
    assert flat.trend_dim == 0
    s = small_sessions()[-1]
    f = flat.features(s.images_mm[:3], s.calibration)
    assert np.array_equal(f, model.features(s.images_mm[:3], s.calibration))  # the same F
    tracker = TrendTracker(flat)
    post = tracker.add(f[0], 30.0, 5.0, 0.0)
    mu, sigma = post.predict(flat, f[1], [20.0, 40.0], 30.0)
    assert np.allclose((mu, sigma), [x[0] for x in flat.predict(f[1:2], None, [20.0, 40.0])])


def test_cli_trains_on_simulated_data_and_on_bags(tmp_path: Path) -> None:
    out = tmp_path / 'sim.pt'
    args = ['train', '--sim', '--sessions', '2', '--grasps', '8', '--quick', '--no-progress']
    assert main([*args, '--out', str(out)]) == 0
    assert GraspModel.load(out).info['sessions'] == 4
    assert GraspModel.load(out).config.region_mm == 64.0  # 64 px x the simulator's 1 mm
    bags = Path(__file__).resolve().parents[1] / 'bags'
    out2 = tmp_path / 'bags.pt'
    assert (
        main(['train', '--bags', str(bags), '--quick', '--no-progress', '--out', str(out2)]) == 0
    )
    assert len(GraspModel.load(out2).sessions) == len(list(bags.glob('*/metadata.yaml')))
    assert GraspModel.load(out2).config.region_mm == 64.0  # the bags' mm_per_px fact


def test_cli_states_the_pixel_scale_of_sessions_without_it() -> None:
    a, b = small_sessions()[:2]
    bare = [
        replace(s, facts={k: v for k, v in s.facts.items() if k != 'mm_per_px'}) for s in (a, b)
    ]
    state_mm_per_px(bare, 0.5)
    assert [s.facts['mm_per_px'] for s in bare] == ['0.5', '0.5']
    with pytest.raises(ModelInputError, match=r'states mm_per_px 1\.0, --mm-per-px says 0\.5'):
        state_mm_per_px([replace(a, facts=dict(a.facts))], 0.5)
    with pytest.raises(ModelInputError, match='must be > 0'):
        state_mm_per_px(bare, 0.0)


def test_cli_reports_a_bad_bag_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(['train', '--bags', str(tmp_path / 'none'), '--out', str(tmp_path / 'm.pt')]) == 1
    assert 'no such directory' in capsys.readouterr().err


def test_same_data_and_seed_train_bit_identical_weights() -> None:
    """Training is deterministic on one machine: the same sessions and seed give the same
    bytes of every weight and Trend state (across machines they differ in the last bits)."""
    train = small_sessions()[:3]
    cfg = TrainConfig(stage1_epochs=2, stage2_epochs=20, seed=3)
    a, b = select_and_train(train, cfg), select_and_train(train, cfg)
    c = select_and_train(train, replace(cfg, seed=4))

    def weights(m: GraspModel) -> list[torch.Tensor]:
        nets = (*m.extractor.state_dict().values(), *m.head.state_dict().values())
        return [*nets, m.feature_mean, m.feature_std, torch.from_numpy(m.prior.mean)]

    assert all(torch.equal(x, y) for x, y in zip(weights(a), weights(b), strict=True))
    assert all(
        np.array_equal(x.states, y.states) for x, y in zip(a.sessions, b.sessions, strict=True)
    )
    assert not all(torch.equal(x, y) for x, y in zip(weights(a), weights(c), strict=True))
