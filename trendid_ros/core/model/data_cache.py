"""Keyed on-disk cache of what training needs per session, read back as memory maps.

Layout under the cache root (every file a plain ``.npy``, every entry written to a temporary
name and renamed into place, so a killed writer leaves no half entry)::

    sessions/<K_s>/meta.json           name, facts, calibration, grasps, image shape
    sessions/<K_s>/images.npy          (N, H, W) float32 depth images, mm (NaN = invalid)
    sessions/<K_s>/depths.npy ...      depths_mm, weights_g, times_s (float64)
    sessions/<K_s>/levels.npy          (N,) median of each whole image (`train_data.units`)
    sessions/<K_s>/x-<K_p>.npy         (N, 2, S, S) network inputs (`preprocess`)
    sessions/<K_s>/med-<K_p>.npy       (N,) surface medians m (level = (m - ref) / scale)
    sessions/<K_s>/vol-<K_v>.npy       (N, 2K) footprint volumes mm^3 at the knots
    sessions/<K_s>/feat-<K_f>.npy      (N, Df) raw stage-2 features under a frozen F

K_s = sha256 of the format version, the session's name, facts, calibration and arrays (so a
changed session is a new entry and an unchanged one is reused); K_p of the preprocessing
fields that the network input depends on (``depth_scale_mm``, ``surface_patch``,
``input_px``: x does not depend on ``level_ref_mm``, which only sets the level of m and
replaces m where an image has no valid pixel, whose x is 0); K_v of the knot depths; K_f of
F's weights and the whole model config. Sessions read from the cache hold their images as a
read-only memory map: training pages them in per batch (`GraspImages`) instead of holding
one array of every image.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.model.inputs import knot_depths, raw_volumes
from trendid_ros.core.model.preprocess import surface_input
from trendid_ros.core.session import FloatArray, Session

FORMAT = 1
"""Version of the cache layout and of the code that fills it (part of every key)."""

CHUNK = 256
"""Images preprocessed at a time while an entry is filled."""

_ARRAYS = ('depths_mm', 'weights_g', 'times_s')


def _digest(*parts: object) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f'{a.dtype.str}{a.shape}'.encode())
            h.update(a.tobytes())
        elif isinstance(p, torch.Tensor):
            h.update(_digest(p.detach().cpu().numpy()).encode())
        else:
            h.update(json.dumps(p, sort_keys=True, default=repr).encode())
        h.update(b'|')
    return h.hexdigest()[:32]


def session_key(s: Session) -> str:
    """K_s: the session's content (name, facts, calibration, images, depths, weights, times)."""
    cal = s.calibration.to_dict() if s.calibration is not None else None
    return _digest(
        FORMAT,
        s.name,
        s.facts,
        cal,
        np.asarray(s.images_mm, dtype=np.float32),
        *(np.asarray(getattr(s, a), dtype=np.float64) for a in _ARRAYS),
    )


def module_key(module: torch.nn.Module) -> str:
    """Hash of a module's state (parameters and buffers)."""
    return _digest(*[part for k, v in module.state_dict().items() for part in (k, v)])


def image_levels(images_mm: npt.ArrayLike) -> FloatArray:
    """(N,) median of each image's valid pixels, NaN where none (`train_data.units`)."""
    a = np.asarray(images_mm)
    out: FloatArray = np.nanmedian(a.reshape(len(a), -1), axis=1)
    return out


