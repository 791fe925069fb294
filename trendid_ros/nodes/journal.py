"""The node's journal of labelled grasps: append-only, durable, recoverable after a crash.

One record per line: 8 hex digits of zlib.crc32 of the JSON bytes, a space, the JSON, a
newline. Kinds:

- ``grasp``: t_s, depth_mm, weight_g, decided_depth_mm, the image's shape and its float32
  little-endian mm pixels, zlib-compressed and base64-encoded (NaN = invalid, as in
  :class:`~trendid_ros.core.session.Grasp`).
- ``reset``: the Trend state was reset (``~/reset_trend``); a restart refits only on the
  grasps after the last reset.

Every append is written, flushed and fsynced before it returns, so a grasp the node acts on is
on disk. Opening a journal reads every intact record; a torn last line (a kill -9 mid-write:
no newline, bad CRC or bad JSON) is cut off, and a damaged line in the middle is skipped; both
are reported in :class:`JournalReport`. ROS-free.
"""

from __future__ import annotations

import base64
import json
import math
import os
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.session import Grasp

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


def _encode(body: dict[str, Any]) -> bytes:
    text = json.dumps(body, sort_keys=True, separators=(',', ':'), allow_nan=True)
    data = text.encode()
    return b'%08x %s\n' % (zlib.crc32(data), data)


def _decode(line: bytes) -> dict[str, Any] | None:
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


def _grasp_body(grasp: Grasp, decided_depth_mm: float) -> dict[str, Any]:
    img = np.ascontiguousarray(grasp.image_mm, dtype='<f4')
    return {
        'v': VERSION,
        'kind': 'grasp',
        't_s': grasp.t_s,
        'depth_mm': grasp.depth_mm,
        'weight_g': grasp.weight_g,
        'decided_depth_mm': decided_depth_mm,
        'shape': list(img.shape),
        'image': base64.b64encode(zlib.compress(img.tobytes(), 1)).decode('ascii'),
    }


def _record_of(line: bytes) -> Grasp | str | None:
    """The grasp or the ``'reset'`` of one complete line, None if damaged."""
    body = _decode(line)
    if body is None:
        return None
    if body.get('kind') == 'reset':
        return 'reset'
    if body.get('kind') != 'grasp':
        return None
    try:
        h, w = (int(v) for v in body['shape'])
        raw = zlib.decompress(base64.b64decode(body['image']))
        image = np.frombuffer(raw, dtype='<f4').reshape(h, w).astype(np.float32)
        return Grasp(image, float(body['depth_mm']), float(body['weight_g']), float(body['t_s']))
    except (KeyError, ValueError, TypeError, zlib.error):
        return None


class Journal:
    """Append-only journal file of one node's labelled grasps and resets."""

    def __init__(self, state_dir: Path) -> None:
        """Open (creating if needed) ``state_dir/journal.jsonl`` and read it back.

        After this, :attr:`since_reset` holds the grasps after the last reset, in order.
        """
        self.path = Path(state_dir) / JOURNAL_NAME
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            created = not self.path.exists()
            self._f = open(self.path, 'a+b')  # noqa: SIM115 - held open for appends
            if created:
                _fsync_dir(self.path.parent)
            self._f.seek(0)
            content = self._f.read()
        except OSError as e:
            raise JournalError(f'journal {self.path}: cannot open: {e}') from e
        self._lock = threading.Lock()
        self.since_reset: list[Grasp] = []
        """Grasps after the last reset record, in journal order."""
        self.report = self._load(content)
        """What was found on opening."""

    def _load(self, content: bytes) -> JournalReport:
        grasps = resets = damaged = damaged_before = 0
        pos = good_end = 0
        while pos < len(content):
            nl = content.find(b'\n', pos)
            end = len(content) if nl < 0 else nl
            record = _record_of(content[pos:end]) if nl >= 0 else None
            if record is None:
                damaged_before += 1
            else:
                damaged = damaged_before
                if isinstance(record, Grasp):
                    grasps += 1
                    self.since_reset.append(record)
                else:
                    resets += 1
                    self.since_reset = []
                good_end = end + 1
            pos = end + 1
        # Damaged lines after the last intact record are the torn tail of an interrupted write.
        torn = len(content) - good_end
        if torn:
            try:
                self._f.truncate(good_end)
                self._f.flush()
                os.fsync(self._f.fileno())
            except OSError as e:
                raise JournalError(f'journal {self.path}: cannot cut torn tail: {e}') from e
        return JournalReport(self.path, grasps, resets, torn, damaged)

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

    def append_reset(self) -> None:
        """Write a reset marker durably: a restart refits only on later grasps."""
        self._append({'v': VERSION, 'kind': 'reset'})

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
