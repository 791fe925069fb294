"""Checkpoints: a weights-only round trip, and a clear refusal of wrong, damaged, hostile files."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from model_data import random_model, small_sessions

from trendid_ros.core.model import CheckpointError, GraspModel, TrainedTrend
from trendid_ros.core.model.grasp_model import readonly


def _model_with_sessions() -> GraspModel:
    model = random_model(seed=2)
    s = small_sessions()[0]
    states = np.random.default_rng(0).normal(size=(len(s), 2 * model.trend_dim))
    model.sessions = (TrainedTrend(s.name, readonly(s.times_s), readonly(states)),)
    model.info = {'seconds': 1.5, 'samples': 24.0}
    return model


def test_round_trip_is_exact_and_weights_only(tmp_path: Path) -> None:
    model = _model_with_sessions()
    path = tmp_path / 'model.pt'
    model.save(path)
    raw = torch.load(path, weights_only=True)  # loads without unpickling any code
    assert raw['format'] == 'trendid_ros.grasp_model'
    back = GraspModel.load(path)
    assert back.config == model.config
    for a, b in ((model.extractor, back.extractor), (model.head, back.head)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert np.array_equal(back.prior.cov, model.prior.cov)
    assert back.sessions[0].name == model.sessions[0].name
    assert np.array_equal(back.sessions[0].states, model.sessions[0].states)
    assert back.info == model.info
    images = small_sessions()[1].images_mm[:4]
    f = model.features(images)
    assert np.array_equal(back.features(images), f)
    z = back.sessions[0].states[:4, :2]
    assert np.array_equal(
        back.predict(f, z, [10.0, 30.0])[0], model.predict(f, z, [10.0, 30.0])[0]
    )


class _Payload:
    """A pickle that would run code when loaded by a full unpickler."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, (f'open({str(self.marker)!r}, "w").write("owned")',))


def _damaged(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f'{kind}.pt'
    good = tmp_path / 'good.pt'
    random_model().save(good)
    data = good.read_bytes()
    blob = torch.load(good, weights_only=True)
    if kind == 'truncated':
        path.write_bytes(data[: len(data) // 2])
    elif kind == 'garbage':
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == 'empty':
        path.write_bytes(b'')
    elif kind == 'hostile_pickle':
        with path.open('wb') as fh:
            pickle.dump(_Payload(tmp_path / 'owned'), fh)
    elif kind == 'hostile_torch':
        torch.save({'format': 'trendid_ros.grasp_model', 'x': _Payload(tmp_path / 'owned')}, path)
    elif kind == 'foreign':
        torch.save({'weights': torch.zeros(3)}, path)
    elif kind == 'version':
        torch.save({**blob, 'version': 99}, path)
    elif kind == 'config':
        torch.save({**blob, 'config': {**blob['config'], 'knots': 'many'}}, path)
    elif kind == 'shape':
        head = dict(blob['head'])
        key = next(iter(head))
        head[key] = torch.zeros(3, 3)
        torch.save({**blob, 'head': head}, path)
    elif kind == 'nan':
        torch.save(
            {**blob, 'feature_std': torch.full_like(blob['feature_std'], float('nan'))}, path
        )
    return path


@pytest.mark.parametrize(
    ('kind', 'message'),
    [
        ('truncated', 'not a readable weights-only torch file'),
        ('garbage', 'not a readable weights-only torch file'),
        ('empty', 'not a readable weights-only torch file'),
        ('hostile_pickle', 'not a readable weights-only torch file'),
        ('hostile_torch', 'not a readable weights-only torch file'),
        ('foreign', 'not a trendid_ros grasp model'),
        ('version', 'checkpoint version 99'),
        ('config', 'knots must be an int'),
        ('shape', 'does not fit the config'),
        ('nan', 'non-finite'),
    ],
)
def test_bad_files_raise_checkpoint_error(tmp_path: Path, kind: str, message: str) -> None:
    path = _damaged(tmp_path, kind)
    with pytest.raises(CheckpointError, match=message) as info:
        GraspModel.load(path)
    assert str(path) in str(info.value)
    assert not (tmp_path / 'owned').exists()  # the payload never ran


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match='no such file'):
        GraspModel.load(tmp_path / 'nope.pt')