def _save(path: Path, array: npt.ArrayLike) -> None:
    """np.save to a temporary file beside ``path``, then rename (atomic)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix='.tmp')
    try:
        with os.fdopen(fd, 'wb') as f:
            np.save(f, np.asarray(array))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class SessionCache:
    """The cache under ``root`` (module docstring) and the sessions of this run in it."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.reused = 0
        """Sessions found in the cache by `add` (the others were written)."""
        self._keys: dict[str, str] = {}
        try:
            (self.root / 'sessions').mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ModelInputError(f'cache directory {self.root}: {err}') from err

    def _dir(self, s: Session) -> Path:
        key = self._keys.get(s.name)
        if key is None:
            raise ModelInputError(f'session {s.name} is not in the cache {self.root}')
        return self.root / 'sessions' / key

    def key(self, s: Session) -> str:
        """K_s of a session added to the cache."""
        return self._dir(s).name

    def add(self, s: Session) -> Session:
        """Write the session's entry unless its key is there; the session read back from it."""
        if s.name in self._keys:
            raise ModelInputError(f'two training sessions are named {s.name}')
        key = session_key(s)
        entry = self.root / 'sessions' / key
        if (entry / 'meta.json').is_file():
            self.reused += 1
        else:
            tmp = Path(tempfile.mkdtemp(dir=entry.parent, prefix=f'.{key}.'))
            try:
                np.save(tmp / 'images.npy', np.asarray(s.images_mm, dtype=np.float32))
                for a in _ARRAYS:
                    np.save(tmp / f'{a}.npy', np.asarray(getattr(s, a), dtype=np.float64))
                np.save(tmp / 'levels.npy', image_levels(s.images_mm))
                meta = {
                    'format': FORMAT,
                    'name': s.name,
                    'facts': s.facts,
                    'calibration': s.calibration.to_dict() if s.calibration else None,
                }
                (tmp / 'meta.json').write_text(json.dumps(meta, sort_keys=True))
                try:
                    tmp.rename(entry)
                except OSError:  # another process wrote the same entry first
                    if not (entry / 'meta.json').is_file():
                        raise
                    shutil.rmtree(tmp)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        self._keys[s.name] = key
        return self._read(entry)

    def add_all(self, sessions: Iterable[Session]) -> list[Session]:
        """`add` each session as it comes (one in memory at a time); those read back."""
        return [self.add(s) for s in sessions]

    def open(self, keys: Sequence[str]) -> list[Session]:
        """The sessions of entries written before (by `add`, e.g. another process's)."""
        out = []
        for key in keys:
            entry = self.root / 'sessions' / key
            if not (entry / 'meta.json').is_file():
                raise ModelInputError(f'cache {self.root}: no entry {key}')
            s = self._read(entry)
            self._keys[s.name] = key
            out.append(s)
        return out

    @staticmethod
    def _read(entry: Path) -> Session:
        meta = json.loads((entry / 'meta.json').read_text())
        cal = meta['calibration']
        return Session(
            meta['name'],
            np.load(entry / 'images.npy', mmap_mode='r'),
            np.load(entry / 'depths_mm.npy'),
            np.load(entry / 'weights_g.npy'),
            np.load(entry / 'times_s.npy'),
            facts=dict(meta['facts']),
            calibration=CellCalibration.from_dict(cal) if cal is not None else None,
        )

    def _derived(self, path: Path, make: Callable[[], npt.ArrayLike]) -> np.ndarray[Any, Any]:
        if not path.is_file():
            _save(path, make())
        out: np.ndarray[Any, Any] = np.load(path, mmap_mode='r')
        return out

    def levels(self, s: Session) -> FloatArray:
        """(N,) `image_levels` of the session's images."""
        out: FloatArray = np.array(np.load(self._dir(s) / 'levels.npy'))
        return out

    def inputs(self, s: Session, cfg: ModelConfig) -> tuple[np.ndarray[Any, Any], torch.Tensor]:
        """(N, 2, S, S) network inputs (memory map) and (N,) surface medians m of a session."""
        key = _digest(FORMAT, cfg.depth_scale_mm, cfg.surface_patch, cfg.input_px)
        entry = self._dir(s)

        def make() -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
            xs, meds = [], []
            for k in range(0, len(s), CHUNK):
                x, med = surface_input(s.images_mm[k : k + CHUNK], cfg)
                xs.append(x.numpy())
                meds.append(med.numpy())
            return np.concatenate(xs), np.concatenate(meds)

        if not (entry / f'x-{key}.npy').is_file() or not (entry / f'med-{key}.npy').is_file():
            x, med = make()
            _save(entry / f'med-{key}.npy', med)
            _save(entry / f'x-{key}.npy', x)
        return (
            np.load(entry / f'x-{key}.npy', mmap_mode='r'),
            torch.from_numpy(np.array(np.load(entry / f'med-{key}.npy'))),
        )

    def volumes(self, s: Session, cfg: ModelConfig) -> FloatArray:
        """(N, 2K) `raw_volumes` of the session's images with its calibration."""
        assert s.calibration is not None
        cal = s.calibration
        key = _digest(FORMAT, knot_depths(cfg))
        out: FloatArray = np.array(
            self._derived(
                self._dir(s) / f'vol-{key}.npy', lambda: raw_volumes(s.images_mm, cal, cfg)
            )
        )
        return out

    def features(
        self,
        sessions: Sequence[Session],
        extractor: torch.nn.Module,
        cfg: ModelConfig,
        make: Callable[[], torch.Tensor],
    ) -> torch.Tensor:
        """(T, Df) raw features of the sessions' grasps under the frozen F ``extractor``.

        Read from the cache where every session has them (K_f), else ``make()`` computes
        them all and each session's are written.
        """
        key = _digest(FORMAT, module_key(extractor), repr(cfg))
        paths = [self._dir(s) / f'feat-{key}.npy' for s in sessions]
        if all(p.is_file() for p in paths):
            return torch.cat([torch.from_numpy(np.array(np.load(p))) for p in paths])
        out = make()
        for p, part in zip(paths, torch.split(out, [len(s) for s in sessions]), strict=True):
            _save(p, part.numpy())
        return out


class GraspImages(torch.utils.data.Dataset[torch.Tensor]):
    """Network inputs of every grasp of the sessions, in order, from their memory maps.

    Item i is grasp i of the concatenation (as `train_data.TrainData.x`); `batches` reads the
    index batches it is given through a DataLoader (in this process: the order is the
    training's own).
    """

    def __init__(self, parts: list[np.ndarray[Any, Any]]) -> None:
        self.parts = parts
        self.starts = np.cumsum([0] + [len(p) for p in parts])

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, i: int) -> torch.Tensor:
        k = int(np.searchsorted(self.starts, i, side='right')) - 1
        return torch.from_numpy(np.array(self.parts[k][i - self.starts[k]]))

    def batches(self, idx: list[torch.Tensor]) -> Iterable[torch.Tensor]:
        """(B, 2, S, S) inputs of each index batch, in order."""
        return torch.utils.data.DataLoader(
            self,
            batch_sampler=[b.tolist() for b in idx],
            collate_fn=torch.stack,
        )
