"""Self-describing checkpoints, read with ``torch.load(weights_only=True)`` only.

A checkpoint is a dict of plain values and tensors (nothing else is unpickled):

    format 'trendid_ros.grasp_model', version, package_version,
    config (ModelConfig.to_dict), extractor / head (state dicts),
    feature_mean, feature_std (Df,), prior_mean (2d,), prior_cov (2d, 2d),
    calibrations: [CellCalibration.to_dict] (the training sessions' distinct calibrations),
    sessions: [{name, times_s (n,), states (n, 2d), calibration (index into calibrations,
    -1: none)}] (trained Trend trajectories), info,
    selection: None, or how training picked the inputs (`selection.ModelSelection.to_dict`:
    rule, chosen, held_out, inner_sessions, shots, seconds, candidates [{inputs,
    cnn_noise_std, held_out_nll, held_out_mae_g, held_out_coverage90, val_nll2, rejected}]).

Version 1 (before footprint volumes) has no calibrations and no ``inputs`` in its config: it
loads as a model with inputs ``cnn``, which it is. A checkpoint without ``selection`` (older
version 2 files, or inputs given at training) loads with ``selection`` None.

Anything else (a missing, truncated or foreign file, a pickle with code in it, wrong shapes,
non-finite numbers) raises `CheckpointError` naming the file and the problem.
"""

from __future__ import annotations

import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from trendid_ros import __version__
from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.model.config import MODEL_INPUTS, ModelConfig
from trendid_ros.core.model.errors import CheckpointError, ModelConfigError
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.grasp_model import GraspModel, TrainedTrend, TrendPrior, readonly
from trendid_ros.core.model.head import WeightHead
from trendid_ros.core.model.selection import ModelSelection

FORMAT = 'trendid_ros.grasp_model'
"""Value of the ``format`` key."""
VERSION = 2
"""Checkpoint layout version this code writes."""
READS = (1, 2)
"""Checkpoint layout versions this code reads (module docstring)."""


