"""Training from the keyed on-disk session cache: the in-memory model, reuse, rebuild."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from model_data import small_sessions

from trendid_ros.core.model import GraspModel, ModelConfig, TrainConfig, select_and_train
from trendid_ros.core.model.data_cache import SessionCache, module_key
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.training import TrainRun

QUICK = replace(TrainConfig(seed=2).quick(), model=ModelConfig(inputs='both'))
"""The quick config with the CNN and the volumes (both parts the cache holds)."""


def weights(m: GraspModel) -> list[torch.Tensor]:
    """Every trained number of a model: F, G, normalisation, prior and Trend trajectories."""
    nets = (*m.extractor.state_dict().values(), *m.head.state_dict().values())
    prior = (torch.tensor(m.prior.mean), torch.tensor(m.prior.cov))
    states = [torch.tensor(s.states) for s in m.sessions]
    return [*nets, m.feature_mean, m.feature_std, *prior, *states]


def files(root: Path) -> set[Path]:
    return {p for p in root.rglob('*') if p.is_file()}


def test_training_from_the_cache_gives_the_in_memory_model(tmp_path: Path) -> None:
    """Bit-identical (tolerance 0): the cache holds preprocess's own inputs and medians, and
    training reads them in the same batches, so every operation sees the same numbers."""
    torch.set_num_threads(1)
    sessions = small_sessions()[:3]
    memory = select_and_train(sessions, QUICK)
    cache = SessionCache(tmp_path)
    cached = cache.add_all(s for s in sessions)  # an iterable, read one session at a time
    assert cache.reused == 0
    assert all(isinstance(s.images_mm, np.memmap) for s in cached)
    disk = select_and_train(cached, QUICK, run=TrainRun(cache=cache))
    assert all(torch.equal(a, b) for a, b in zip(weights(memory), weights(disk), strict=True))
    assert disk.info['stage2_loss'] == memory.info['stage2_loss']
    written = files(tmp_path)
    assert sum(p.name.startswith('feat-') for p in written) == 3  # stage-2 features kept

    again = SessionCache(tmp_path)
    rerun = select_and_train(again.add_all(sessions), QUICK, run=TrainRun(cache=again))
    assert again.reused == 3
    assert files(tmp_path) == written  # everything reused, nothing rebuilt
    assert all(torch.equal(a, b) for a, b in zip(weights(memory), weights(rerun), strict=True))


def test_a_changed_session_or_preprocessing_rebuilds_its_entry(tmp_path: Path) -> None:
    a, b = small_sessions()[:2]
    first = SessionCache(tmp_path)
    first.add_all([a, b])
    changed = replace(a, weights_g=a.weights_g + 1.0)
    cache = SessionCache(tmp_path)
    cache.add_all([changed, b])
    assert cache.reused == 1
    assert cache.key(changed) != first.key(a)
    assert cache.key(b) == first.key(b)
    entry = tmp_path / 'sessions' / cache.key(b)
    x1, med1 = cache.inputs(b, ModelConfig())
    x2, med2 = cache.inputs(b, ModelConfig(depth_scale_mm=2 * ModelConfig().depth_scale_mm))
    assert len(list(entry.glob('x-*.npy'))) == 2  # one per preprocessing key
    assert torch.equal(med1, med2)
    np.testing.assert_allclose(x2[:, 1], x1[:, 1])  # the same valid mask
    assert not np.array_equal(x2[:, 0], x1[:, 0])


def test_the_feature_key_covers_every_weight_of_f() -> None:
    f = FeatureCNN(ModelConfig())
    before = module_key(f)
    with torch.no_grad():
        f.out.weight[7, 100] += 1e-3  # deep inside a tensor that repr would elide
    assert module_key(f) != before
