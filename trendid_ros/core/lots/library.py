"""The library of past lots: `LotRecord`, `LotLibrary` (crash-safe JSON file), seeds.

A lot's record holds its facts and Trend states; the library belongs to one model (records of
another `model_fingerprint` are dropped on load) and leaves the cell calibration out on
purpose. The file (``lots.json``), its fingerprint and its crash-safe `save` (``.tmp``, fsync,
rename, fsync of the folder): docs/INTERFACE.md ("Lot library file").
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.session import FloatArray

LIBRARY_NAME = 'lots.json'
"""File name of the library inside the node's state_dir."""
FORMAT = 'trendid_lots'
VERSION = 1
SOURCES = ('training', 'local', 'fleet')
"""Where a record comes from: a training session, this cell, another cell."""


class LotLibraryError(ValueError):
    """A library file or record is unusable (the message names the file, record and field)."""


def model_fingerprint(model: GraspModel) -> str:
    """Hex SHA-256 of the model's config, weights, normalisation, prior and trajectories.

    Equal for the same checkpoint loaded anywhere (it hashes the stored float32/float64
    bytes, never anything recomputed).
    """
    h = hashlib.sha256()
    h.update(repr(model.config).encode())
    for module in (model.extractor, model.head):
        for name, t in sorted(module.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    for t in (model.feature_mean, model.feature_std):
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    for a in (model.prior.mean, model.prior.cov):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    for s in model.sessions:
        h.update(s.name.encode())
        h.update(np.ascontiguousarray(s.times_s, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(s.states, dtype=np.float64).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class LotRecord:
    """One finished lot: its facts and Trend states (read-only arrays)."""

    lot_id: str
    """Unique across cells, e.g. ``<cell>:<t_start_s>``; ``training:<session>`` for seeds."""
    material: str
    """Material name; '' when unknown."""
    cell: str
    """The cell (node namespace / name) that closed it; 'training' for seeds."""
    t_start_s: float
    """Stamp of its first weighed grasp, s."""
    t_end_s: float
    """Stamp of its last weighed grasp, s."""
    grasps: int
    """Weighed grasps in the lot."""
    start_state: FloatArray
    """(2d,) smoothed Z = [z; zdot] at its first grasp (what a recurring lot starts from)."""
    final_state: FloatArray
    """(2d,) Z at its last grasp."""
    final_cov: FloatArray
    """(2d, 2d) covariance of final_state (training seeds: the population covariance)."""
    model_fingerprint: str
    """`model_fingerprint` of the model whose Trend space the states are in."""
    source: str
    """'training' | 'local' | 'fleet'."""
    batch: str = ''
    """The supplier's lot or batch code the lot was announced with ('' when unknown): a
    lot announced with the same code starts from this record."""

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (floats round-trip exactly)."""
        return {
            'lot_id': self.lot_id,
            'material': self.material,
            'cell': self.cell,
            't_start_s': self.t_start_s,
            't_end_s': self.t_end_s,
            'grasps': self.grasps,
            'start_state': [float(x) for x in self.start_state],
            'final_state': [float(x) for x in self.final_state],
            'final_cov': [[float(x) for x in row] for row in self.final_cov],
            'model_fingerprint': self.model_fingerprint,
            'source': self.source,
            'batch': self.batch,
        }

    @classmethod
    def from_json(cls, d: object, where: str = '') -> LotRecord:
        """The record of a `to_json` dict; LotLibraryError naming ``where`` and the field."""
        at = f'{where}: ' if where else ''
        if not isinstance(d, dict):
            raise LotLibraryError(f'{at}a lot record must be an object, got {type(d).__name__}')

        def field(name: str, kind: type | tuple[type, ...]) -> Any:
            if name not in d:
                raise LotLibraryError(f'{at}lot record lacks {name!r}')
            v = d[name]
            if not isinstance(v, kind) or isinstance(v, bool):
                raise LotLibraryError(f'{at}lot record field {name!r} has type {type(v).__name__}')
            return v

        def array(name: str, shape: tuple[int, ...]) -> FloatArray:
            try:
                a = np.array(field(name, list), dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise LotLibraryError(f'{at}lot record field {name!r}: {e}') from e
            if a.shape != shape or not np.isfinite(a).all():
                raise LotLibraryError(
                    f'{at}lot record field {name!r} must be finite of shape {shape}, got {a.shape}'
                )
            return readonly(a)

        lot_id = field('lot_id', str)
        k = len(field('start_state', list))
        rec = cls(
            lot_id=lot_id,
            material=field('material', str),
            cell=field('cell', str),
            t_start_s=float(field('t_start_s', (int, float))),
            t_end_s=float(field('t_end_s', (int, float))),
            grasps=field('grasps', int),
            start_state=array('start_state', (k,)),
            final_state=array('final_state', (k,)),
            final_cov=array('final_cov', (k, k)),
            model_fingerprint=field('model_fingerprint', str),
            source=field('source', str),
            batch=field('batch', str) if 'batch' in d else '',  # files before batch codes
        )
        if rec.source not in SOURCES:
            raise LotLibraryError(f'{at}lot {lot_id!r}: source must be one of {SOURCES}')
        if rec.grasps < 0 or not (math.isfinite(rec.t_start_s) and math.isfinite(rec.t_end_s)):
            raise LotLibraryError(f'{at}lot {lot_id!r}: need grasps >= 0 and finite stamps')
        return rec


class LotLibrary:
    """The past lots of one model (by fingerprint), in the order they were added."""

    def __init__(self, fingerprint: str, records: Iterable[LotRecord] = ()) -> None:
        self.fingerprint = fingerprint
        """Fingerprint of the model the library belongs to."""
        self._records: list[LotRecord] = []
        self._ids: set[str] = set()
        for r in records:
            self.add(r)

    @property
    def records(self) -> tuple[LotRecord, ...]:
        """The records, oldest first."""
        return tuple(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def add(self, record: LotRecord) -> bool:
        """Add a record; False (not added) if its lot_id is known or its fingerprint differs."""
        if record.lot_id in self._ids or record.model_fingerprint != self.fingerprint:
            return False
        self._records.append(record)
        self._ids.add(record.lot_id)
        return True

    def to_json(self) -> dict[str, Any]:
        """The file's JSON object (module docstring)."""
        return {
            'format': FORMAT,
            'version': VERSION,
            'fingerprint': self.fingerprint,
            'records': [r.to_json() for r in self._records],
        }

    @classmethod
    def load(cls, path: Path, fingerprint: str) -> LotLibrary:
        """The library in ``path`` (missing: empty); records of another fingerprint dropped.

        A damaged file raises LotLibraryError naming the path (and record).
        """
        records = read_library(path)[1]
        return cls(fingerprint, (r for r in records if r.model_fingerprint == fingerprint))

    def save(self, path: Path) -> None:
        """Write crash-safely: ``<path>.tmp``, fsync, rename over ``path``, fsync the directory."""
        path = Path(path)
        tmp = path.with_name(path.name + '.tmp')
        data = json.dumps(self.to_json(), indent=1).encode('utf-8')
        try:
            with open(tmp, 'wb') as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            fd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as e:
            raise LotLibraryError(f'{path}: cannot write the lot library: {e}') from e


def read_library(path: Path) -> tuple[str, list[LotRecord]]:
    """(file fingerprint, every record) of a library file (missing: ('', [])).

    Records of any fingerprint (`LotLibrary.load` keeps one model's); a damaged file raises
    LotLibraryError naming the path (and record).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        return '', []
    except (OSError, UnicodeDecodeError) as e:
        raise LotLibraryError(f'{path}: cannot read the lot library: {e}') from e
    try:
        blob = json.loads(text)
    except json.JSONDecodeError as e:
        raise LotLibraryError(f'{path}: damaged lot library (not JSON: {e})') from e
    if not isinstance(blob, dict) or blob.get('format') != FORMAT:
        raise LotLibraryError(f'{path}: not a lot library (format != {FORMAT!r})')
    if blob.get('version') != VERSION:
        raise LotLibraryError(
            f'{path}: lot library version {blob.get("version")!r}, this code reads {VERSION}'
        )
    raw = blob.get('records')
    if not isinstance(raw, list):
        raise LotLibraryError(f'{path}: lot library field "records" must be a list')
    fingerprint = blob.get('fingerprint')
    records = [LotRecord.from_json(r, f'{path} record {i}') for i, r in enumerate(raw)]
    return (fingerprint if isinstance(fingerprint, str) else ''), records


def split_session_name(name: str) -> tuple[str, str, str]:
    """(factory, material, date) of a session name ``<factory>_<material>_<date>``.

    The material may hold underscores; a name of another form gives ('', '', '').
    """
    parts = name.split('_')
    if len(parts) < 3:
        return '', '', ''
    return parts[0], '_'.join(parts[1:-1]), parts[-1]


def library_from_model(model: GraspModel) -> LotLibrary:
    """A library seeded with the checkpoint's training sessions (one lot each).

    Start state = the trained trajectory's first state, final = its last; final_cov (not
    stored in a checkpoint) = the population covariance of start states.
    """
    fp = model_fingerprint(model)
    cov = readonly(model.prior.cov)
    records = []
    for s in model.sessions:
        if not len(s.times_s):
            continue
        records.append(
            LotRecord(
                lot_id=f'training:{s.name}',
                material=split_session_name(s.name)[1],
                cell='training',
                t_start_s=float(s.times_s[0]),
                t_end_s=float(s.times_s[-1]),
                grasps=len(s.times_s),
                start_state=readonly(s.states[0]),
                final_state=readonly(s.states[-1]),
                final_cov=cov,
                model_fingerprint=fp,
                source='training',
            )
        )
    return LotLibrary(fp, records)
