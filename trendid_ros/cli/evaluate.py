"""`trendid evaluate`: reproduce the paper's experiment on the simulator, write a JSON report.

``--world FILE``: the same experiment on the MuJoCo world of a world file
(`evaluation.world_backend`): its sessions (the world file's ``session`` section: sizes,
depths, target; ``--jobs`` processes, ``--cache``), its cells in the closed loop; no
``physics_oracle`` (the world has no closed-form E[w]: the report's ``world`` says why).
``--quick`` with ``--world`` keeps the world file's sizes (a tiny world is the smoke run) and
runs one split with short training, closed-loop runs as long as a session.

Prints each split's table as it finishes and the summary (mean +- std over splits); writes
the report (keys in INTERFACE.md "Reports") and the figures (PNG) next to it.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed, refused, usage

if TYPE_CHECKING:
    from trendid_ros.core.world import WorldConfig
    from trendid_ros.evaluation.config import EvalConfig

HELP = (
    'evaluate trend and the baselines on simulated sessions (prequential MAE/NLL/coverage, '
    'ablations, closed loop) and write a JSON report with figures'
)

PHYSICS_VARIANTS = ('base', 'round_jaws', 'compaction', 'surface_max')
"""`core.sim.PHYSICS_VARIANTS`, the first the default (test/test_cli_options.py checks)."""
DEFAULTS = {'splits': 5, 'shots': 5, 'ablation_splits': 3, 'seed': 0, 'sim_seed': 0}
"""`EvalConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate`."""
    options.add_out(parser, 'report (JSON)')
    parser.add_argument(
        '--figures',
        type=Path,
        metavar='DIR',
        help='folder for the PNG figures (default: <report stem>_figures next to the report)',
    )
    options.add_quick(parser, '8 sessions, 1 split, short training: checks that it runs')
    parser.add_argument(
        '--splits', type=int, metavar='N', help=f'held-out splits (default {DEFAULTS["splits"]})'
    )
    parser.add_argument(
        '--shots',
        type=int,
        metavar='M',
        help=f'shots before scoring (default {DEFAULTS["shots"]})',
    )
    parser.add_argument(
        '--ablation-splits',
        type=int,
        metavar='N',
        help=f'splits that also train the ablation models (default {DEFAULTS["ablation_splits"]})',
    )
    parser.add_argument(
        '--closed-loop-splits',
        type=int,
        metavar='N',
        help='only the first N splits also run the closed loop (default: every split; 0: none; '
        "the MuJoCo world's grasps cost seconds each)",
    )
    parser.add_argument(
        '--closed-loop-policies',
        type=_names,
        metavar='A,B,...',
        help='only these closed-loop policies (default: every one; the others are null in the '
        'report)',
    )
    options.add_seed(parser, DEFAULTS['seed'], 'the splits')
    options.add_seed(parser, DEFAULTS['sim_seed'], 'the simulated dataset', '--sim-seed')
    parser.add_argument(
        '--physics-variant',
        choices=PHYSICS_VARIANTS,
        default=PHYSICS_VARIANTS[0],
        help='grasp physics of the simulated dataset and closed-loop cells (default '
        '%(default)s; the others are cells the calibration does not describe exactly)',
    )
    options.add_world(
        parser,
        'its sessions and closed-loop cells (--sim-seed and --physics-variant are then the '
        "world file's; no physics_oracle)",
    )
    options.add_threads(parser)
    parser.add_argument('--progress', action='store_true', help='training progress bars')


def config_from(args: argparse.Namespace, world: WorldConfig | None = None) -> EvalConfig:
    """The evaluation config the arguments describe (on ``world``: its sizes and depths)."""
    from trendid_ros.evaluation.config import EvalConfig

    defaults = EvalConfig()
    if world is not None:
        from trendid_ros.evaluation.world_backend import world_sim

        cfg = replace(defaults, seed=args.seed, sim=world_sim(world, defaults.sim))
        if args.quick:  # the world file's sizes: the other shrinking of quick
            quick = cfg.quick()
            cfg = replace(quick, sim=cfg.sim, closed_loop_grasps=cfg.sim.grasps_per_session)
    else:
        sim = replace(defaults.sim, seed=args.sim_seed, physics_variant=args.physics_variant)
        cfg = replace(defaults, seed=args.seed, sim=sim)
        if args.quick:
            cfg = cfg.quick()
    if args.closed_loop_policies is not None:
        from trendid_ros.evaluation.experiment import POLICIES

        unknown = sorted(set(args.closed_loop_policies) - set(POLICIES))
        if unknown:
            raise usage(f'--closed-loop-policies: unknown {unknown}; known: {list(POLICIES)}')
    return replace(
        cfg,
        closed_loop_splits=args.closed_loop_splits,
        closed_loop_policies=args.closed_loop_policies,
        splits=cfg.splits if args.splits is None else args.splits,
        shots=cfg.shots if args.shots is None else args.shots,
        ablation_splits=cfg.ablation_splits
        if args.ablation_splits is None
        else args.ablation_splits,
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate`."""
    from trendid_ros.core.model.errors import ModelError
    from trendid_ros.core.sim import SimConfigError
    from trendid_ros.evaluation.config import EvalConfigError
    from trendid_ros.evaluation.harness import Harness
    from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report
    from trendid_ros.evaluation.run import run_evaluation

    world, harness = None, Harness(progress=args.progress)
    if args.world is not None:
        from trendid_ros.core.world import WorldFileError, load_world
        from trendid_ros.evaluation.world_backend import mujoco_world

        if args.jobs < 1:
            raise usage('--jobs must be >= 1')
        with refused(WorldFileError):
            world = load_world(args.world)
        harness = Harness(mujoco_world(world, args.jobs, args.cache, _progress), args.progress)
    with refused(EvalConfigError, SimConfigError):
        cfg = config_from(args, world)
    options.apply_threads(args)
    out: Path = args.out
    figures = args.figures or out.with_name(f'{out.stem}_figures')
    with failed(ReportError), failed(ModelError, prefix='model failed: '):
        ensure_writable(out)
        ensure_writable(figures / 'adaptation.png')
        report = run_evaluation(cfg, sys.stdout, figures, args.progress, harness)
        write_report(out, report)
    print(f'\nreport: {out}\nfigures: {figures}')
    return 0


def _names(text: str) -> tuple[str, ...]:
    """``a,b,c`` as a tuple of non-empty names."""
    names = tuple(n.strip() for n in text.split(',') if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f'{text!r}: expected names separated by commas')
    return names


def _progress(done: int, total: int) -> None:
    print(f'  world sessions: {done} / {total}', file=sys.stderr, flush=True)
