"""The node's journal of labelled grasps: append-only, durable, recoverable after a crash.

One record per line: 8 hex digits of zlib.crc32 of the JSON bytes, a space, the JSON, a
newline. Kinds:

- ``grasp``: t_s, depth_mm, weight_g, decided_depth_mm, the image's shape and its mm pixels,
  little endian, zlib-compressed and base64-encoded: ``dtype`` ``u2`` (uint16, 0 = invalid)
  when every valid pixel is a whole mm in [1, 65535], as a 16UC1 image's are, else ``f4``
  (float32, NaN = invalid); either reads back exactly as the
  :class:`~trendid_ros.core.session.Grasp` image it was.
- ``reset``: an announced lot change (``~/reset_trend``): the Trend state was reset; since
  issue 13 also ``t_s`` (the node's clock at the request), ``grasps_in_lot``, ``ended_lot``,
  ``component`` (older records lack them: NaN, 0, empty).
- ``lot``: a lot change the node detected itself: ``t_s`` (the image stamp of the grasp that
  fired), ``score``, ``onset`` (the newest grasps before it that belong to the new lot) and
  ``start_s`` (the stamp of the first of them), ``grasps_in_lot``, ``ended_lot``,
  ``component`` (:class:`LotMark`). Written after the grasp that fired it and after the lot
  library was saved.
- ``calibration``: the cell calibration in force changed (issue 22): ``calibration`` (the
  :class:`~trendid_ros.core.calibration.CellCalibration` fields, or null: none known) and
  ``after_s``, the stamp of the newest image decided before the change (NaN: none). The
  grasps after it in the file are under it, except those stamped ``after_s`` or earlier
  (decided before the change, weighed after it), which are under the one before
  (:class:`CalibrationMark`). The node writes one when it configures and whenever the
  calibration changes (a parameter, a ``camera_info`` scale), only when it differs from the
  one the file already holds in force. A journal without any is under no known calibration.
- ``pack``: a pack is done (issue 26, :class:`~trendid_ros.core.packs.PackDone`):
  ``pack_id``, ``weight_g``, ``grasps``, ``reason`` (filled, max_topups, timeout,
  lot_change), ``t_s`` (the stamp of its last grasp), ``nominal_g`` (Qn) and ``t1_g`` (T1)
  in force. Written right after the grasp record that completed it (a timeout or a lot
  change: on its own, before the lot change's record), so it belongs to the lot it was read
  in: a detected change's cut moves grasps, never packs. An older node reads it as unknown.

Lots: :func:`read_lots` is the one reader of the journal's lots (the restart refit, a model
swap, ``trendid train`` and ``validate`` on a state_dir, the shift report are views of it).
The first lot starts at the first grasp; a ``reset`` record starts a new lot at the next
grasp; a ``lot`` record moves the current lot's grasps stamped ``start_s`` or later (without
``start_s``: its last ``onset`` grasps) into the new lot (:func:`lot_cut`), never one before
the current lot's start. Each grasp is under the calibration in force when its image was
decided (above). A lot's id is ``<cell>:<first grasp stamp>`` (`LotTracker.lot_id`). A
restart refits only the current (last) lot. Detected changes are journaled rather than
detected again on a refit, so the lots a restarted node resumes are the ones it published,
whatever its threshold or library is now. An older node reads a ``lot`` or ``calibration``
record (or a ``pack`` one) as unknown (kept, skipped); the version stays 1 (a new kind is
not a new format). Each lot carries its packs (:attr:`JournaledLot.packs`).

Every append is written, flushed and fsynced before it returns, so a grasp the node acts on is
on disk. Opening a journal checks every record, streaming; a torn last line (a kill -9
mid-write: no newline, bad CRC or bad JSON) is cut off, and a damaged line in the middle is
skipped; both are reported in :class:`JournalReport`. ROS-free.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import os
import threading
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.packs import REASONS, PackDone
from trendid_ros.core.session import Grasp, ImageArray

JOURNAL_NAME = 'journal.jsonl'
"""File name of the journal inside the node's ``state_dir``."""

VERSION = 1
"""Record format version written into every record."""


class JournalError(OSError):
    """The journal cannot be opened or written (names the file and the problem)."""


