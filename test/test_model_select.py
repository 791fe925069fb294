"""Inputs ``auto``: picked on held-out training sessions by the stated rule, and recorded."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import torch
from model_data import TRAIN_SESSIONS, small_sessions

from trendid_ros.core.model import GraspModel, ModelConfig, TrainConfig, select_and_train
from trendid_ros.core.model.checkpoint import load_checkpoint, save_checkpoint
from trendid_ros.core.model.errors import CheckpointError, ModelConfigError
from trendid_ros.core.model.select_inputs import unpickable
from trendid_ros.core.model.selection import RULE, SelectionConfig, inner_split
from trendid_ros.evaluation.adapters import FeatureCache, TrendAdapter
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.prequential import Predictions, run_prequential
from trendid_ros.evaluation.tuning import inner_split as tuning_inner_split

SELECT = SelectionConfig(inputs=('volume', 'both'), cnn_noise=(0.0, 1.0))
"""Three candidates: volume, both without and with noise on the CNN features."""
AUTO = TrainConfig(stage1_epochs=4, stage2_epochs=100, seed=5, selection=SELECT)
"""Short training, inputs auto (TrainConfig's default)."""


def _train() -> list:
    return list(small_sessions()[:TRAIN_SESSIONS])


@lru_cache(maxsize=1)
def _selected() -> GraspModel:
    torch.set_num_threads(1)
    return select_and_train(_train(), AUTO)


def _fixed(inputs: str, noise: float) -> TrainConfig:
    return replace(AUTO, model=replace(AUTO.model, inputs=inputs), cnn_noise_std=noise)


def _online_nll(model: GraspModel, sessions: list) -> float:
    """The evaluation's own `trend` protocol (TrendAdapter, prequential at M = 5), pooled."""
    cache = FeatureCache(model)
    parts = []
    for s in sessions:
        cache.prefetch(s.images_mm, s.calibration)
        adapter = TrendAdapter(cache, EvalConfig().tracker)
        parts.append(run_prequential(lambda _u, a=adapter: a, s, SELECT.shots))
    return Predictions.concat(parts).scores().nll


def test_auto_is_the_training_default_and_no_model_layout() -> None:
    assert TrainConfig().model.inputs == 'auto'
    assert TrainConfig().selection.candidates()[0] == ('volume', 0.0)
    with pytest.raises(ModelConfigError, match="inputs 'auto' is a training request"):
        _ = ModelConfig(inputs='auto').feature_size
    with pytest.raises(ModelConfigError, match='not among'):
        SelectionConfig(inputs=('auto',))


@pytest.mark.slow
def test_the_pick_has_the_lowest_held_out_online_nll_and_is_trained_on_all() -> None:
    # Every candidate is retrained here on the inner sessions alone and scored with the
    # evaluation's prequential `trend` protocol (not the selection's own scorer): the recorded
    # scores are those (1e-9), the pick is their argmin, and the model is the pick trained on
    # all training sessions (bit-identical to training it directly).
    train = _train()
    model = _selected()
    sel = model.selection
    assert sel is not None and sel.rule == RULE and sel.shots == 5
    inner_idx, held_idx = inner_split(len(train), 1, AUTO.seed)  # round(0.2 x 6) = 1
    held = [train[i] for i in held_idx]
    assert sel.held_out == tuple(s.name for s in held) and sel.inner_sessions == 5
    nll = []
    for cand, (inputs, noise) in zip(sel.candidates, SELECT.candidates(), strict=True):
        assert (cand.inputs, cand.cnn_noise_std) == (inputs, noise)
        alone = select_and_train([train[i] for i in inner_idx], _fixed(inputs, noise))
        nll.append(_online_nll(alone, held))
        assert cand.held_out_nll == pytest.approx(nll[-1], abs=1e-9), (inputs, noise)
        assert cand.val_nll2 == pytest.approx(alone.info['stage2_val_nll2'], abs=1e-9)
    assert sel.chosen == int(np.argmin(nll))
    pick = sel.picked
    assert model.config.inputs == pick.inputs
    assert model.info['cnn_noise_std'] == pick.cnn_noise_std
    direct = select_and_train(train, _fixed(pick.inputs, pick.cnn_noise_std))
    heads = model.head.state_dict().values(), direct.head.state_dict().values()
    for a, b in zip(*heads, strict=True):
        assert torch.equal(a, b)
    assert model.info['seconds'] > model.info['selection_seconds'] > 0


@pytest.mark.slow
def test_the_checkpoint_records_the_selection(tmp_path: Path) -> None:
    model = _selected()
    assert model.selection is not None
    path = tmp_path / 'auto.pt'
    save_checkpoint(model, path)
    back = load_checkpoint(path)
    assert back.selection == model.selection
    assert back.config.inputs == model.selection.picked.inputs
    assert back.selection is not None and 'selected inputs' in back.selection.summary()
    blob = torch.load(path, weights_only=True)
    other = 'both' if model.config.inputs == 'volume' else 'volume'
    wrong = next(k for k, c in enumerate(blob['selection']['candidates']) if c['inputs'] == other)
    for key, value, message in (
        ('chosen', wrong, 'selection chose inputs'),
        ('chosen', 7, 'not one of 3 candidates'),
        ('held_out', 'f1', 'held_out must be a list'),
    ):
        bad = {**blob, 'selection': {**blob['selection'], key: value}}
        torch.save(bad, tmp_path / 'bad.pt')
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(tmp_path / 'bad.pt')
    torch.save({k: v for k, v in blob.items() if k != 'selection'}, tmp_path / 'given.pt')
    assert load_checkpoint(tmp_path / 'given.pt').selection is None  # older files, inputs given


@pytest.mark.slow
def test_a_model_over_a_selected_base_is_trained_as_the_base() -> None:
    base = _selected()
    flat = select_and_train(
        _train(), replace(AUTO, model=replace(AUTO.model, trend_dim=0)), base=base
    )
    assert flat.config.inputs == base.config.inputs and flat.selection is None
    assert flat.info['cnn_noise_std'] == base.info['cnn_noise_std']
    assert AUTO.trained_as(base).model.inputs == base.config.inputs


def test_the_held_out_sessions_are_the_competitors_inner_split() -> None:
    for n, seed in ((6, 5), (18, 0), (18, 1002), (40, 3)):
        k = SelectionConfig().held_out(n)
        assert inner_split(n, k, seed) == tuning_inner_split(n, k, seed)
    assert SelectionConfig().held_out(18) == EvalConfig().tune_unseen == 4


def test_auto_falls_back_where_it_cannot_pick_and_says_why() -> None:
    # Too few sessions to hold any out: the layout with the fewest parameters; a session
    # without a calibration: the only layout that needs none. Neither is a selection.
    a, b, c = small_sessions()[:3]
    inputs, why = unpickable([a, b], AUTO.selection) or ('', '')
    assert inputs == 'volume' and 'hold out 1 of 2 training sessions' in why
    bare = replace(b, calibration=None)
    inputs, why = unpickable([a, bare, c], AUTO.selection) or ('', '')
    assert inputs == 'cnn' and f'session {bare.name} has no cell calibration' in why
    assert unpickable([a, b, c], AUTO.selection) is None
    short = replace(AUTO, stage1_epochs=1, stage2_epochs=10)
    two = select_and_train([a, b], short)
    assert (two.config.inputs, two.selection) == ('volume', None)
    assert select_and_train([a, bare, c], short).config.inputs == 'cnn'


def test_cnn_noise_leaves_a_model_without_cnn_unchanged() -> None:
    # the noise is on F(x) only: a volume model draws none, so the weights are bit-identical
    train = _train()[:3]
    short = {'stage1_epochs': 1, 'stage2_epochs': 20}
    plain = select_and_train(train, replace(_fixed('volume', 0.0), **short))
    noisy = select_and_train(train, replace(_fixed('volume', 1.0), **short))
    pairs = zip(plain.head.state_dict().values(), noisy.head.state_dict().values(), strict=True)
    for a, b in pairs:
        assert torch.equal(a, b)
    assert noisy.info['cnn_noise_std'] == 0.0
