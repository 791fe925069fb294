"""`trendid evaluate-generalisation`: how the volume-aware model generalises (issue 19, 5).

Physics variants, leave-one-factory-out and leave-one-condition-out, a calibration off by
+-20 % and a data-scaling table (`evaluation.generalisation`). Prints the tables (also written
next to the report as ``<stem>.txt``) and writes the JSON report (keys in INTERFACE.md
"Reports").
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch

from trendid_ros.cli.errors import CliError, failed, refused, usage
from trendid_ros.cli.evaluate_lots import _Tee
from trendid_ros.core.calibration import CalibrationError
from trendid_ros.core.model.errors import ModelError
from trendid_ros.core.sim import SimConfigError
from trendid_ros.evaluation.generalisation import (
    GeneralisationConfig,
    GeneralisationConfigError,
    run_generalisation,
)
from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report
from trendid_ros.evaluation.volume_density import VolumeDensityError

HELP = (
    'evaluate how the volume-aware model generalises: physics variants, leave-one-factory-out '
    'and leave-one-condition-out, a calibration off by +-20 pct, MAE against training sessions; '
    'write a JSON report'
)

_DEFAULTS = GeneralisationConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-generalisation`."""
    parser.add_argument('--out', type=Path, required=True, metavar='FILE', help='report (JSON)')
    parser.add_argument(
        '--quick',
        action='store_true',
        help='smoke run (8 sessions, short training): checks that it runs, not results',
    )
    parser.add_argument(
        '--seed',
        type=int,
        default=_DEFAULTS.seed,
        help='seed of the splits (default %(default)s)',
    )
    parser.add_argument(
        '--sim-seed',
        type=int,
        default=_DEFAULTS.sim.seed,
        help='seed of the simulated datasets (default %(default)s)',
    )
    parser.add_argument(
        '--threads', type=int, default=1, metavar='N', help='torch threads (default %(default)s)'
    )


def config_from(args: argparse.Namespace) -> GeneralisationConfig:
    """The generalisation config the arguments describe."""
    cfg = replace(_DEFAULTS, seed=args.seed, sim=replace(_DEFAULTS.sim, seed=args.sim_seed))
    return cfg.quick() if args.quick else cfg


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-generalisation`."""
    with refused(GeneralisationConfigError, SimConfigError):
        cfg = config_from(args)
    if args.threads < 1:
        raise usage(f'--threads must be >= 1, got {args.threads}')
    torch.set_num_threads(args.threads)
    out: Path = args.out
    text = out.with_suffix('.txt')
    tee = _Tee()
    with (
        failed(ReportError),
        failed(ModelError, prefix='model failed: '),
        failed(VolumeDensityError, CalibrationError),
    ):
        ensure_writable(out)
        ensure_writable(text)
        report = run_generalisation(cfg, tee)
        write_report(out, report)
        try:
            text.write_text(tee.getvalue())
        except OSError as e:
            raise CliError(f'cannot write {text}: {e.strerror}') from e
    print(f'\nreport: {out}\ntables: {text}')
    return 0