@dataclass(frozen=True)
class JournalReport:
    """What opening a journal found."""

    path: Path
    """The journal file."""
    grasps: int
    """Intact grasp records, all of them."""
    resets: int
    """Reset records."""
    torn_bytes: int
    """Bytes of a torn last record that were cut off (0: none)."""
    damaged_lines: int
    """Damaged records in the middle of the file, skipped."""
    unknown_records: int = 0
    """Intact records this version cannot use (kept in the file, skipped)."""
    lots: int = 0
    """Detected lot change records (``lot``)."""
    last_change: LotMark | None = None
    """The last lot change (``reset`` or ``lot``) in the file; None: none."""
    calibrations: int = 0
    """Calibration records."""
    calibration: CellCalibration | None = None
    """The calibration in force at the end of the file (None: none recorded, or none known)."""
    packs: int = 0
    """Pack records."""
    last_pack_id: int = 0
    """The largest pack id in the file (0: none): a restarted node goes on from it."""


@dataclass(frozen=True)
class LotMark:
    """One journaled lot change (``reset``: announced, ``lot``: detected)."""

    reason: str
    """``detected`` or ``announced``."""
    t_s: float = math.nan
    """When it took effect: the firing grasp's image stamp, or the reset time, s."""
    score: float = 0.0
    """The detector's score when it fired (0 when announced)."""
    onset: int = 0
    """Grasps before the change attributed to the new lot (0 when announced)."""
    start_s: float = math.nan
    """Image stamp of the first of those grasps (NaN: none); a refit starts the lot there."""
    grasps_in_lot: int = 0
    """Weighed grasps in the lot that ended."""
    ended_lot: str = ''
    """lot_id of the lot that ended (empty: none recorded)."""
    component: str = ''
    """Where the new lot started: a library lot_id or ``population`` (empty: unknown)."""
    material: str = ''
    """The announced lot's material (``lot/start``; empty: not announced, unchanged)."""
    batch: str = ''
    """The announced lot's batch code (``lot/start``; empty: none)."""

    def body(self) -> dict[str, Any]:
        """The journal record of this change."""
        kind = 'lot' if self.reason == 'detected' else 'reset'
        return {'v': VERSION, 'kind': kind, **dataclasses.asdict(self)}

    @staticmethod
    def of(body: dict[str, Any]) -> LotMark:
        """The change of a ``reset`` or ``lot`` record (ValueError/TypeError if malformed)."""
        detected = body['kind'] == 'lot'
        return LotMark(
            reason='detected' if detected else 'announced',
            t_s=float(body.get('t_s', math.nan)),
            score=float(body.get('score', 0.0)),
            onset=int(body['onset']) if detected else 0,
            start_s=float(body.get('start_s', math.nan)),
            grasps_in_lot=int(body.get('grasps_in_lot', 0)),
            ended_lot=str(body.get('ended_lot', '')),
            component=str(body.get('component', '')),
            material=str(body.get('material', '')),
            batch=str(body.get('batch', '')),
        )


@dataclass(frozen=True)
class CalibrationMark:
    """One journaled change of the cell calibration in force (module docstring)."""

    calibration: CellCalibration | None
    """The calibration from now on (None: none known, e.g. waiting for the camera scale)."""
    after_s: float = math.nan
    """Stamp of the newest image decided before the change (NaN: none), s; later grasps
    stamped at or before it were decided under the previous calibration."""

    def body(self) -> dict[str, Any]:
        """The journal record of this change."""
        cal = self.calibration.to_dict() if self.calibration is not None else None
        return {'v': VERSION, 'kind': 'calibration', 'calibration': cal, 'after_s': self.after_s}

    @staticmethod
    def of(body: dict[str, Any]) -> CalibrationMark:
        """The change of a ``calibration`` record (ValueError if malformed)."""
        raw = body.get('calibration', KeyError)
        if raw is KeyError:
            raise ValueError("calibration record without 'calibration'")
        if raw is not None and not isinstance(raw, dict):
            raise ValueError(f'calibration must be an object or null, got {type(raw).__name__}')
        try:
            cal = CellCalibration.from_dict(raw) if raw is not None else None
            return CalibrationMark(cal, float(body.get('after_s', math.nan)))
        except (CalibrationError, TypeError) as e:
            raise ValueError(str(e)) from e


def pack_body(done: PackDone) -> dict[str, Any]:
    """The journal record of a pack that is done."""
    return {'v': VERSION, 'kind': 'pack', **dataclasses.asdict(done)}


