"""`trendid train`: train the grasp-weight model from what cells recorded or from simulated data.

Recorded inputs (`record_inputs`): bags, folders of bags and node ``state_dir``s (each lot
of a journal a session), mixed; ``--bags DIR`` is one folder of bags.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from trendid_ros.cli import bag_topics, options, scale_options
from trendid_ros.cli.errors import failed, usage

if TYPE_CHECKING:
    from trendid_ros.core.calibration import CellCalibration
    from trendid_ros.core.model import TrainConfig
    from trendid_ros.core.model.data_cache import SessionCache
    from trendid_ros.core.model.ranks import Ranks
    from trendid_ros.core.session import Session

HELP = 'train the grasp-weight model (F, G and the Trend trajectories) and write a checkpoint'

INPUT_CHOICES = ('auto', 'both', 'volume', 'cnn', 'law')
"""`core.model.config.INPUT_CHOICES`, the first the default (test/test_cli_options.py checks)."""
DEFAULTS = {
    'seed': 0,
    'sessions': 10,
    'grasps': 45,
    'trend_dim': 2,
    'stage1_epochs': 40,
    'stage2_epochs': 1000,
    'train_seed': 0,
    'min_grasps': options.MIN_GRASPS,
}
"""`SimConfig`'s, `TrainConfig`'s and `ReadOptions`' defaults, as the options show them
(test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid train`."""
    parser.add_argument(
        'records',
        nargs='*',
        type=Path,
        metavar='INPUT',
        help='what cells recorded, mixed: node state_dirs (a directory with journal.jsonl: each '
        'lot a session; a bad record is reported and skipped), bags (rosbag2 directories, '
        'loose .mcap and .db3 files) and folders of them (every state_dir and bag under it)',
    )
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        '--bags',
        type=Path,
        metavar='DIR',
        help='train on every session bag under DIR: rosbag2 directories (MCAP or sqlite3) and '
        'loose .mcap and .db3 files; a bag that cannot be used is reported and skipped',
    )
    src.add_argument(
        '--sim', action='store_true', help='train on freshly simulated sessions (--seed, ...)'
    )
    options.add_out(parser, 'checkpoint to write')
    options.add_seed(parser, DEFAULTS['seed'], 'the simulator (--sim)')
    parser.add_argument(
        '--sessions',
        type=int,
        default=DEFAULTS['sessions'],
        metavar='N',
        help='simulated sessions per material (--sim, default %(default)s)',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        default=DEFAULTS['grasps'],
        metavar='N',
        help='labelled grasps per simulated session (--sim, default %(default)s)',
    )
    parser.add_argument(
        '--trend-dim',
        type=int,
        default=DEFAULTS['trend_dim'],
        metavar='D',
        help='dimension of the Trend ID (0: no Trend; default %(default)s)',
    )
    parser.add_argument(
        '--inputs',
        choices=INPUT_CHOICES,
        default=INPUT_CHOICES[0],
        help='what the model sees of an image: auto (pick volume, both or law, and the CNN-'
        'feature noise, by online NLL on held-out training sessions, then train the pick on all), '
        "both (CNN features and footprint volumes, which need each session's cell calibration, "
        'as bags from `trendid simulate` carry), volume, cnn (the CNN only; for bags without '
        'a calibration), or law (the volumes through the volume law with a learned gain, '
        'capacity and bounded residual) (default %(default)s)',
    )
    parser.add_argument(
        '--stage1-epochs',
        type=int,
        default=DEFAULTS['stage1_epochs'],
        metavar='N',
        help='most epochs of stage 1, the CNN (default %(default)s)',
    )
    parser.add_argument(
        '--stage2-epochs',
        type=int,
        default=DEFAULTS['stage2_epochs'],
        metavar='N',
        help='most epochs of stage 2, head and Trends (default %(default)s)',
    )
    options.add_seed(parser, DEFAULTS['train_seed'], 'the training', '--train-seed')
    parser.add_argument(
        '--base',
        type=Path,
        metavar='FILE',
        help="reuse this checkpoint's frozen CNN F and train the head only (e.g. with "
        "--trend-dim 0: the no-Trend model on the Trend model's features, as evaluate builds it)",
    )
    parser.add_argument(
        '--mm-per-px',
        type=float,
        metavar='MM',
        help="mm of tray per image pixel, for sessions whose bags lack the 'mm_per_px' fact "
        "(the checkpoint records image side x it as the model's region_mm, which the node "
        "checks a camera region against; simulated sessions state it; default: --calibration's)",
    )
    options.add_reading(parser, 'train on')
    options.add_quick(parser, 'a few epochs, and auto without the CNN-noise grid')
    options.add_threads(parser)
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument(
        '--cache-dir',
        type=Path,
        metavar='DIR',
        help='keep what training needs of each session on disk under DIR (its images, network '
        'inputs, footprint volumes and stage-2 features, keyed by the content and the '
        'preprocessing: a re-run reuses them) and train from memory maps of it, one session in '
        'memory at a time while they are read (default: everything in memory)',
    )
    parser.add_argument(
        '--checkpoint-every',
        type=int,
        default=0,
        metavar='N',
        help='write a training checkpoint (OUT.train-checkpoint) every N epochs of each stage '
        'and after each; removed once OUT is written (default 0: none)',
    )
    parser.add_argument(
        '--resume',
        action='store_true',
        help='continue from OUT.train-checkpoint where a killed run with the same sessions and '
        'options left it (no checkpoint there: start afresh)',
    )
    bag_topics.configure(parser)
    scale_options.configure(parser)


def give_calibration(sessions: list[Session], cal: CellCalibration) -> int:
    """Give ``cal`` to every session that records no calibration; how many got it."""
    missing = [s for s in sessions if s.calibration is None]
    for s in missing:
        s.calibration = cal
    return len(missing)


def state_mm_per_px(sessions: list[Session], mm_per_px: float) -> None:
    """Give every session without an ``mm_per_px`` fact this one; ModelInputError on a clash."""
    from trendid_ros.core.model.errors import ModelInputError

    if not mm_per_px > 0:
        raise ModelInputError(f'--mm-per-px must be > 0, got {mm_per_px}')
    for s in sessions:
        stated = s.facts.setdefault('mm_per_px', repr(mm_per_px))
        if stated != repr(mm_per_px):
            raise ModelInputError(
                f'session {s.name} states mm_per_px {stated}, --mm-per-px says {mm_per_px}'
            )


def _prepared(
    sessions: Iterable[Session], args: argparse.Namespace, verbose: bool
) -> Iterator[Session]:
    """The sessions, given --calibration where they record none, and --mm-per-px."""
    from trendid_ros.cli.calibration_file import load_calibration

    calibration = load_calibration(args.calibration) if args.calibration is not None else None
    mm_per_px = args.mm_per_px
    if mm_per_px is None and calibration is not None:
        mm_per_px = calibration.mm_per_px
    given = count = 0
    for s in sessions:
        if calibration is not None:
            given += give_calibration([s], calibration)
        if mm_per_px is not None:
            state_mm_per_px([s], mm_per_px)
        count += 1
        yield s
    if calibration is not None and verbose:
        print(
            f'trendid train: {given} of {count} sessions calibrated by {args.calibration}',
            file=sys.stderr,
        )


def _sessions(args: argparse.Namespace) -> Iterator[Session]:
    """The training sessions the arguments name, one at a time (bags are read per session)."""
    from trendid_ros.cli import record_inputs
    from trendid_ros.core.sim import SimConfig, generate_dataset

    if args.sim:
        sim = SimConfig(
            seed=args.seed,
            sessions_per_material=args.sessions,
            grasps_per_session=args.grasps,
        )
        yield from generate_dataset(sim)
        return
    read = record_inputs.read_options(args)
    if args.bags is not None:
        yield from record_inputs.bag_folder(args.bags, read)
    yield from record_inputs.iter_inputs(args.records, read)


def _load(args: argparse.Namespace, ranks: Ranks) -> tuple[list[Session], SessionCache | None]:
    """The sessions (read back from the cache with --cache-dir) and the cache.

    Under torchrun rank 0 reads the sources and fills the cache; the other ranks open the
    same entries by their keys (without --cache-dir every rank reads the sources).
    """
    from trendid_ros.core.model.data_cache import SessionCache

    if args.cache_dir is None:
        sessions = list(_prepared(_sessions(args), args, ranks.main))
        cache = None
    else:
        cache = SessionCache(args.cache_dir)
        sessions = cache.add_all(_prepared(_sessions(args), args, True)) if ranks.main else []
        keys = ranks.gather([cache.key(s) for s in sessions])[0]
        if not ranks.main:
            sessions = cache.open(keys)
        if ranks.main:
            print(
                f'trendid train: {len(sessions)} sessions in the cache {args.cache_dir} '
                f'({cache.reused} reused, {len(sessions) - cache.reused} written)',
                file=sys.stderr,
            )
    return sessions, cache


def checkpoint_path(out: Path) -> Path:
    """Where `trendid train --out OUT` keeps its training checkpoint: OUT.train-checkpoint."""
    return out.with_name(out.name + '.train-checkpoint')


def run(args: argparse.Namespace) -> int:
    """Run `trendid train`: load or simulate sessions, train, write the checkpoint."""
    from trendid_ros.core.model.ranks import close, from_env

    options.apply_threads(args)
    if args.sim and args.records:
        raise usage('--sim trains on simulated sessions: give no INPUT with it')
    if not args.sim and not args.records and args.bags is None:
        raise usage('give what to train on: INPUT... (state_dirs, bags), --bags DIR or --sim')
    if args.min_grasps < 1:
        raise usage(f'--min-grasps must be >= 1, got {args.min_grasps}')
    ranks = from_env()
    try:
        return _run(args, ranks)
    finally:
        close(ranks)


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The training config the arguments describe."""
    from trendid_ros.core.model import TrainConfig

    d = TrainConfig()
    cfg = replace(
        d,
        model=replace(d.model, trend_dim=args.trend_dim, inputs=args.inputs),
        seed=args.train_seed,
        stage1_epochs=args.stage1_epochs,
        stage2_epochs=args.stage2_epochs,
    )
    return cfg.quick() if args.quick else cfg


def _run(args: argparse.Namespace, ranks: Ranks) -> int:
    from trendid_ros.cli.record_inputs import READ_ERRORS
    from trendid_ros.core.model import GraspModel, ModelError, select_and_train
    from trendid_ros.core.model.data_cache import session_key
    from trendid_ros.core.model.resume import Checkpointer, run_key
    from trendid_ros.core.model.select_inputs import unpickable
    from trendid_ros.core.model.training import TrainRun
    from trendid_ros.core.sim import SimConfigError

    with failed(*READ_ERRORS, ModelError, SimConfigError):
        sessions, cache = _load(args, ranks)
        cfg = train_config(args)
        base = GraspModel.load(args.base) if args.base is not None else None
        fixed = unpickable(sessions, cfg.selection) if cfg.model.inputs == 'auto' else None
        if base is None and fixed is not None and ranks.main:
            print(f'trendid train: {fixed[1]}', file=sys.stderr)
        checkpoint = Checkpointer()
        if args.checkpoint_every or args.resume:
            keys = [cache.key(s) if cache else session_key(s) for s in sessions]
            base_key = hashlib.sha256(args.base.read_bytes()).hexdigest() if base else ''
            checkpoint = Checkpointer(
                checkpoint_path(args.out),
                args.checkpoint_every,
                run_key(keys, cfg, ranks.world, base_key),
                ranks,
                resume=args.resume,
            )
            if args.resume and ranks.main:
                print(
                    f'trendid train: resumed from {checkpoint.resumed_from}'
                    if checkpoint.resumed_from
                    else f'trendid train: no {checkpoint.path} to resume from: starting afresh',
                    file=sys.stderr,
                )
        run = TrainRun(cache, checkpoint, ranks)
        model = select_and_train(
            sessions, cfg, base=base, progress=not args.no_progress and ranks.main, run=run
        )
        if ranks.main:
            model.save(args.out)
            checkpoint.remove()
    if not ranks.main:
        return 0
    info = model.info
    if model.selection is not None:
        print(model.selection.summary())
    if not model.config.region_mm:
        print(
            "trendid train: the sessions do not all state one 'mm_per_px': the checkpoint "
            'records no region size and the node cannot check a camera region against it '
            '(pass --mm-per-px)',
            file=sys.stderr,
        )
    region = f', region {model.config.region_mm:g} mm' if model.config.region_mm else ''
    procs = f' by {ranks.world} processes' if ranks.distributed else ''
    print(
        f'trained on {int(info["samples"])} grasps of {len(sessions)} sessions{procs} in '
        f'{info["seconds"]:.1f} s ({sessions[0].images_mm.shape[2]} x '
        f'{sessions[0].images_mm.shape[1]} px images{region}); wrote {args.out}'
    )
    return 0
