"""`trendid train`: train the grasp-weight model from session bags or freshly simulated data."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import torch

from trendid_ros.bagio import BagError, TopicConfig, read_session
from trendid_ros.cli import bag_topics
from trendid_ros.core.model import GraspModel, ModelError, TrainConfig, train_model
from trendid_ros.core.model.config import INPUT_CHOICES
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, SimConfigError, generate_dataset

HELP = 'train the grasp-weight model (F, G and the Trend trajectories) and write a checkpoint'

_TRAIN = TrainConfig()
_SIM = SimConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid train`."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument(
        '--bags', type=Path, metavar='DIR', help='train on every session bag under DIR'
    )
    src.add_argument(
        '--sim', action='store_true', help='train on freshly simulated sessions (--seed, ...)'
    )
    parser.add_argument(
        '--out', type=Path, required=True, metavar='FILE', help='checkpoint to write'
    )
    parser.add_argument(
        '--seed', type=int, default=_SIM.seed, metavar='N', help='simulator seed (--sim)'
    )
    parser.add_argument(
        '--sessions',
        type=int,
        default=_SIM.sessions_per_material,
        metavar='N',
        help='simulated sessions per material (--sim, default %(default)s)',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        default=_SIM.grasps_per_session,
        metavar='N',
        help='labelled grasps per simulated session (--sim, default %(default)s)',
    )
    parser.add_argument(
        '--trend-dim',
        type=int,
        default=_TRAIN.model.trend_dim,
        metavar='D',
        help='dimension of the Trend ID (0: no Trend; default %(default)s)',
    )
    parser.add_argument(
        '--inputs',
        choices=INPUT_CHOICES,
        default=_TRAIN.model.inputs,
        help='what the model sees of an image: auto (pick volume or both, and the CNN-feature '
        'noise, by online NLL on held-out training sessions, then train the pick on all), '
        "both (CNN features and footprint volumes, which need each session's cell calibration, "
        'as bags from `trendid simulate` carry), volume, or cnn (the CNN only; for bags without '
        'a calibration) (default %(default)s)',
    )
    parser.add_argument(
        '--stage1-epochs',
        type=int,
        default=_TRAIN.stage1_epochs,
        metavar='N',
        help='most epochs of stage 1, the CNN (default %(default)s)',
    )
    parser.add_argument(
        '--stage2-epochs',
        type=int,
        default=_TRAIN.stage2_epochs,
        metavar='N',
        help='most epochs of stage 2, head and Trends (default %(default)s)',
    )
    parser.add_argument(
        '--train-seed', type=int, default=_TRAIN.seed, metavar='N', help='training seed'
    )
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
        'checks a camera region against; simulated sessions state it)',
    )
    parser.add_argument('--quick', action='store_true', help='a few epochs only (smoke tests)')
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        metavar='N',
        help='torch threads; the small convolutions gain nothing from more, and on a busy '
        '2-core machine 2 threads took twice as long as 1 (default %(default)s; 0: torch '
        'chooses)',
    )
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    bag_topics.configure(parser)


def _bag_paths(root: Path) -> list[Path]:
    """Every rosbag2 directory (with metadata.yaml) and loose .mcap file under root, sorted."""
    dirs = sorted({p.parent for p in root.rglob('metadata.yaml')})
    loose = [p for p in sorted(root.rglob('*.mcap')) if not any(d in p.parents for d in dirs)]
    return dirs + loose


def _read_bags(root: Path, topics: TopicConfig) -> list[Session]:
    if not root.is_dir():
        raise BagError(f'{root}: no such directory')
    paths = _bag_paths(root)
    if not paths:
        raise BagError(f'{root}: no rosbag2 bags under it')
    sessions = []
    for path in paths:
        result = read_session(path, topics=topics)
        print(result.summary(), file=sys.stderr)
        if len(result.session):
            sessions.append(result.session)
    return sessions


def state_mm_per_px(sessions: list[Session], mm_per_px: float) -> None:
    """Give every session without an ``mm_per_px`` fact this one; ModelInputError on a clash."""
    if not mm_per_px > 0:
        raise ModelInputError(f'--mm-per-px must be > 0, got {mm_per_px}')
    for s in sessions:
        stated = s.facts.setdefault('mm_per_px', repr(mm_per_px))
        if stated != repr(mm_per_px):
            raise ModelInputError(
                f'session {s.name} states mm_per_px {stated}, --mm-per-px says {mm_per_px}'
            )


def run(args: argparse.Namespace) -> int:
    """Run `trendid train`: load or simulate sessions, train, write the checkpoint."""
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:
        if args.sim:
            sim = SimConfig(
                seed=args.seed,
                sessions_per_material=args.sessions,
                grasps_per_session=args.grasps,
            )
            sessions = generate_dataset(sim)
        else:
            sessions = _read_bags(args.bags, bag_topics.topic_config(args))
        if args.mm_per_px is not None:
            state_mm_per_px(sessions, args.mm_per_px)
        cfg = replace(
            _TRAIN,
            model=replace(_TRAIN.model, trend_dim=args.trend_dim, inputs=args.inputs),
            seed=args.train_seed,
            stage1_epochs=args.stage1_epochs,
            stage2_epochs=args.stage2_epochs,
        )
        if args.quick:
            cfg = cfg.quick()
        base = GraspModel.load(args.base) if args.base is not None else None
        model = train_model(sessions, cfg, base=base, progress=not args.no_progress)
        model.save(args.out)
    except (BagError, ModelError, SimConfigError, OSError) as err:
        print(f'trendid train: {err}', file=sys.stderr)
        return 1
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
    print(
        f'trained on {int(info["samples"])} grasps of {len(sessions)} sessions in '
        f'{info["seconds"]:.1f} s; wrote {args.out}'
    )
    return 0