def pack_of(body: dict[str, Any]) -> PackDone:
    """The pack of a ``pack`` record (KeyError, ValueError, TypeError if malformed)."""
    done = PackDone(
        int(body['pack_id']),
        float(body['weight_g']),
        int(body['grasps']),
        str(body['reason']),
        float(body.get('t_s', math.nan)),
        float(body['nominal_g']),
        float(body['t1_g']),
    )
    if done.reason not in REASONS:
        raise ValueError(f'reason {done.reason!r} is not one of {", ".join(REASONS)}')
    if not (math.isfinite(done.weight_g) and done.grasps >= 1 and done.nominal_g > 0):
        raise ValueError(f'weight {done.weight_g} g, {done.grasps} grasps, Qn {done.nominal_g}')
    return done


def _encode(body: dict[str, Any]) -> bytes:
    text = json.dumps(body, sort_keys=True, separators=(',', ':'), allow_nan=True)
    data = text.encode()
    return b'%08x %s\n' % (zlib.crc32(data), data)


def decode_record(line: bytes) -> dict[str, Any] | None:
    """The record of one complete line (without its newline), None if damaged."""
    if len(line) < 10 or line[8:9] != b' ':
        return None
    data = line[9:]
    try:
        if int(line[:8], 16) != zlib.crc32(data):
            return None
        body = json.loads(data)
    except ValueError:
        return None
    return body if isinstance(body, dict) else None


def _pixels(image_mm: ImageArray) -> tuple[str, bytes]:
    """Pixel type and little-endian bytes: ``u2`` (0 = NaN) if lossless, else ``f4``."""
    img = np.asarray(image_mm, dtype=np.float32)
    with np.errstate(invalid='ignore'):
        valid = np.isfinite(img)
        whole = np.all(~valid | ((img == np.rint(img)) & (img >= 1) & (img <= 65535)))
    if whole:
        return 'u2', np.where(valid, img, 0).astype('<u2').tobytes()
    return 'f4', np.ascontiguousarray(img, dtype='<f4').tobytes()


def _image_of(dtype: str, raw: bytes, h: int, w: int) -> ImageArray:
    if dtype == 'u2':
        u = np.frombuffer(raw, dtype='<u2').reshape(h, w)
        return np.where(u == 0, np.float32(np.nan), u.astype(np.float32))
    if dtype == 'f4':
        return np.frombuffer(raw, dtype='<f4').reshape(h, w).astype(np.float32)
    raise ValueError(f'unknown pixel type {dtype!r}')


def _grasp_body(grasp: Grasp, decided_depth_mm: float) -> dict[str, Any]:
    dtype, raw = _pixels(grasp.image_mm)
    return {
        'v': VERSION,
        'kind': 'grasp',
        't_s': grasp.t_s,
        'depth_mm': grasp.depth_mm,
        'weight_g': grasp.weight_g,
        'decided_depth_mm': decided_depth_mm,
        'shape': list(grasp.image_mm.shape),
        'dtype': dtype,
        'image': base64.b64encode(zlib.compress(raw, 1)).decode('ascii'),
    }


def _check_grasp(body: dict[str, Any]) -> None:
    """Nothing kept of a grasp record, once it decodes (`grasp_of`)."""
    grasp_of(body)


def grasp_of(body: dict[str, Any]) -> Grasp:
    """The grasp of a ``grasp`` record; ValueError saying what is wrong with it."""
    try:
        h, w = (int(v) for v in body['shape'])
        raw = zlib.decompress(base64.b64decode(body['image']))
        image = _image_of(str(body.get('dtype', 'f4')), raw, h, w)
        return Grasp(image, float(body['depth_mm']), float(body['weight_g']), float(body['t_s']))
    except KeyError as e:
        raise ValueError(f'field {e} missing') from e
    except zlib.error as e:
        raise ValueError(f'image does not decompress ({e})') from e
    except (ValueError, TypeError) as e:
        raise ValueError(f'{type(e).__name__}: {e}') from e


T = TypeVar('T')
U = TypeVar('U')

Decode = Callable[[dict[str, Any]], T]
"""What a view keeps of a ``grasp`` record (its body); ValueError/KeyError/TypeError: bad."""


@dataclass(frozen=True, slots=True)
class LotGrasp(Generic[T]):
    """One grasp record of a lot, as :func:`read_lots` placed it."""

    t_s: float
    """Its image stamp, s (finite)."""
    line: int
    """Its line in the file (1-based)."""
    offset: int
    """Byte offset of its line (:meth:`Journal.grasp_at`)."""
    calibration: CellCalibration | None
    """The calibration in force when its image was decided (module docstring)."""
    value: T
    """What the view's decode made of the record."""


