"""Lots (ROS-free): lot-change detection and a library of past lots for the Trend tracker.

`config` (`LotConfig`), `library` (`LotRecord`, `LotLibrary`, `model_fingerprint`,
`library_from_model`, `read_library`), `mixture` (the population + library prior),
`lot_tracker` (`LotTracker`), `reseed` (a library carried over to another model).
"""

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
from trendid_ros.core.lots.reseed import Reseeded, refit_record, reseed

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
    'reseed',
]
