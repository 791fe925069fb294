"""The node's lot library on disk: ``state_dir/lots.json``, opened at configure, never fatal.

Opening: the file if it is there (:meth:`LotLibrary.load`: records of another model are
dropped); absent, the library seeded by the checkpoint's training sessions
(:func:`library_from_model`); damaged, the file is moved aside to ``lots.json.damaged``
(kept for a look, never overwritten by the next save) and the seed library is used, with
the reason in :attr:`LotStore.problem`. Without a ``state_dir`` the library lives in memory
(seeded). A restarted node resumes its current lot: a copy of that lot which a clean stop
closed into the file (same cell, same first-grasp stamp) is left out, so the lot's own
record cannot enter its prior (it joins again when the lot ends). ROS-free.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from trendid_ros.core.lots import (
    LIBRARY_NAME,
    LotLibrary,
    LotLibraryError,
    library_from_model,
    model_fingerprint,
)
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
    """How it was opened: ``file``, ``seeded`` (no file yet), ``in memory``, ``damaged``."""
    problem: str = ''
    """Why the file could not be used (empty: it could)."""
    dropped: int = 0
    """Records left out because the resumed lot is their lot."""

    @staticmethod
    def open(
        state_dir: str, model: GraspModel, cell: str, lot_start_s: float = math.nan
    ) -> LotStore:
        """The library of a node (module docstring); ``lot_start_s``: the resumed lot's."""
        if not state_dir:
            return LotStore(library_from_model(model), None, 'in memory')
        path = Path(state_dir) / LIBRARY_NAME
        if not path.exists():
            return LotStore(library_from_model(model), path, 'seeded')
        fingerprint = model_fingerprint(model)
        try:
            library = LotLibrary.load(path, fingerprint)
        except (LotLibraryError, OSError) as e:
            aside = path.with_name(path.name + DAMAGED_SUFFIX)
            try:
                os.replace(path, aside)
                kept = f'moved to {aside}'
            except OSError as e2:
                kept = f'could not be moved aside ({e2.strerror}); the next save replaces it'
            problem = f'lot library {path} unusable ({e}); {kept}; started from the seed library'
            return LotStore(library_from_model(model), path, 'damaged', problem)
        keep = [r for r in library.records if not (r.cell == cell and r.t_start_s == lot_start_s)]
        dropped = len(library.records) - len(keep)
        if dropped:
            library = LotLibrary(fingerprint, keep)
        return LotStore(library, path, 'file', dropped=dropped)

    def save(self) -> None:
        """Write the library crash-safely (nothing in memory only); LotLibraryError/OSError."""
        if self.path is not None:
            self.library.save(self.path)
