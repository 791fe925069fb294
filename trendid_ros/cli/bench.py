"""`trendid bench`: measure decision, update, training, replay and memory against the targets."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed, usage

HELP = (
    'benchmark decision latency (K candidates, vs naive), the online Trend update (vs '
    'fine-tuning), training time, bag replay through the live node, and node memory'
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid bench`."""
    options.add_out(parser, 'write the report as JSON')
    options.add_quick(parser, 'few repetitions and a small training: not the figures to report')
    parser.add_argument(
        '--bag',
        type=Path,
        metavar='BAG',
        help='session bag to replay (default: an unseen simulated 45-grasp session)',
    )
    parser.add_argument(
        '--model',
        type=Path,
        metavar='FILE',
        help='checkpoint the decision and update rows time (default: the one the bench '
        'trains; e.g. models/default.pt); training, replay and fleet keep the trained one; '
        "with --packs: the node's model (default: the shipped models/default.pt)",
    )
    parser.add_argument(
        '--packs',
        action='store_true',
        help='instead: the packs through the live node (grasp_weight_node and sim_cell '
        'processes, 5 unseen environments x 90 grasps per pack policy; --quick: 1 x 10), the '
        "node's own lot compliance (bench/node_packs.py; e.g. --out docs/results/node_packs.json)",
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid bench`; 0 whether or not targets are met (the table says)."""
    # Imported here: torch, rclpy and the node load only when the benchmark runs.
    from trendid_ros.bench.config import BenchConfig
    from trendid_ros.bench.errors import BenchError
    from trendid_ros.bench.report import table
    from trendid_ros.bench.runner import run_bench
    from trendid_ros.cli.main import SUBCOMMANDS
    from trendid_ros.core.model.errors import CheckpointError

    if args.packs:
        return _packs(args)
    cfg = BenchConfig().quick() if args.quick else BenchConfig()
    if args.bag is not None and not args.bag.exists():
        raise usage(f'--bag {args.bag}: no such bag')
    if args.model is not None and not args.model.is_file():
        raise usage(f'--model {args.model}: no such file')
    with failed(BenchError), failed(CheckpointError, prefix=f'--model {args.model}: '):
        report = run_bench(
            cfg,
            args.quick,
            args.bag,
            lambda line: print(line, file=sys.stderr),
            args.model,
            SUBCOMMANDS,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + '\n')
    print(table(report))
    print(f'report: {args.out}')
    return 0


def _packs(args: argparse.Namespace) -> int:
    """``trendid bench --packs``: `bench.node_packs` into ``--out``, its table printed."""
    from trendid_ros.bench.errors import BenchError
    from trendid_ros.bench.node_packs import DEFAULT_MODEL, NodePacksConfig, run_node_packs, table

    if args.bag is not None:
        raise usage('--bag: not with --packs (the cells are simulated)')
    model = args.model if args.model is not None else DEFAULT_MODEL
    if not model.is_file():
        raise usage(f'--model {model}: no such file')
    cfg = NodePacksConfig(model=model)
    if args.quick:
        cfg = NodePacksConfig(model=model, environments=1, grasps=10)
    with failed(BenchError):
        report = run_node_packs(cfg, lambda line: print(line, file=sys.stderr))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + '\n')
    print(table(report))
    print(f'report: {args.out}')
    return 0
