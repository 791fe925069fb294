"""What the cells recorded, as sessions: bags, folders of bags and node ``state_dir``s, mixed.

An input is a node ``state_dir`` (a directory with ``journal.jsonl``: each lot a session,
`trendid_ros.nodes.journal_sessions`), a bag (a rosbag2 directory with ``metadata.yaml``, or
a loose ``.mcap`` / ``.db3`` file), or a folder: every ``state_dir`` and bag under it. A bag
that cannot be used (it cannot be read, or pairs no grasp) and a bad record (a bag's image or
a journal grasp whose footprint volume cannot be computed under its cell calibration, a
journal's damaged or malformed record) are reported by place (``BAG: image N on TOPIC: why``,
``FILE:LINE: why``), counted and skipped (``strict``: the first is an error); each input ends
with a summary line on stderr. Shared by `trendid train` and `trendid validate`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from trendid_ros.bagio import BagError, TopicConfig, read_session
from trendid_ros.bagio.errors import BagMessageError
from trendid_ros.bagio.reader import ReadConfig
from trendid_ros.core.calibration import CalibrationError
from trendid_ros.core.scale import SettleConfigError
from trendid_ros.core.session import Session
from trendid_ros.nodes.journal import JOURNAL_NAME
from trendid_ros.nodes.journal_sessions import JournalLots, JournalReadError, is_state_dir

BAG_SUFFIXES = ('.mcap', '.db3')
"""Loose bag files."""


class RecordInputError(ValueError):
    """An input that is none of the kinds, holds nothing usable, or repeats another's data."""


READ_ERRORS = (
    BagError,
    JournalReadError,
    RecordInputError,
    SettleConfigError,
    CalibrationError,
    OSError,
)
"""What reading the inputs may raise, each worded for the user (`trendid train`, `validate`)."""


@dataclass(frozen=True)
class ReadOptions:
    """How to read the inputs."""

    topics: TopicConfig = field(default_factory=TopicConfig)
    """The bags' topic names and scale message type."""
    bags: ReadConfig = field(default_factory=ReadConfig)
    """Region of interest and scale form of the bags (journals hold the node's paired grasps,
    their images already cropped to the node's region), and the cell calibration of the
    records that state none (``--calibration``; journals too): each image is checked under
    the calibration it will be used under."""
    strict: bool = False
    """Fail on the first unusable bag or bad journal record instead of skipping it."""
    min_grasps: int = 1
    """Fewest labelled grasps of a journal lot's session (fewer: skipped and reported)."""


def read_options(args: argparse.Namespace) -> ReadOptions:
    """How `options.add_reading`'s options, the bag topics and the scale options read."""
    from trendid_ros.cli import bag_topics, scale_options
    from trendid_ros.cli.calibration_file import load_calibration

    config = ReadConfig(
        roi=args.roi,
        scale_mode=args.scale_mode,
        settle=scale_options.settle_config(args),
        calibration=load_calibration(args.calibration) if args.calibration is not None else None,
    )
    return ReadOptions(bag_topics.topic_config(args), config, args.strict, args.min_grasps)


def bag_paths(root: Path) -> list[Path]:
    """Every rosbag2 directory (with metadata.yaml) and loose .mcap/.db3 file under root."""
    dirs = sorted({p.parent for p in root.rglob('metadata.yaml')})
    files = sorted(p for s in BAG_SUFFIXES for p in root.rglob(f'*{s}'))
    loose = [p for p in files if not any(d in p.parents for d in dirs)]
    return dirs + loose


def _is_bag(path: Path) -> bool:
    return (path.is_file() and path.suffix in BAG_SUFFIXES) or (path / 'metadata.yaml').is_file()


