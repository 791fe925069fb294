# mypy: disable-error-code="no-untyped-call"
"""`trendid demo`: grasp_weight_node and sim_cell in closed loop over unseen environments.

Starts the processes itself (launch is not installable here): ``grasp_weight_node`` once,
then one ``sim_cell`` per environment (a seed the model never saw), resetting the Trend
between environments as an operator would for a new lot. One live line per grasp, a table at
the end. Every child is stopped on the way out (also on Ctrl-C or an error).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown
from std_srvs.srv import Trigger

from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.monitor import CellMonitor, CycleRecord

HELP = 'closed-loop demo: the node and the simulated cell over DDS on loopback'

UNSEEN_SEED = 90_000
"""Environment seeds of the demo start here, far from the training data's seeds."""

ENVIRONMENTS = (('f1', 'green_onion'), ('f2', 'chili'), ('f3', 'green_onion'), ('f1', 'chili'))
"""(factory, material) of the demo's environments, in order."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid demo`."""
    parser.add_argument(
        '--model', type=Path, metavar='FILE', help='checkpoint (default: train a quick one)'
    )
    parser.add_argument(
        '--out',
        type=Path,
        default=Path('out/demo'),
        metavar='DIR',
        help='directory for the model, logs and results (default %(default)s)',
    )
    parser.add_argument(
        '--environments',
        type=int,
        default=3,
        metavar='N',
        help=f'unseen environments to run, at most {len(ENVIRONMENTS)} (default %(default)s)',
    )
    parser.add_argument(
        '--grasps', type=int, default=30, metavar='N', help='grasps per environment'
    )
    parser.add_argument(
        '--period',
        type=float,
        default=0.0,
        metavar='S',
        help='wall seconds between grasps (default %(default)s: as fast as possible)',
    )


def _quick_model(out: Path) -> Path:
    """Train a small model on simulated sessions (cached in ``out``)."""
    from trendid_ros.core.model.training import TrainConfig, train_model
    from trendid_ros.core.sim import generate_dataset

    path = out / 'demo_model.pt'
    if path.exists():
        return path
    print(f'training a quick model into {path} ...', flush=True)
    sessions = generate_dataset(SimConfig(sessions_per_material=4, grasps_per_session=45))
    train_model(sessions, TrainConfig().quick(), progress=True).save(path)
    return path


@dataclass
class _Env:
    name: str
    records: list[CycleRecord]


def _line(i: int, r: CycleRecord, target: float, tol: float) -> str:
    ok = abs(r.weight_g - target) <= tol
    return (
        f'  grasp {i:3d}: depth {r.executed_mm:5.1f} mm  predicted {r.mean_g:6.2f} +- '
        f'{r.std_g:5.2f} g  weighed {r.weight_g:6.2f} g  {"in" if ok else "OUT of"} tolerance'
    )


def _table(envs: list[_Env], target: float, tol: float, shots: int = 5) -> str:
    rows = [f'{"environment":28s} {"grasps":>6s} {"success":>8s} {"MAE 1-5":>8s} {"MAE 6-":>8s}']
    for e in envs:
        w = np.array([r.weight_g for r in e.records])
        mu = np.array([r.mean_g for r in e.records])
        err = np.abs(w - mu)
        ok = np.abs(w - target) <= tol
        late = float(err[shots:].mean()) if len(err) > shots else math.nan
        rows.append(
            f'{e.name:28s} {len(w):6d} {ok.mean() if len(w) else math.nan:8.2f} '
            f'{err[:shots].mean() if len(w) else math.nan:8.2f} {late:8.2f}'
        )
    return '\n'.join(rows)


def _wait_for(
    ready: Callable[[], bool], timeout_s: float, what: str, node: process.RosProcess
) -> None:
    deadline = time.monotonic() + timeout_s
    while not ready():
        if node.poll() is not None:
            raise RuntimeError(f'grasp_weight_node exited:\n{node.log_text()[-2000:]}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'timed out after {timeout_s:g} s waiting for {what}')
        time.sleep(0.05)


def _reset(node: CellMonitor) -> None:
    client = node.create_client(Trigger, topics.RESET_TREND_SERVICE)
    if not client.wait_for_service(timeout_sec=10.0):
        raise RuntimeError(f'{topics.RESET_TREND_SERVICE} is not available')
    done = threading.Event()
    client.call_async(Trigger.Request()).add_done_callback(lambda _: done.set())
    done.wait(5.0)
    node.destroy_client(client)


def run(args: argparse.Namespace) -> int:
    """Run `trendid demo`."""
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    model = args.model or _quick_model(out)
    sim = SimConfig()
    target, tol = sim.target_weight_g, sim.tolerance_g
    n_env = max(1, min(args.environments, len(ENVIRONMENTS)))
    env = process.child_env()  # isolates this process too, before rclpy starts
    children: list[process.RosProcess] = []
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=context)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    envs: list[_Env] = []
    try:
        node = process.RosProcess.module(
            process.NODE_MODULE,
            {
                'model_path': str(Path(model).resolve()),
                'target_weight_g': target,
                'tolerance_g': tol,
            },
            out / 'grasp_weight_node.log',
            env=env,
        )
        children.append(node)
        current: list[CycleRecord] = []

        def on_cycle(r: CycleRecord) -> None:
            current.append(r)
            print(_line(len(current), r, target, tol), flush=True)

        monitor = CellMonitor(on_cycle, context=context)
        executor.add_node(monitor)
        spinner.start()
        for k, (factory, material) in enumerate(ENVIRONMENTS[:n_env]):
            seed = UNSEEN_SEED + k
            name = f'{factory}_{material}_seed{seed}'
            if k:
                _reset(monitor)
            _wait_for(monitor.hears_node, 30.0, 'the node to be discovered', node)
            print(f'environment {k + 1}/{n_env}: {name} (target {target:g} +- {tol:g} g)')
            current = []
            cell = process.RosProcess.module(
                process.SIM_CELL_MODULE,
                {
                    'factory': factory,
                    'material': material,
                    'seed': seed,
                    'grasps': args.grasps,
                    'period_s': float(args.period),
                    'min_subscribers': 2,  # the node and our monitor
                },
                out / f'sim_cell_{k}.log',
                env=env,
            )
            children.append(cell)
            deadline = time.monotonic() + 120.0 + args.grasps * (args.period + 2.0)
            while cell.poll() is None and time.monotonic() < deadline:
                if node.poll() is not None:
                    raise RuntimeError(f'grasp_weight_node exited:\n{node.log_text()[-2000:]}')
                time.sleep(0.1)
            cell.stop()
            time.sleep(0.2)  # the last weight's line
            envs.append(_Env(name, list(current)))
        print(_table(envs, target, tol))
        return 0
    except (RuntimeError, OSError) as e:
        print(f'trendid demo: {e}', file=sys.stderr)
        return 1
    finally:
        executor.shutdown(timeout_sec=2.0)
        if spinner.is_alive():
            spinner.join(2.0)
        for child in reversed(children):
            child.stop()
        try_shutdown(context=context)
