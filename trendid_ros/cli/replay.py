"""`trendid replay`: play session bags into the live node and report its online metrics."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from trendid_ros.cli import bag_topics, options, scale_options
from trendid_ros.cli.errors import USAGE, CliError

if TYPE_CHECKING:
    from tqdm import tqdm

    from trendid_ros.nodes import process
    from trendid_ros.nodes.bag_replayer import GraspRecord, ImageRejection, ReplayReport

HELP = (
    'play session bags into grasp_weight_node with their recorded timing and report its '
    "online metrics (MAE, NLL, coverage of the prediction made for each grasp's image)"
)

LOOP_FOREVER = 10**9
"""Passes of ``--loop`` (until Ctrl-C)."""
DEFAULTS = {'wait': 30.0, 'max_rejected': 20}
"""`ReplayConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid replay`."""
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG', help='rosbag2 session bags')
    parser.add_argument(
        '--rate',
        type=float,
        default=1.0,
        metavar='R',
        help='speed factor of the recorded timing; 0: as fast as the grasp cycle allows '
        '(default %(default)s)',
    )
    loop = parser.add_mutually_exclusive_group()
    loop.add_argument('--loop', action='store_true', help='repeat until Ctrl-C')
    loop.add_argument('--loops', type=int, default=1, metavar='N', help='repeat N times')
    parser.add_argument(
        '--record',
        type=Path,
        metavar='OUT',
        help='record what was sent and what the node published into a new MCAP bag OUT',
    )
    parser.add_argument(
        '--model',
        type=Path,
        metavar='FILE',
        help='start grasp_weight_node with this checkpoint (on a private DDS domain) instead '
        'of talking to a running one',
    )
    parser.add_argument(
        '--calibration',
        type=Path,
        metavar='FILE',
        help='the cell calibration (YAML or JSON) the node started by --model takes; default: '
        "the one the first bag records (the bags of one cell: replay another cell's apart)",
    )
    parser.add_argument(
        '--state-dir', type=Path, metavar='DIR', help='state_dir of the node started by --model'
    )
    parser.add_argument(
        '--param',
        action='append',
        default=[],
        metavar='NAME=VALUE',
        help='another parameter of the node started by --model (repeatable)',
    )
    parser.add_argument(
        '--no-reset',
        action='store_true',
        help='do not reset the Trend state between bags and passes (default: each pass over a '
        'bag is a new environment)',
    )
    parser.add_argument(
        '--wait',
        type=float,
        default=DEFAULTS['wait'],
        metavar='S',
        help='seconds to wait for the node to appear (default %(default)s)',
    )
    parser.add_argument(
        '--max-rejected',
        type=int,
        default=DEFAULTS['max_rejected'],
        metavar='N',
        help='stop after N images in a row that the node rejected (0: never; default %(default)s)',
    )
    options.add_out(parser, 'write the report as JSON', required=False)
    parser.add_argument('--quiet', action='store_true', help='no line per grasp')
    parser.add_argument(
        '--no-progress', action='store_true', help='no progress bar (recorded seconds played)'
    )
    bag_topics.configure(parser)
    scale_options.configure(parser)


def _param(text: str) -> tuple[str, process.ParamValue]:
    name, sep, raw = text.partition('=')
    if not sep or not name:
        raise ValueError(f'--param {text!r}: expected NAME=VALUE')
    value: process.ParamValue = raw
    for kind in (int, float):
        try:
            value = kind(raw)
            break
        except ValueError:
            continue
    if raw.lower() in ('true', 'false'):
        value = raw.lower() == 'true'
    return name, value


def _summary(report: ReplayReport) -> str:
    r = report.as_dict()
    rejected = ', '.join(f'{k} x{n}' for k, n in r['rejected_reasons'].items())
    unpaired = ', '.join(f'{k} x{n}' for k, n in r['weights_unpaired'].items())
    return (
        f'labelled grasps sent {r["labelled_grasps_sent"]}, seen by the node '
        f'{r["labelled_grasps_seen"]} (Trend updates {r["trend_updates_seen"]}); images '
        f'{r["images_sent"]}, undecided {r["images_undecided"]}, rejected by the node '
        f'{r["images_rejected"]}{f" ({rejected})" if rejected else ""}; scale messages '
        f'{r["scale_samples"]}, labelling no grasp: {unpaired or "none"}\n'
        f"online prediction of each grasp's image: MAE {r['mae_g']:.3f} g, NLL "
        f'{r["nll"]:.3f}, coverage90 {r["coverage90"]:.3f}\n'
        f'{r["bag_seconds"]:.1f} s of recording in {r["wall_seconds"]:.2f} s '
        f'(x{r["realtime_factor"]:.1f}); image -> decision p50 {r["round_trip_ms_p50"]:.1f} ms'
    )


def _node_params(args: argparse.Namespace) -> dict[str, process.ParamValue]:
    """Parameters of the node --model starts: scale form, calibration, then --param.

    The cell calibration is --calibration's, else the one the first bag records.
    """
    from trendid_ros.bagio.reader import bag_calibration
    from trendid_ros.cli.calibration_file import load_calibration
    from trendid_ros.nodes.cell_calibration import as_params

    params: dict[str, process.ParamValue] = {
        'model_path': str(args.model.resolve()),
        'scale_msg_type': args.scale_type,
    }
    if args.scale_mode == 'stream':
        params.update(
            scale_mode='stream',
            scale_settle_tolerance_g=float(args.settle_tolerance),
            scale_settle_s=float(args.settle_time),
            scale_min_step_g=float(args.min_step),
        )
    if args.state_dir is not None:
        params['state_dir'] = str(args.state_dir.resolve())
    cal = load_calibration(args.calibration) if args.calibration else bag_calibration(args.bags[0])
    if cal is not None:
        params.update(as_params(cal))
    params.update(dict(_param(p) for p in args.param))
    params['model_path'] = str(args.model.resolve())
    return params


def _progress_bar(total_s: float, disable: bool) -> tqdm[None]:
    """Recorded seconds played of total_s (no total when looping until Ctrl-C), on stderr."""
    from tqdm import tqdm

    return tqdm(
        total=round(total_s, 1) if total_s < LOOP_FOREVER else None,
        desc='replay',
        unit='s',
        file=sys.stderr,
        disable=disable,
        mininterval=1.0,
        bar_format='{desc}: {n:.0f}/{total_fmt} s of recording [{elapsed}<{remaining}] {postfix}',
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid replay`."""
    from tqdm import tqdm

    from trendid_ros.bagio import BagError
    from trendid_ros.nodes import process
    from trendid_ros.nodes.bag_replayer import (
        NodeExitedError,
        ReplayConfig,
        ReplayError,
        grasp_line,
        run_replay,
    )

    node = None
    bars: list[tqdm[None]] = []  # made at the first message played
    try:
        cfg = ReplayConfig(
            rate=max(args.rate, 0.0),
            loops=LOOP_FOREVER if args.loop else args.loops,
            reset_between_bags=not args.no_reset,
            discovery_timeout_s=args.wait,
            max_rejected_in_a_row=max(args.max_rejected, 0),
            bag_topics=bag_topics.topic_config(args),
            scale_mode=args.scale_mode,
            settle=scale_options.settle_config(args),
        )
        if args.model is not None:
            log = Path(tempfile.mkdtemp(prefix='trendid_replay_')) / 'grasp_weight_node.log'
            node = process.RosProcess.module(process.NODE_MODULE, _node_params(args), log)
            print(f'started grasp_weight_node (pid {node.pid}, log {log})', file=sys.stderr)

        def live(i: int, g: GraspRecord) -> None:
            if not args.quiet:
                tqdm.write(grasp_line(i, g), file=sys.stdout)

        def refused(r: ImageRejection) -> None:
            tqdm.write(r.line(), file=sys.stderr)

        def progress(r: ReplayReport) -> None:
            if not bars:
                bars.append(_progress_bar(r.bag_seconds_total, args.no_progress))
            bars[0].set_postfix_str(f'{len(r.grasps)} grasps', refresh=False)
            bars[0].update(r.bag_seconds + r.partial_bag_s - bars[0].n)

        exited = node.exit_reason if node is not None else None
        report = run_replay(
            args.bags,
            cfg,
            args.record,
            live,
            node_exited=exited,
            on_rejected=refused,
            on_progress=progress,
        )
    except (BagError, ValueError) as e:  # SettleConfigError too
        raise CliError(str(e), USAGE) from e
    except NodeExitedError as e:
        raise CliError(str(e)) from e
    except ReplayError as e:
        if node is not None and node.poll() is not None:
            tail = node.log_text()[-2000:]
            raise CliError(f'{e}\nthe node exited with {node.poll()}:\n{tail}') from e
        raise CliError(str(e)) from e
    finally:  # the bars close before any error is printed
        for bar in bars:
            bar.close()
        if node is not None:
            node.stop()
    print(_summary(report))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report.as_dict(), indent=2) + '\n')
    if args.record is not None:
        print(f'recorded {args.record}')
    lost = report.labelled_grasps_seen < report.labelled_grasps_sent
    return 1 if lost and not report.interrupted else 0
