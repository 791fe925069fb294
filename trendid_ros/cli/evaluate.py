"""`trendid evaluate`: reproduce the paper's experiment on the simulator, write a JSON report.

Prints each split's table as it finishes and the summary (mean +- std over splits); writes
the report (keys in INTERFACE.md "Reports") and the figures (PNG) next to it.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import torch

from trendid_ros.cli.errors import failed, refused, usage
from trendid_ros.core.model.errors import ModelError
from trendid_ros.core.sim import PHYSICS_VARIANTS, SimConfigError
from trendid_ros.evaluation.config import EvalConfig, EvalConfigError
from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report
from trendid_ros.evaluation.run import run_evaluation

HELP = (
    'evaluate trend and the baselines on simulated sessions (prequential MAE/NLL/coverage, '
    'ablations, closed loop) and write a JSON report with figures'
)

_DEFAULTS = EvalConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate`."""
    parser.add_argument('--out', type=Path, required=True, metavar='FILE', help='report (JSON)')
    parser.add_argument(
        '--figures',
        type=Path,
        metavar='DIR',
        help='folder for the PNG figures (default: <report stem>_figures next to the report)',
    )
    parser.add_argument(
        '--quick',
        action='store_true',
        help='smoke run (8 sessions, 1 split, short training): checks that it runs, not results',
    )
    parser.add_argument(
        '--splits', type=int, metavar='N', help=f'held-out splits (default {_DEFAULTS.splits})'
    )
    parser.add_argument(
        '--shots', type=int, metavar='M', help=f'shots before scoring (default {_DEFAULTS.shots})'
    )
    parser.add_argument(
        '--ablation-splits',
        type=int,
        metavar='N',
        help=f'splits that also train the ablation models (default {_DEFAULTS.ablation_splits})',
    )
    parser.add_argument(
        '--seed', type=int, default=_DEFAULTS.seed, help='seed of the splits (default %(default)s)'
    )
    parser.add_argument(
        '--sim-seed',
        type=int,
        default=_DEFAULTS.sim.seed,
        help='seed of the simulated dataset (default %(default)s)',
    )
    parser.add_argument(
        '--physics-variant',
        choices=PHYSICS_VARIANTS,
        default=_DEFAULTS.sim.physics_variant,
        help='grasp physics of the simulated dataset and closed-loop cells (default '
        '%(default)s; the others are cells the calibration does not describe exactly)',
    )
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        metavar='N',
        help='torch threads (default %(default)s: the per-grasp work is tiny, and extra threads '
        'only spin on a busy machine)',
    )
    parser.add_argument('--progress', action='store_true', help='training progress bars')


def config_from(args: argparse.Namespace) -> EvalConfig:
    """The evaluation config the arguments describe."""
    sim = replace(_DEFAULTS.sim, seed=args.sim_seed, physics_variant=args.physics_variant)
    cfg = replace(_DEFAULTS, seed=args.seed, sim=sim)
    if args.quick:
        cfg = cfg.quick()
    return replace(
        cfg,
        splits=cfg.splits if args.splits is None else args.splits,
        shots=cfg.shots if args.shots is None else args.shots,
        ablation_splits=cfg.ablation_splits
        if args.ablation_splits is None
        else args.ablation_splits,
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate`."""
    with refused(EvalConfigError, SimConfigError):
        cfg = config_from(args)
    if args.threads < 1:
        raise usage(f'--threads must be >= 1, got {args.threads}')
    torch.set_num_threads(args.threads)
    out: Path = args.out
    figures = args.figures or out.with_name(f'{out.stem}_figures')
    with failed(ReportError), failed(ModelError, prefix='model failed: '):
        ensure_writable(out)
        ensure_writable(figures / 'adaptation.png')
        report = run_evaluation(cfg, sys.stdout, figures, progress=args.progress)
        write_report(out, report)
    print(f'\nreport: {out}\nfigures: {figures}')
    return 0
