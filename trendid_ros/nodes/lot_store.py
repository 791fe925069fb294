"""The node's lot library on disk: ``state_dir/lots.json``, opened at configure, never fatal.

Opening: the file if it is there (records of another model are dropped; a file written
under another model, e.g. after ``model_path`` changed, is re-seeded instead when the caller
gives the journal's grasps: `core.lots.reseed`, source ``reseeded``); absent, the library
seeded by the checkpoint's training sessions (:func:`library_from_model`); damaged, the file
is moved aside to ``lots.json.damaged`` (kept for a look, never overwritten by the next save)
and the seed library is used, with the reason in :attr:`LotStore.problem`. Without a
``state_dir`` the library lives in memory (seeded). A restarted node resumes its current
lot: a copy of that lot which a clean stop closed into the file (same cell, same
first-grasp stamp) is left out, so the lot's own record cannot enter its prior (it joins
again when the lot ends). ROS-free.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from trendid_ros.core.lots import (
    LIBRARY_NAME,
    LotLibrary,
    LotLibraryError,
    Reseeded,
    library_from_model,
    model_fingerprint,
    read_library,
)
from trendid_ros.core.lots.reseed import GraspRow, reseed
from trendid_ros.core.model import GraspModel

DAMAGED_SUFFIX = '.damaged'
"""A damaged library file is renamed to ``lots.json`` + this."""


@dataclass
class LotStore:
    """The library the node's tracker uses, and where it is saved."""

    library: LotLibrary
    """The library (the tracker adds ended lots to it)."""
    path: Path | None
    """``state_dir/lots.json``; None: in memory only."""
    source: str
    """How it was opened: ``file``, ``seeded`` (no file yet), ``in memory``, ``damaged``,
    ``reseeded`` (the file was another model's, or a swap made it)."""
    problem: str = ''
    """Why the file could not be used (empty: it could)."""
    dropped: int = 0
    """Records left out because the resumed lot is their lot."""
    reseeded: Reseeded | None = None
    """What re-seeding the file of another model made (None: not re-seeded)."""

    @staticmethod
    def open(
        state_dir: str,
        model: GraspModel,
        cell: str,
        lot_start_s: float = math.nan,
        grasps_of: Callable[[], Mapping[str, Sequence[GraspRow]]] | None = None,
    ) -> LotStore:
        """The library of a node (module docstring); ``lot_start_s``: the resumed lot's.

        ``grasps_of()``: the journal's grasps by lot_id under ``model``, asked for only when
        the file is another model's (None: its records are dropped).
        """
        if not state_dir:
            return LotStore(library_from_model(model), None, 'in memory')
        path = Path(state_dir) / LIBRARY_NAME
        if not path.exists():
            return LotStore(library_from_model(model), path, 'seeded')
        fingerprint = model_fingerprint(model)
        try:
            file_fingerprint, records = read_library(path)
        except (LotLibraryError, OSError) as e:
            aside = path.with_name(path.name + DAMAGED_SUFFIX)
            try:
                os.replace(path, aside)
                kept = f'moved to {aside}'
            except OSError as e2:
                kept = f'could not be moved aside ({e2.strerror}); the next save replaces it'
            problem = f'lot library {path} unusable ({e}); {kept}; started from the seed library'
            return LotStore(library_from_model(model), path, 'damaged', problem)
        done: Reseeded | None = None
        if file_fingerprint not in ('', fingerprint) and grasps_of is not None:
            done = reseed(model, records, grasps_of())
            records = list(done.library.records)
        mine = [r for r in records if r.model_fingerprint == fingerprint]
        keep = [r for r in mine if not (r.cell == cell and r.t_start_s == lot_start_s)]
        library = LotLibrary(fingerprint, keep)
        source = 'file' if done is None else 'reseeded'
        return LotStore(library, path, source, dropped=len(mine) - len(keep), reseeded=done)

    def save(self) -> None:
        """Write the library crash-safely (nothing in memory only); LotLibraryError/OSError."""
        if self.path is not None:
            self.library.save(self.path)
