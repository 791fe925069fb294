"""The demo's two checkpoints: the shipped ones when they load, else freshly trained ones.

``models/default.pt`` (the Trend model) and ``models/no_trend.pt`` (trend_dim 0 on the same
frozen F, as ``trendid evaluate`` builds its no_trend baseline) are what ``make model``
writes (models/README.md). A checkpoint is used when it loads with this code and has the
right Trend dimension; the no-Trend one must also share the Trend model's F (else it was made
for another Trend model). Otherwise the model is trained exactly as ``trendid train --sim``
with its defaults trains it (with a progress bar) and cached in the output directory.

On a MuJoCo world (``trendid demo --world``) the shipped checkpoints are the closed-form
simulator's (other regions, depths and calibration: the node refuses them there), so the
models are trained on the world's own data set (`core.world.generate_world_dataset`, cached
per world digest with ``--cache``) and cached as ``*_world_<name>_<digest>.pt``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from trendid_ros.core.model import GraspModel, ModelError, TrainConfig, select_and_train
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.demo.config import DemoError

if TYPE_CHECKING:
    from trendid_ros.core.world import WorldConfig

SHIPPED_DIR = Path(__file__).resolve().parents[2] / 'models'
"""``models/`` of the source tree (what ``make demo`` runs from)."""
SHIPPED_TREND = SHIPPED_DIR / 'default.pt'
"""The shipped Trend model."""
SHIPPED_NO_TREND = SHIPPED_DIR / 'no_trend.pt'
"""The shipped no-Trend model (same F as the shipped Trend model)."""


@dataclass(frozen=True)
class DemoModels:
    """The checkpoints the two nodes load, and the Trend model itself (for the figures)."""

    trend_path: Path
    """Checkpoint of the Trend model."""
    no_trend_path: Path
    """Checkpoint of the no-Trend model."""
    trend: GraspModel
    """The Trend model, loaded."""


def _try_load(path: Path, trend: bool) -> tuple[GraspModel | None, str]:
    """The model at ``path`` if it loads and has (``trend``) or lacks a Trend; else why not."""
    if not path.is_file():
        return None, 'not found'
    try:
        model = GraspModel.load(path)
    except (ModelError, OSError) as e:
        return None, f'does not load with this code ({e})'
    if trend != (model.trend_dim > 0):
        return None, f'has trend_dim {model.trend_dim}'
    return model, ''


def same_extractor(a: GraspModel, b: GraspModel) -> bool:
    """True if both models have the same F (weights and feature normalisation)."""
    sa, sb = a.extractor.state_dict(), b.extractor.state_dict()
    return (
        sa.keys() == sb.keys()
        and all(torch.equal(sa[k], sb[k]) for k in sa)
        and torch.equal(a.feature_mean, b.feature_mean)
        and torch.equal(a.feature_std, b.feature_std)
    )


class _Sessions:
    """The training data, generated on first use only (default: the simulator's default)."""

    def __init__(self, load: Callable[[], list[Session]] | None = None) -> None:
        self._load = load or (lambda: generate_dataset(SimConfig()))
        self._sessions: list[Session] | None = None

    def get(self) -> list[Session]:
        if self._sessions is None:
            self._sessions = self._load()
        return self._sessions


def world_sessions(
    world: WorldConfig, jobs: int = 1, cache: Path | None = None
) -> Callable[[], list[Session]]:
    """The world's data set (its ``session`` section), ``jobs`` processes, cached in ``cache``."""

    def load() -> list[Session]:
        from trendid_ros.core.world import generate_world_dataset

        return generate_world_dataset(world, jobs, cache)

    return load


def _train(
    out: Path, data: _Sessions, base: GraspModel | None, log: Callable[[str], None]
) -> GraspModel:
    """`trendid train --sim` with its defaults (``base``: ``--trend-dim 0 --base``)."""
    what = 'the Trend model' if base is None else 'the no-Trend model on its F'
    log(f'training {what} into {out} (as make model does) ...')
    tc = TrainConfig()
    if base is not None:
        tc = replace(tc, model=replace(tc.model, trend_dim=0))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small nets: 1 thread beats 2 on a busy 2-core machine
    try:
        model = select_and_train(data.get(), tc, base=base, progress=True)
    finally:
        torch.set_num_threads(threads)
    try:
        model.save(out)
    except (ModelError, OSError) as e:
        raise DemoError(f'cannot write {out}: {e}') from e
    return model


def _first_usable(
    paths: tuple[Path, ...],
    trend: bool,
    log: Callable[[str], None],
    base_of: GraspModel | None = None,
) -> tuple[Path, GraspModel] | None:
    """The first checkpoint that is usable; why the shipped one or an existing file is not."""
    for path in paths:
        model, why = _try_load(path, trend)
        if model is not None and base_of is not None and not same_extractor(model, base_of):
            model, why = None, 'made for another Trend model (its F differs)'
        if model is not None:
            return path, model
        if path.parent == SHIPPED_DIR:
            log(f'{path}: {why} (make model regenerates it)')
        elif path.is_file():
            log(f'{path}: {why}')
    return None


def _suffix(world: WorldConfig | None) -> str:
    """The cached checkpoints' name suffix: '' (simulator) or ``_world_<name>_<digest>``."""
    return '' if world is None else f'_world_{world.name}_{world.digest[:8]}'


def trend_model(
    out: Path,
    log: Callable[[str], None],
    trend_path: Path | None = None,
    data: _Sessions | None = None,
    world: WorldConfig | None = None,
) -> tuple[Path, GraspModel]:
    """The given, shipped, cached or freshly trained Trend checkpoint, and the model.

    ``world``: not the shipped one; cached and trained on ``data`` (the world's sessions).
    """
    if trend_path is not None:
        trend, why = _try_load(trend_path, trend=True)
        if trend is None:
            raise DemoError(f'--model {trend_path}: {why}')
        return trend_path, trend
    cached = out / f'trend_model{_suffix(world)}.pt'
    shipped = (SHIPPED_TREND,) if world is None else ()
    found = _first_usable((*shipped, cached), True, log)
    if found is not None:
        return found
    return cached, _train(cached, data or _Sessions(), None, log)


def demo_models(
    out: Path,
    log: Callable[[str], None],
    trend_path: Path | None = None,
    no_trend_path: Path | None = None,
    world: WorldConfig | None = None,
    load: Callable[[], list[Session]] | None = None,
) -> DemoModels:
    """Given, shipped, cached or freshly trained checkpoints (module docstring).

    On a ``world``, ``load`` gives its training sessions (`world_sessions`).
    """
    data = _Sessions(load)
    trend_path, trend = trend_model(out, log, trend_path, data, world)
    if no_trend_path is not None:
        base, why = _try_load(no_trend_path, trend=False)
        if base is None:
            raise DemoError(f'--no-trend-model {no_trend_path}: {why}')
        return DemoModels(trend_path, no_trend_path, trend)
    cached = out / f'no_trend_model{_suffix(world)}.pt'
    shipped = (SHIPPED_NO_TREND,) if world is None else ()
    found_base = _first_usable((*shipped, cached), False, log, base_of=trend)
    if found_base is None:
        _train(cached, data, trend, log)
        return DemoModels(trend_path, cached, trend)
    return DemoModels(trend_path, found_base[0], trend)
