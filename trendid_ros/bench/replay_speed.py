"""Bag replay through the live node over DDS, as fast as the grasp cycle allows, and its memory.

`run_replay` at rate 0, ``replay_loops`` passes (all timed; the first also warms the node up)
into a ``grasp_weight_node`` process: ``replay.realtime_factor`` and ``node.rss_mb`` /
``peak_rss_mb`` (docs/BENCHMARKS.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.errors import BenchError
from trendid_ros.bench.memory import status_mb
from trendid_ros.nodes import process
from trendid_ros.nodes.bag_replayer import ReplayConfig, ReplayError, run_replay


def bench_replay(
    model_path: Path, bag: Path, cfg: BenchConfig, log_dir: Path
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``replay.{realtime_factor, labelled_grasps_sent, labelled_grasps_seen, ...}``, ``node``."""
    log = log_dir / 'grasp_weight_node.log'
    env = process.child_env()
    with process.RosProcess.module(
        process.NODE_MODULE, {'model_path': str(model_path)}, log, env=env
    ) as node:
        try:
            report = run_replay([bag], ReplayConfig(rate=0.0, loops=cfg.replay_loops))
        except ReplayError as e:
            raise BenchError(f'replay: {e}\nnode log {log}:\n{node.log_text()[-2000:]}') from e
        if node.poll() is not None:
            raise BenchError(f'the node exited with {node.poll()}:\n{node.log_text()[-2000:]}')
        rss, peak = status_mb(node.pid), status_mb(node.pid, 'VmHWM')
    r = report.as_dict()
    replay = {
        'realtime_factor': float(r['realtime_factor']),
        'labelled_grasps_sent': float(r['labelled_grasps_sent']),
        'labelled_grasps_seen': float(r['labelled_grasps_seen']),
        'trend_updates_seen': float(r['trend_updates_seen']),
        'images_undecided': float(r['images_undecided']),
        'bag_seconds': float(r['bag_seconds']),
        'wall_seconds': float(r['wall_seconds']),
        'round_trip_p50_ms': float(r['round_trip_ms_p50']),
        'round_trip_p99_ms': float(r['round_trip_ms_p99']),
        'loops': float(cfg.replay_loops),
    }
    return replay, {'rss_mb': rss, 'peak_rss_mb': peak}