def lot_cut(t_s: Sequence[float], mark: LotMark) -> int:
    """Where ``mark`` cuts the current lot of stamps ``t_s``: its new lot's first grasp.

    Announced: none of them (the next grasp). Detected: the first stamped ``start_s`` or
    later (a finite one), else the last ``onset``.
    """
    if mark.reason != 'detected':
        return len(t_s)
    if math.isfinite(mark.start_s):
        return next((i for i, t in enumerate(t_s) if t >= mark.start_s), len(t_s))
    return len(t_s) - min(mark.onset, len(t_s))


@dataclass
class JournaledLot(Generic[T]):
    """One lot of a journal: the grasps from one lot change to the next (module docstring)."""

    index: int
    """Lot changes before it (0: the journal's first lot)."""
    change: LotMark | None
    """The change it began with (None: the first lot)."""
    material: str
    """The last material announced (carried over detected changes; empty: none)."""
    batch: str
    """Its batch code (an announced lot only; empty: none)."""
    grasps: list[LotGrasp[T]] = field(default_factory=list)
    """Its grasps in file order."""
    onset: int = 0
    """Of them, the grasps journaled before its change record (a detected change's onset)."""
    packs: list[PackDone] = field(default_factory=list)
    """The packs done in it, in file order (module docstring, ``pack``)."""

    @property
    def start(self) -> str:
        """How it started: ``first``, ``announced`` or ``detected``."""
        return 'first' if self.change is None else self.change.reason

    @property
    def start_s(self) -> float:
        """Stamp of its first grasp (NaN: none)."""
        return self.grasps[0].t_s if self.grasps else math.nan

    def lot_id(self, cell: str) -> str:
        """``<cell>:<first grasp stamp>``, as `LotTracker.lot_id` names it."""
        return f'{cell}:{self.start_s:.6f}'

    def map(self, f: Callable[[LotGrasp[T]], U]) -> JournaledLot[U]:
        """The lot with each grasp's value ``f(grasp)``."""
        grasps = [LotGrasp(g.t_s, g.line, g.offset, g.calibration, f(g)) for g in self.grasps]
        return JournaledLot(
            self.index, self.change, self.material, self.batch, grasps, self.onset, self.packs
        )

    def cut(self, mark: LotMark) -> JournaledLot[T]:
        """The lot ``mark`` starts; the grasps that belong to it leave this one (the cut)."""
        g = self.grasps
        first = lot_cut([x.t_s for x in g], mark)
        announced = mark.reason != 'detected'
        lot = JournaledLot(
            self.index + 1,
            mark,
            mark.material or self.material,
            mark.batch if announced else '',
            g[first:],
            len(g) - first,
        )
        self.grasps = g[:first]
        return lot


@dataclass(frozen=True)
class BadRecord:
    """A record :func:`read_lots` skipped (intact records of an unknown kind are not)."""

    line: int
    """Its line (1-based)."""
    kind: str
    """``torn`` (no newline), ``damaged`` (CRC or JSON), ``grasp``, ``backwards`` (stamped
    before the lot's previous grasp; ``ordered`` readers only), ``lot``, ``calibration``,
    ``pack``."""
    why: str
    """What is wrong with it."""


@dataclass
class JournalScan:
    """What a pass of :func:`read_lots` found, filled as it reads."""

    lines: int = 0
    """Lines read."""
    grasps: int = 0
    """Grasp records kept (every lot's)."""
    resets: int = 0
    """Announced lot changes (``reset``)."""
    lots: int = 0
    """Detected lot changes (``lot``)."""
    calibrations: int = 0
    """Calibration records."""
    packs: int = 0
    """Pack records."""
    last_pack_id: int = 0
    """The largest pack id read (0: none)."""
    unknown: int = 0
    """Intact records of a kind this version does not know."""
    damaged: int = 0
    """Torn or damaged lines followed by an intact one (in the middle of the file)."""
    good_end: int = 0
    """Byte after the last intact line (what follows is a torn tail)."""
    end: int = 0
    """Bytes read."""
    calibration: CalibrationMark | None = None
    """The newest calibration record."""
    bad: list[BadRecord] = field(default_factory=list)
    """Every record skipped, in order."""


