"""`trendid evaluate-generalisation`: how the volume-aware model generalises (issue 19, 5).

Physics variants, leave-one-factory-out and leave-one-condition-out, a calibration off by
+-20 % and a data-scaling table (`evaluation.generalisation`). Prints the tables (also written
next to the report as ``<stem>.txt``) and writes the JSON report (keys in INTERFACE.md
"Reports").
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed, refused, usage
from trendid_ros.cli.evaluate_lots import write_tables

if TYPE_CHECKING:
    from trendid_ros.cli.evaluate_lots import Tee
    from trendid_ros.evaluation.generalisation import GeneralisationConfig

HELP = (
    'evaluate how the volume-aware model generalises: physics variants, leave-one-factory-out '
    'and leave-one-condition-out, a calibration off by +-20 pct, MAE against training sessions; '
    'write a JSON report'
)

NO_WORLD = (
    "refused: its sections are the closed-form simulator's (physics variants of its law, its "
    'condition tables, its calibration); none is wired to a world file yet (docs/WORLD.md)'
)
"""Why ``--world`` is refused here."""

DEFAULTS = {'seed': 0, 'sim_seed': 0}
"""`GeneralisationConfig`'s defaults, as the options show them (test/test_cli_options.py)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-generalisation`."""
    options.add_out(parser, 'report (JSON)')
    options.add_quick(parser, '8 sessions, short training: checks that it runs')
    options.add_seed(parser, DEFAULTS['seed'], 'the splits')
    options.add_seed(parser, DEFAULTS['sim_seed'], 'the simulated datasets', '--sim-seed')
    options.add_world(parser, f'not here: {NO_WORLD}')
    options.add_threads(parser)


def config_from(args: argparse.Namespace) -> GeneralisationConfig:
    """The generalisation config the arguments describe."""
    from trendid_ros.evaluation.generalisation import GeneralisationConfig

    d = GeneralisationConfig()
    cfg = replace(d, seed=args.seed, sim=replace(d.sim, seed=args.sim_seed))
    return cfg.quick() if args.quick else cfg


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-generalisation`."""
    from trendid_ros.core.calibration import CalibrationError
    from trendid_ros.core.sim import SimConfigError
    from trendid_ros.evaluation.generalisation import (
        GeneralisationConfigError,
        run_generalisation,
    )
    from trendid_ros.evaluation.volume_density import VolumeDensityError

    if args.world is not None:
        raise usage(f'--world: {NO_WORLD}')
    with refused(GeneralisationConfigError, SimConfigError):
        cfg = config_from(args)
    options.apply_threads(args)

    def evaluate(tee: Tee) -> dict[str, Any]:
        with failed(VolumeDensityError, CalibrationError):
            return dict(run_generalisation(cfg, tee))

    return write_tables(args, evaluate)