def save_checkpoint(model: GraspModel, path: str | Path) -> None:
    """Write the model atomically (temporary file, then rename)."""
    path = Path(path)
    blob: dict[str, Any] = {
        'format': FORMAT,
        'version': VERSION,
        'package_version': __version__,
        'config': model.config.to_dict(),
        'extractor': model.extractor.state_dict(),
        'head': model.head.state_dict(),
        'feature_mean': model.feature_mean,
        'feature_std': model.feature_std,
        'prior_mean': torch.from_numpy(model.prior.mean.copy()),
        'prior_cov': torch.from_numpy(model.prior.cov.copy()),
        'calibrations': [c.to_dict() for c in model.calibrations],
        'sessions': [
            {
                'name': s.name,
                'times_s': torch.from_numpy(s.times_s.copy()),
                'states': torch.from_numpy(s.states.copy()),
                'calibration': _calibration_index(model, s),
            }
            for s in model.sessions
        ],
        'info': {k: float(v) for k, v in model.info.items()},
        'selection': None if model.selection is None else model.selection.to_dict(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.tmp{os.getpid()}')
    try:
        torch.save(blob, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _calibration_index(model: GraspModel, session: TrainedTrend) -> int:
    """Position of the session's calibration in the model's (-1: none)."""
    if session.calibration is None:
        return -1
    if session.calibration not in model.calibrations:
        raise CheckpointError(
            f"session {session.name}: its calibration is not among the model's calibrations"
        )
    return model.calibrations.index(session.calibration)


def load_checkpoint(path: str | Path) -> GraspModel:
    """Read and validate a checkpoint (module docstring); CheckpointError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'model checkpoint {path}: no such file')
    damage = _archive_damage(path)
    if damage is not None:
        raise CheckpointError(f'model checkpoint {path}: damaged file ({damage})')
    try:
        with warnings.catch_warnings():  # a foreign pickle's protocol warning is noise here
            warnings.simplefilter('ignore', UserWarning)
            blob = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # the unpickler raises many types; all mean "unusable file"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
        raise CheckpointError(
            f'model checkpoint {path}: not a readable weights-only torch file '
            f'({type(exc).__name__}: {first[:200]})'
        ) from exc
    try:
        return _from_blob(blob)
    except CheckpointError as exc:
        raise CheckpointError(f'model checkpoint {path}: {exc}') from exc


def _archive_damage(path: Path) -> str | None:
    """What is wrong with a zip checkpoint's members, None if their CRC-32s match (or no zip).

    torch.load does not check the CRCs, so without this a flipped bit in a weight loads silently.
    """
    if not zipfile.is_zipfile(path):
        return None  # not an archive: torch.load says why it cannot read it
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except Exception as exc:  # corrupt headers raise many types; all mean a damaged archive
        return f'unreadable archive: {type(exc).__name__}: {exc}'
    return None if bad is None else f'member {bad} fails its CRC-32 check'


def _tensor(blob: dict[str, Any], key: str, shape: tuple[int, ...]) -> torch.Tensor:
    value = blob.get(key)
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape:
        got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
        raise CheckpointError(f'{key} must be a tensor of shape {shape}, got {got}')
    if not bool(torch.isfinite(value).all()):
        raise CheckpointError(f'{key} holds non-finite values')
    return value.double()


def _from_blob(blob: object) -> GraspModel:
    if not isinstance(blob, dict) or blob.get('format') != FORMAT:
        raise CheckpointError(f'not a trendid_ros grasp model (no format {FORMAT!r})')
    version = blob.get('version')
    if isinstance(version, bool) or version not in READS:
        raise CheckpointError(
            f'checkpoint version {version!r}, this trendid_ros reads {list(READS)}'
        )
    raw_cfg = blob.get('config')
    if version == 1 and isinstance(raw_cfg, dict):
        raw_cfg = {**raw_cfg, 'inputs': 'cnn'}  # before volumes: the CNN's features only
    try:
        cfg = ModelConfig.from_dict(raw_cfg)
    except (ModelConfigError, TypeError) as exc:
        raise CheckpointError(f'bad model config: {exc}') from exc
    if cfg.inputs not in MODEL_INPUTS:
        raise CheckpointError(f'config inputs {cfg.inputs!r}: a model has one of {MODEL_INPUTS}')
    df, d = cfg.feature_size, cfg.trend_dim
    extractor, head = FeatureCNN(cfg), WeightHead(cfg, df + d)
    for name, module in (('extractor', extractor), ('head', head)):
        state = blob.get(name)
        if not isinstance(state, dict):
            raise CheckpointError(f'{name} state dict missing')
        try:
            module.load_state_dict(state, strict=True)
        except (RuntimeError, TypeError, KeyError) as exc:
            raise CheckpointError(f'{name} does not fit the config: {exc}') from exc
        for key, value in module.state_dict().items():
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                raise CheckpointError(f'{name}.{key} holds non-finite values')
    std = _tensor(blob, 'feature_std', (df,))
    if not bool((std > 0).all()):
        raise CheckpointError('feature_std must be positive')
    prior = TrendPrior(
        readonly(_tensor(blob, 'prior_mean', (2 * d,)).numpy()),
        readonly(_tensor(blob, 'prior_cov', (2 * d, 2 * d)).numpy()),
    )
    info = blob.get('info', {})
    if not isinstance(info, dict) or not all(
        isinstance(k, str) and isinstance(v, float | int) for k, v in info.items()
    ):
        raise CheckpointError('info must map names to numbers')
    calibrations = _calibrations(blob.get('calibrations', [] if version == 1 else None))
    selection = _selection(blob.get('selection'), cfg)
    return GraspModel(
        cfg,
        extractor,
        head,
        _tensor(blob, 'feature_mean', (df,)),
        std,
        prior,
        _sessions(blob.get('sessions'), d, calibrations),
        {k: float(v) for k, v in info.items()},
        calibrations,
        selection,
    )


def _selection(raw: object, cfg: ModelConfig) -> ModelSelection | None:
    if raw is None:
        return None
    try:
        selection = ModelSelection.from_dict(raw)
    except ModelConfigError as exc:
        raise CheckpointError(str(exc)) from exc
    if selection.picked.inputs != cfg.inputs:
        raise CheckpointError(
            f'selection chose inputs {selection.picked.inputs!r}, the config has {cfg.inputs!r}'
        )
    return selection


def _calibrations(raw: object) -> tuple[CellCalibration, ...]:
    if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw):
        raise CheckpointError('calibrations must be a list of calibration dicts')
    try:
        return tuple(
            CellCalibration.from_dict(c, where=f'calibrations[{k}]') for k, c in enumerate(raw)
        )
    except CalibrationError as exc:
        raise CheckpointError(str(exc)) from exc


def _sessions(
    raw: object, d: int, calibrations: tuple[CellCalibration, ...]
) -> tuple[TrainedTrend, ...]:
    if not isinstance(raw, list):
        raise CheckpointError('sessions must be a list')
    out = []
    for k, item in enumerate(raw):
        if not isinstance(item, dict) or not isinstance(item.get('name'), str):
            raise CheckpointError(f'sessions[{k}] must be a dict with a name')
        times = item.get('times_s')
        n = len(times) if isinstance(times, torch.Tensor) and times.ndim == 1 else -1
        if n < 1:
            raise CheckpointError(f'sessions[{k}].times_s must be a 1-D tensor')
        cal = item.get('calibration', -1)
        if isinstance(cal, bool) or not isinstance(cal, int) or not -1 <= cal < len(calibrations):
            raise CheckpointError(
                f'sessions[{k}].calibration must be -1 or an index into the '
                f'{len(calibrations)} calibrations, got {cal!r}'
            )
        out.append(
            TrainedTrend(
                item['name'],
                readonly(_tensor(item, 'times_s', (n,)).numpy()),
                readonly(_tensor(item, 'states', (n, 2 * d)).numpy()),
                calibrations[cal] if cal >= 0 else None,
            )
        )
    return tuple(out)