def read_lots(
    lines: Iterable[bytes],
    decode: Decode[T],
    scan: JournalScan | None = None,
    end: int | None = None,
    ordered: bool = False,
    on_bad: Callable[[BadRecord], None] | None = None,
) -> Iterator[JournaledLot[T]]:
    """The lots of a journal's ``lines``, in order, the last (current) one included.

    The one reader of the journal (module docstring: the cut, the calibration in force).
    Empty lots are given too. ``decode`` keeps what the view needs of a grasp record
    (ValueError: a bad one, skipped). ``end``: stop before the first line ending past that
    byte. ``ordered``: a grasp stamped before the lot's previous one is bad too. ``on_bad``
    sees each bad record as it is read (it may raise); ``scan`` is filled as it goes.
    """
    s = scan if scan is not None else JournalScan()
    lot: JournaledLot[T] = JournaledLot(0, None, '', '')
    base: CellCalibration | None = None  # in force for the next grasp
    pending: list[CalibrationMark] = []  # changes a grasp stamped <= after_s predates
    damaged = 0

    def bad(kind: str, why: str) -> None:
        s.bad.append(BadRecord(s.lines, kind, why))
        if on_bad is not None:
            on_bad(s.bad[-1])

    for line in lines:
        if end is not None and s.end + len(line) > end:
            break
        offset, s.end, s.lines = s.end, s.end + len(line), s.lines + 1
        body = decode_record(line[:-1]) if line.endswith(b'\n') else None
        if body is None:
            damaged += 1
            if line.endswith(b'\n'):
                bad('damaged', 'damaged record (bad CRC or JSON)')
            else:
                bad('torn', 'torn last record (no newline: an interrupted write)')
            continue
        s.damaged, damaged, s.good_end = s.damaged + damaged, 0, s.end
        kind = body.get('kind')
        if kind == 'grasp':
            try:
                t = float(body['t_s'])
                if not math.isfinite(t):
                    raise ValueError(f't_s is {t}')
                value = decode(body)
            except KeyError as e:
                bad('grasp', f'bad grasp record: field {e} missing')
                continue
            except (ValueError, TypeError) as e:
                bad('grasp', f'bad grasp record: {e}')
                continue
            prev = lot.grasps[-1] if lot.grasps else None
            if ordered and prev is not None and t < prev.t_s:
                bad(
                    'backwards',
                    f'grasp stamped {t:.3f} s, before the grasp of line {prev.line} '
                    f'({prev.t_s:.3f} s): time goes backwards',
                )
                continue
            while pending and not t <= pending[0].after_s:
                base = pending.pop(0).calibration
            lot.grasps.append(LotGrasp(t, s.lines, offset, base, value))
            s.grasps += 1
        elif kind in ('reset', 'lot'):
            try:
                mark = LotMark.of(body)
            except (KeyError, ValueError, TypeError) as e:
                bad('lot', f'bad lot change record: {e!r}')
                continue
            s.lots += mark.reason == 'detected'
            s.resets += mark.reason != 'detected'
            ended, lot = lot, lot.cut(mark)
            yield ended
        elif kind == 'calibration':
            try:
                s.calibration = CalibrationMark.of(body)
            except ValueError as e:
                bad('calibration', f'bad calibration record: {e}')
                continue
            pending.append(s.calibration)
            s.calibrations += 1
        elif kind == 'pack':
            try:
                done = pack_of(body)
            except (KeyError, ValueError, TypeError) as e:
                bad('pack', f'bad pack record: {e!r}')
                continue
            lot.packs.append(done)
            s.packs += 1
            s.last_pack_id = max(s.last_pack_id, done.pack_id)
        else:
            s.unknown += 1
    yield lot


