"""Lots (ROS-free): lot-change detection and a library of past lots for the Trend tracker.

`config` (`LotConfig`), `library` (`LotRecord`, `LotLibrary`, `model_fingerprint`,
`library_from_model`, `read_library`), `mixture` (the population + library prior),
`lot_tracker` (`LotTracker`), `reseed` (a library carried over to another model).

The names below are imported from their module on first use (PEP 562): a process that needs
only `LotConfig` (the node's parameters, in the simulated cell) does not import
torch through the library and the tracker. The function `reseed` is imported from its
module, `trendid_ros.core.lots.reseed` (here the name is the submodule's).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from trendid_ros.core.lots.config import LotConfig, LotConfigError
    from trendid_ros.core.lots.library import (
        LIBRARY_NAME,
        LotLibrary,
        LotLibraryError,
        LotRecord,
        library_from_model,
        model_fingerprint,
        read_library,
    )
    from trendid_ros.core.lots.lot_tracker import LotEvent, LotStep, LotTracker
    from trendid_ros.core.lots.mixture import POPULATION
    from trendid_ros.core.lots.reseed import Reseeded, refit_record

_MODULE = {
    'LotConfig': 'config',
    'LotConfigError': 'config',
    'LIBRARY_NAME': 'library',
    'LotLibrary': 'library',
    'LotLibraryError': 'library',
    'LotRecord': 'library',
    'library_from_model': 'library',
    'model_fingerprint': 'library',
    'read_library': 'library',
    'LotEvent': 'lot_tracker',
    'LotStep': 'lot_tracker',
    'LotTracker': 'lot_tracker',
    'POPULATION': 'mixture',
    'Reseeded': 'reseed',
    'refit_record': 'reseed',
}
"""Where each exported name is defined."""

__all__ = [
    'LIBRARY_NAME',
    'POPULATION',
    'LotConfig',
    'LotConfigError',
    'LotEvent',
    'LotLibrary',
    'LotLibraryError',
    'LotRecord',
    'LotStep',
    'LotTracker',
    'Reseeded',
    'library_from_model',
    'model_fingerprint',
    'read_library',
    'refit_record',
]


def __getattr__(name: str) -> object:
    """The exported ``name``, imported from its module (AttributeError for any other)."""
    if name not in _MODULE:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{_MODULE[name]}'), name)
