"""What a shift report is drawn from: the labelled grasps, the target, the lots, the Trend.

A node's ``state_dir`` (:mod:`.journal_data`) or a bag recorded from a cell with the node
(:mod:`.bag_data`) is read into one :class:`ShiftData` of plain arrays (:mod:`.load`). Lot
changes are placed in the grasp sequence (:class:`LotStart`: the index of the new lot's first
grasp), never by their own stamps: an announced change is stamped with the node's clock, which
differs from the images' stamps whenever a bag is replayed. ROS-free.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from trendid_ros.core.packs import PackDone
from trendid_ros.core.session import FloatArray
from trendid_ros.nodes.journal import LotMark, lot_cut

SourceKind = Literal['journal', 'bag']


class ReportSourceError(ValueError):
    """A state_dir or bag cannot give a report (one line naming it and the reason)."""


@dataclass(frozen=True)
class TargetOptions:
    """The target and tolerance given on the command line (None: not given)."""

    target_g: float | None = None
    """``--target-g``: replaces any recorded target, g."""
    tolerance_g: float | None = None
    """``--tol-g``: replaces any recorded tolerance, g."""

    def __post_init__(self) -> None:
        for name, v in (('target', self.target_g), ('tolerance', self.tolerance_g)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ReportSourceError(f'the {name} must be a positive number of grams, got {v}')


@dataclass(frozen=True)
class LotStart:
    """A lot change, placed in the grasp sequence."""

    index: int
    """The new lot's first grasp (0-based; = the number of grasps when none came after it)."""
    reason: str
    """``detected`` (the node's detector) or ``announced`` (``~/reset_trend``, ``lot/start``)."""
    score: float = 0.0
    """The detector's CUSUM score, nats (0 when announced)."""
    material: str = ''
    """The announced material (empty: not announced)."""
    batch: str = ''
    """The announced batch code (empty: none)."""


def next_lot_start(
    starts: Sequence[LotStart], t_s: Sequence[float], reason: str, score: float, onset: int
) -> LotStart:
    """A bag's lot change read after the grasps ``t_s`` (stamps, s), placed in their sequence.

    Where `journal.lot_cut` cuts the current lot (from the last of ``starts``, or 0), as the
    journal's lots are cut (a ``trend/lot_change`` has no ``start_s``: ``onset`` counts).
    """
    lot_first = starts[-1].index if starts else 0
    first = lot_first + lot_cut(t_s[lot_first:], LotMark(reason, onset=onset))
    return LotStart(first, reason, score)


@dataclass(frozen=True)
class TrendTrace:
    """Trend states z over time."""

    t_s: FloatArray
    """(M,) when each state held: the stamp of the newest grasp it includes, s."""
    z: FloatArray
    """(M, d) the Trend z (without its velocity)."""
    pairs: bool
    """True: rows 2k and 2k+1 are one lot's first and last state (the lot library), drawn
    as a segment each; False: one state per Trend update, drawn as lines."""
    what: str
    """Where the states come from, for the page."""


@dataclass(frozen=True)
class ShiftData:
    """A shift's labelled grasps in order, with what the report needs beside them."""

    kind: SourceKind
    """``journal`` (a state_dir) or ``bag``."""
    path: Path
    """The state_dir or bag."""
    t_s: FloatArray
    """(N,) grasp times: the stamps of the grasps' images, s, non-decreasing."""
    weight_g: FloatArray
    """(N,) delivered weights, g."""
    target_g: FloatArray
    """(N,) target weight in force for each grasp, g."""
    tolerance_g: FloatArray
    """(N,) tolerance in force for each grasp, g."""
    target_from: str
    """Where target and tolerance come from, for the page."""
    lot_starts: tuple[LotStart, ...]
    """Lot changes in order (non-decreasing index)."""
    trend: TrendTrace | None
    """The Trend over time; None when the source records none."""
    notes: tuple[str, ...] = ()
    """What reading the source found that the reader should know (skipped records, ...)."""
    packs: tuple[PackDone, ...] = ()
    """The packs the node journaled, in order (empty: none recorded; the report then counts
    each grasp a pack of one, :mod:`.stats`)."""
    pack_lot_first: tuple[int, ...] = ()
    """For each pack, the index of the first grasp of the lot it was journaled in."""

    def __len__(self) -> int:
        return len(self.t_s)


def resolve_target(
    recorded_g: FloatArray | None,
    recorded_tol_g: FloatArray | None,
    recorded_where: str,
    options: TargetOptions,
    n: int,
    source: str,
) -> tuple[FloatArray, FloatArray, str]:
    """Per-grasp target and tolerance: the options where given, else what was recorded."""
    missing = [
        flag
        for flag, opt, rec in (
            ('--target-g', options.target_g, recorded_g),
            ('--tol-g', options.tolerance_g, recorded_tol_g),
        )
        if opt is None and rec is None
    ]
    if missing:
        raise ReportSourceError(
            f'{source} does not record the target weight and tolerance: give '
            f"{' and '.join(missing)} (the node's target_weight_g and tolerance_g)"
        )
    target = np.full(n, options.target_g) if options.target_g is not None else recorded_g
    tol = np.full(n, options.tolerance_g) if options.tolerance_g is not None else recorded_tol_g
    assert target is not None and tol is not None
    given = [
        name
        for name, v in (('--target-g', options.target_g), ('--tol-g', options.tolerance_g))
        if v is not None
    ]
    if not given:
        where = recorded_where
    elif len(given) == 2:
        where = 'given with --target-g and --tol-g'
    else:
        where = f'given with {given[0]}, the other {recorded_where}'
    return np.asarray(target, dtype=np.float64), np.asarray(tol, dtype=np.float64), where


def no_grasps(path: Path, kind: SourceKind) -> ReportSourceError:
    """The error for a source without a single labelled grasp."""
    return ReportSourceError(f'{path}: no labelled grasps in this {kind}')