class Journal:
    """Append-only journal file of one node's labelled grasps and lot changes.

    Opening reads the file line by line (:func:`read_lots`) and keeps only the offsets of the
    current lot's grasps (module docstring), so memory stays bounded however long the journal;
    :meth:`iter_since_reset` reads those grasps back one at a time, :meth:`lots` every lot.
    """

    def __init__(self, state_dir: Path) -> None:
        """Open (creating if needed) ``state_dir/journal.jsonl`` and check every record."""
        self.path = Path(state_dir) / JOURNAL_NAME
        self._lock = threading.Lock()
        self.current: JournaledLot[None] = JournaledLot(0, None, '', '')
        """The current lot as of opening (its grasps' offsets)."""
        self._calibration: CalibrationMark | None = None
        """The newest calibration record (in the file or appended since)."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            created = not self.path.exists()
            self._f = open(self.path, 'a+b')  # noqa: SIM115 - held open for appends
            if created:
                _fsync_dir(self.path.parent)
            self.report = self._load()
            """What was found on opening."""
        except OSError as e:
            raise JournalError(f'journal {self.path}: cannot open: {e}') from e

    def _load(self) -> JournalReport:
        scan = JournalScan()
        self._f.seek(0)
        for lot in read_lots(self._f, _check_grasp, scan):
            self.current = lot
        # Damaged lines after the last intact record are the torn tail of an interrupted write.
        torn = scan.end - scan.good_end
        if torn:
            try:
                self._f.truncate(scan.good_end)
                self._f.flush()
                os.fsync(self._f.fileno())
            except OSError as e:
                raise JournalError(f'journal {self.path}: cannot cut torn tail: {e}') from e
        self._calibration = scan.calibration
        semantic = sum(b.kind not in ('torn', 'damaged') for b in scan.bad)
        return JournalReport(
            self.path,
            scan.grasps,
            scan.resets,
            torn,
            scan.damaged,
            scan.unknown + semantic,
            scan.lots,
            self.current.change,
            scan.calibrations,
            scan.calibration.calibration if scan.calibration is not None else None,
            scan.packs,
            scan.last_pack_id,
        )

    @property
    def count_since_reset(self) -> int:
        """Grasps of the current lot: since the last lot change (as of opening)."""
        return len(self.current.grasps)

    def grasp_at(self, offset: int) -> Grasp:
        """The grasp record at byte ``offset`` (one :func:`read_lots` gave)."""
        with self._lock:
            self._f.seek(offset)
            line = self._f.readline()
        body = decode_record(line[:-1])
        try:
            return grasp_of(body if body is not None and body.get('kind') == 'grasp' else {})
        except ValueError as e:  # checked when read: only if changed since
            raise JournalError(f'journal {self.path}: record at byte {offset} changed') from e

    def iter_since_reset(self) -> Iterator[Grasp]:
        """The current lot's grasps (as of opening; module docstring), one at a time."""
        for g in list(self.current.grasps):
            yield self.grasp_at(g.offset)

    @property
    def since_reset(self) -> list[Grasp]:
        """All of :meth:`iter_since_reset` at once."""
        return list(self.iter_since_reset())

    def size(self) -> int:
        """Bytes in the file now (what :meth:`lots` reads up to)."""
        with self._lock:
            return self._f.seek(0, os.SEEK_END)

    def lots(self, decode: Decode[T], end: int | None = None) -> Iterator[JournaledLot[T]]:
        """Every lot of the file up to byte ``end`` (:func:`read_lots`), read anew.

        Its own handle (appends only add at the end), one lot in memory at a time.
        """
        with open(self.path, 'rb') as f:
            yield from read_lots(f, decode, end=end)

    def iter_grasps(self) -> Iterator[Grasp]:
        """Every intact grasp record of the file, all lots, in order (read anew)."""
        for lot in self.lots(grasp_of):
            yield from (g.value for g in lot.grasps)

    def _append(self, body: dict[str, Any]) -> None:
        line = _encode(body)
        with self._lock:
            try:
                self._f.seek(0, os.SEEK_END)
                self._f.write(line)
                self._f.flush()
                os.fsync(self._f.fileno())
            except (OSError, ValueError) as e:
                raise JournalError(f'journal {self.path}: cannot append: {e}') from e

    def append_grasp(self, grasp: Grasp, decided_depth_mm: float = math.nan) -> None:
        """Write one labelled grasp durably (flush + fsync) before returning."""
        self._append(_grasp_body(grasp, decided_depth_mm))

    def append_reset(self, mark: LotMark | None = None) -> None:
        """Write a lot change durably (default: an announced one, details unknown).

        A restart refits only on the current lot's grasps (module docstring).
        """
        self._append((mark or LotMark('announced')).body())

    def append_pack(self, done: PackDone) -> None:
        """Write a pack that is done durably (module docstring, ``pack``)."""
        self._append(pack_body(done))

    def note_calibration(self, calibration: CellCalibration | None, after_s: float) -> bool:
        """Journal the calibration in force if it differs from the file's (durably).

        ``after_s``: the stamp of the newest image decided before it (module docstring).
        True if a record was written. The first call on a journal without any calibration
        record writes one, even for None.
        """
        last = self._calibration
        if last is not None and last.calibration == calibration:
            return False
        mark = CalibrationMark(calibration, after_s if math.isfinite(after_s) else math.nan)
        self._append(mark.body())
        self._calibration = mark
        return True

    def close(self) -> None:
        """Close the file (appends after this raise JournalError)."""
        with self._lock:
            self._f.close()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
