"""The shipped models load with the current code, match models/README.md, and the demo's
fallback trains what is missing."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import REPO
from trendid_ros.core.model import GraspModel
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo.config import DemoError
from trendid_ros.demo.models import (
    SHIPPED_NO_TREND,
    SHIPPED_TREND,
    demo_models,
    same_extractor,
)


def test_shipped_models_load_and_predict_with_the_current_code() -> None:
    assert SHIPPED_TREND == REPO / 'models' / 'default.pt'
    trend, base = GraspModel.load(SHIPPED_TREND), GraspModel.load(SHIPPED_NO_TREND)
    assert trend.trend_dim == 2 and base.trend_dim == 0
    assert same_extractor(trend, base)  # no_trend.pt was trained on default.pt's F
    for model in (trend, base):
        assert model.info['samples'] == 900 and model.info['sessions'] == 20  # trendid train --sim
    assert len(trend.sessions) == 20 and trend.sessions[0].states.shape == (45, 4)
    # a trained model, not a random one: on 30 images of an unseen cell at 9 depths each, its
    # error to the physics' expected weight is well below that of the best constant guess
    cell = SimCell(SimConfig(), 'f1', 'green_onion', 90_000)
    calibration = SimConfig().calibration('f1')  # the model sees footprint volumes
    depths = np.linspace(trend.config.depth_min_mm, trend.config.depth_max_mm, 9)
    images, truth = [], []
    for _ in range(30):
        image, _ = cell.observe()
        images.append(image)
        truth.append(cell.expected_weight(depths))
        cell.grasp(30.0)
    expected = np.stack(truth)
    constant_mae = np.mean(np.abs(expected - expected.mean()))
    for model in (trend, base):
        mu, sigma = model.predict(model.features(np.stack(images), calibration), None, depths)
        assert mu.shape == sigma.shape == (30, 9)
        assert np.all(np.isfinite(mu)) and np.all(sigma > 0)
        assert np.mean(np.abs(mu - expected)) < 0.6 * constant_mae


def _recipe(target: str) -> list[str]:
    """The command lines of a Makefile target, $(BIN) expanded as the Makefile sets it."""
    text = (REPO / 'Makefile').read_text()
    body = re.search(rf'^{target}:.*\n((?:\t.*\n)+)', text, re.M)
    assert body is not None, f'no {target} target in the Makefile'
    return [line.strip().replace('$(BIN)', '.venv/bin') for line in body.group(1).splitlines()]


def test_models_readme_says_the_exact_commands_of_make_model() -> None:
    commands = _recipe('model')
    assert len(commands) == 2 and all(' train --sim ' in c for c in commands)
    readme = (REPO / 'models' / 'README.md').read_text()
    assert 'make model' in readme
    for command in commands:
        assert command in readme, command


def test_demo_uses_the_shipped_models_without_training(tmp_path: Path) -> None:
    lines: list[str] = []
    models = demo_models(tmp_path, lines.append)
    assert (models.trend_path, models.no_trend_path) == (SHIPPED_TREND, SHIPPED_NO_TREND)
    assert lines == [] and list(tmp_path.iterdir()) == []


def test_a_damaged_model_is_refused_with_its_name(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.pt'
    bad.write_bytes(b'not a checkpoint')
    with pytest.raises(DemoError, match=r'--model .*bad\.pt: does not load'):
        demo_models(tmp_path, print, trend_path=bad)
    with pytest.raises(DemoError, match=r'--no-trend-model .*default\.pt: has trend_dim 2'):
        demo_models(tmp_path, print, no_trend_path=SHIPPED_TREND)


@pytest.mark.slow
def test_a_no_trend_model_for_another_trend_model_is_retrained(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    other = GraspModel.load(SHIPPED_TREND)
    with torch.no_grad():
        next(other.extractor.parameters()).add_(0.01)  # another F
    other.save(tmp_path / 'other.pt')
    other = GraspModel.load(tmp_path / 'other.pt')
    lines: list[str] = []
    models = demo_models(tmp_path / 'out', lines.append, trend_path=tmp_path / 'other.pt')
    assert models.no_trend_path == tmp_path / 'out' / 'no_trend_model.pt'
    assert any('its F differs' in line for line in lines), lines
    assert 'train' in capfd.readouterr().err  # the progress bar
    base = GraspModel.load(models.no_trend_path)
    assert base.trend_dim == 0 and same_extractor(base, other)
    again = demo_models(tmp_path / 'out', lines.append, trend_path=tmp_path / 'other.pt')
    assert again.no_trend_path == models.no_trend_path  # the cached one, not trained again
