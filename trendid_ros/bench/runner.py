"""`run_bench`: every benchmark in one run on this machine, into one report.

Order: machine facts; the command line's start-up (``trendid --help``, bench/cli_help.py);
training (its model serves the rest, saved and loaded as the node loads it); decision latency;
online update; bag replay through the live node and the node's memory; several cells in one
``fleet_host`` (memory, one cell's latency); the MuJoCo world's cost per grasp beside the
closed-form simulator's (bench/world.py); the checks against the targets. The replayed bag is
``bag``, or one unseen simulated 45-grasp session written with the cell's timing.
``model`` (``trendid bench --model``): the checkpoint the decision and update rows time
instead of the trained one (the fine-tune baselines' no-trend base is then trained over it);
training, replay and the fleet keep the trained one (``models`` in the report says which
served what).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from trendid_ros.bagio import write_session
from trendid_ros.bench.cli_help import bench_cli_help
from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.data import unseen_sessions
from trendid_ros.bench.decision import bench_decision
from trendid_ros.bench.fleet_host_load import bench_fleet
from trendid_ros.bench.machine import machine_facts
from trendid_ros.bench.replay_speed import bench_replay
from trendid_ros.bench.report import Report, checks
from trendid_ros.bench.train import bench_train
from trendid_ros.bench.update import bench_update
from trendid_ros.bench.world import bench_world
from trendid_ros.core.machine import load_average
from trendid_ros.core.model.grasp_model import GraspModel


def run_bench(
    cfg: BenchConfig,
    quick: bool = False,
    bag: Path | None = None,
    log: Callable[[str], None] = print,
    model: Path | None = None,
    subcommands: Sequence[str] = (),
) -> Report:
    """The report (INTERFACE.md's keys, plus details and ``checks``); ``log`` gets progress.

    ``subcommands``: those whose ``--help`` the ``cli`` row times (`cli.main.SUBCOMMANDS`).
    """
    report: Report = {'quick': quick, 'machine': machine_facts()}
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='trendid_bench_') as tmp:
        work = Path(tmp)
        log(f'cli: trendid [COMMAND] --help x {cfg.help_reps}')
        report['cli'] = bench_cli_help(cfg, subcommands)
        log(f'  slowest {report["cli"]["slowest"]}: {report["cli"]["help_s"]:.3f} s')
        log('train: the paper-sized data' if not quick else 'train: small data (quick)')
        given = GraspModel.load(model) if model is not None else None
        trained, base, report['train'] = bench_train(cfg, given)
        log(f'  {report["train"]["seconds"]:.1f} s')
        model_path = work / 'model.pt'
        trained.save(model_path)
        timed = model if model is not None else model_path
        served = GraspModel.load(timed)
        report['models'] = {
            'decision_update': str(model) if model is not None else 'trained',
            'decision_update_inputs': served.config.inputs,
            'trained_inputs': trained.config.inputs,
        }
        sessions = unseen_sessions(cfg)
        log(f'decision: {timed}, K = {cfg.num_candidates}, {cfg.decision_reps} images')
        report['decision'] = bench_decision(timed, sessions, cfg)
        log(f'  p99 {report["decision"]["p99_ms"]:.3f} ms')
        log(f'update: {len(sessions)} sessions x {len(sessions[0])} grasps')
        report['update'] = bench_update(served, base, sessions, cfg)
        log(f'  p99 {report["update"]["p99_ms"]:.3f} ms')
        if bag is None:
            bag = write_session(sessions[0], work / 'bags')
        log(f'replay: {bag} x {cfg.replay_loops} through a live grasp_weight_node')
        report['replay'], report['node'] = bench_replay(model_path, bag, cfg, work)
        log(f'  x{report["replay"]["realtime_factor"]:.1f} real time')
        log(f'fleet: 1, then {cfg.fleet_cells} cells in one fleet_host, {cfg.fleet_rate_hz:g} Hz')
        report['fleet'] = bench_fleet(model_path, sessions, cfg, work)
        log(f'  RSS x{report["fleet"]["rss_ratio"]:.2f}, p99 x{report["fleet"]["p99_ratio"]:.2f}')
    log(f'world: {cfg.world_grasps} MuJoCo grasps beside {cfg.sim_grasps} closed-form ones')
    report['world'] = world = bench_world(cfg)
    log(f'  {world["grasp_wall_s"]:.2f} s a grasp ({world["grasp_cpu_s"]:.2f} s CPU)')
    report['machine']['load_average_end'] = load_average()
    report['machine']['bench_seconds'] = time.perf_counter() - start
    report['checks'] = checks(report)
    return report