def read_bags(
    root: Path, paths: Sequence[Path], options: ReadOptions, need: bool = True
) -> Iterator[Session]:
    """The usable sessions of ``paths`` (bags under ``root``) one at a time, then a summary.

    A bag is unusable when it cannot be read (BagError: the reason names it) or pairs no
    grasp. ``need``: BagError if none is usable.
    """
    used = grasps = 0
    skipped: list[str] = []
    bad: list[str] = []
    for path in paths:
        try:
            result = read_session(path, topics=options.topics, config=options.bags)
            print(result.summary(), file=sys.stderr)
            if options.strict and result.bad:
                raise BagMessageError(result.bad[0])
            for why in result.bad:
                print(f'skipped: {why}', file=sys.stderr)
            bad += result.bad
            if not len(result.session):
                raise BagError(f'{path}: no labelled grasp ({result.summary()})')
        except BagError as err:
            if options.strict:
                raise
            print(f'skipped: {err}', file=sys.stderr)
            skipped.append(str(err))
            continue
        used += 1
        grasps += len(result.session)
        yield result.session
    records = f', {len(bad)} bad records skipped' if bad else ''
    print(
        f'{root}: {used} of {len(paths)} bags used ({grasps} labelled grasps), '
        f'{len(skipped)} skipped{records}' + ''.join(f'\n  {why}' for why in skipped + bad),
        file=sys.stderr,
    )
    if need and not used:
        raise BagError(f'{root}: none of its {len(paths)} bags can be used (above)')


def bag_folder(root: Path, options: ReadOptions) -> Iterator[Session]:
    """``--bags DIR``: the sessions of every usable bag under ``root``, one at a time."""
    if not root.is_dir():
        raise BagError(f'{root}: no such directory')
    paths = bag_paths(root)
    if not paths:
        raise BagError(
            f'{root}: no rosbag2 bags under it (directories with metadata.yaml, '
            '.mcap or .db3 files)'
        )
    yield from read_bags(root, paths, options)


def journal_sessions(state_dir: Path, options: ReadOptions) -> Iterator[Session]:
    """The lots of one ``state_dir`` as sessions, then its summary line on stderr."""
    lots = JournalLots(state_dir, options.min_grasps, options.strict, options.bags.calibration)
    yield from lots
    print(lots.report.summary(), file=sys.stderr)


def iter_inputs(inputs: Sequence[Path], options: ReadOptions) -> Iterator[Session]:
    """Every session of the inputs, in order, one at a time (module docstring).

    RecordInputError for an input that is none of the kinds, holds nothing usable, or gives a
    session name another input gave too (the same lot or bag given twice); BagError or
    JournalReadError for an unusable bag or a bad journal record with ``strict``.
    """
    where: dict[str, Path] = {}
    for root in inputs:
        for s in _one_input(root, options):
            if s.name in where:
                raise RecordInputError(
                    f'session {s.name} comes from {where[s.name]} and from {root}: the same '
                    'data given twice?'
                )
            where[s.name] = root
            yield s


def _one_input(root: Path, options: ReadOptions) -> Iterator[Session]:
    if not root.exists():
        raise RecordInputError(f'{root}: no such file or directory')
    if is_state_dir(root):
        n = 0
        for s in journal_sessions(root, options):
            n += 1
            yield s
        if not n:
            raise RecordInputError(f'{root}: its journal holds no usable lot (above)')
        return
    if _is_bag(root):
        yield from read_bags(root, [root], options)
        return
    if not root.is_dir():
        raise RecordInputError(
            f'{root}: not a bag (.mcap, .db3, a directory with metadata.yaml), a folder of '
            f'bags or a node state_dir (a directory with {JOURNAL_NAME})'
        )
    state_dirs = sorted({p.parent for p in root.rglob(JOURNAL_NAME)})
    bags = [p for p in bag_paths(root) if not any(d in p.parents for d in state_dirs)]
    if not state_dirs and not bags:
        raise RecordInputError(
            f'{root}: no rosbag2 bags (directories with metadata.yaml, .mcap or .db3 files) '
            f'and no node state_dir (with {JOURNAL_NAME}) under it'
        )
    n = 0
    for d in state_dirs:
        for s in journal_sessions(d, options):
            n += 1
            yield s
    if bags:
        for s in read_bags(root, bags, options, need=False):
            n += 1
            yield s
    if not n:
        raise RecordInputError(
            f'{root}: none of its bags and state_dirs holds a usable session (above)'
        )
