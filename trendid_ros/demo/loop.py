# mypy: disable-error-code="no-untyped-call"
"""``trendid demo``: the Trend and the no-Trend model in closed loop, a scenario of the driver.

Each model gets a station: a `host.CellHost` serving one cell named after the method
(``/trend``, ``/no_trend``), both hosts started at once (they load in parallel); the Trend
station also listens to every ``trend/state`` and ``trend/lot_change`` (`TrendLog`). For each
environment, each station in turn runs a ``sim_cell`` with the environment's seed, date and
condition (`CellHost.run_lots`: unannounced, every grasp checked against the simulator
replayed on its depths); the nodes start with the first environment's cell calibration, and
each ``sim_cell`` sets its own factory's before its first image, so a model that computes
footprint volumes sees each gripper's. Nobody resets the Trend between environments: the lot
changes are unannounced, and the nodes (lot detection on, journals and lot libraries in
``OUT/state_<method>/<method>``, emptied at the start) must notice them themselves. After a
cell exits, the station waits for the Trend update of its last grasp.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from contextlib import ExitStack
from functools import partial
from pathlib import Path

import numpy as np
from rclpy.context import Context
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from trendid_interfaces.msg import LotChange

from trendid_ros.core.lots import LotConfig
from trendid_ros.demo.config import LABELS, DemoConfig, DemoError, Environment
from trendid_ros.demo.host import CellHost, HostConfig, Meeting
from trendid_ros.demo.results import LotNote, Run
from trendid_ros.demo.sim_check import replay, stamps
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.monitor import CycleRecord


class TrendLog(Node):
    """Every ``trend/state`` z and ``trend/lot_change`` of one node (thread-safe reads)."""

    def __init__(self, context: Context, namespace: str) -> None:
        super().__init__('trendid_demo_trend_log', context=context, namespace=namespace)
        self._lock = threading.Lock()
        self._z: list[np.ndarray] = []
        self._lots: list[LotChange] = []
        self.create_subscription(
            Float64MultiArray, topics.TREND, self._on_trend, topics.TREND_LISTENER_QOS
        )
        self.create_subscription(LotChange, topics.LOT_CHANGE, self._on_lot, topics.LOT_QOS)

    def _on_lot(self, msg: LotChange) -> None:
        with self._lock:
            self._lots.append(msg)

    def lots(self, stamps_s: np.ndarray) -> tuple[LotNote, ...]:
        """The lot changes stamped with one of ``stamps_s`` (a run's images), as notes."""
        with self._lock:
            msgs = list(self._lots)
        index = {float(t): k for k, t in enumerate(stamps_s)}
        notes = []
        for m in msgs:
            k = index.get(ros_messages.stamp_to_s(m.header.stamp))
            if k is not None:
                notes.append(LotNote(k + 1, m.reason, m.score, m.onset, m.ended_lot, m.component))
        return tuple(notes)

    def _on_trend(self, msg: Float64MultiArray) -> None:
        z = ros_messages.trend_from_msg(msg)[0].copy()
        with self._lock:
            self._z.append(z)

    def count(self) -> int:
        """Messages so far."""
        with self._lock:
            return len(self._z)

    def has(self, n: int) -> bool:
        """True once ``n`` messages have come."""
        return self.count() >= n

    def since(self, start: int) -> np.ndarray:
        """(m, d) z of the messages from index ``start`` on."""
        with self._lock:
            rows = self._z[start:]
        return np.array(rows) if rows else np.zeros((0, 0))


def run_loops(
    cfg: DemoConfig, models: dict[str, Path], out: Path, log: Callable[[str], None] = print
) -> list[Run]:
    """Every environment on every station (module docstring), in order; one `Run` each."""
    sim = cfg.sim
    envs = cfg.envs()  # on a world: a pour per environment, so once
    first = envs[0].factory
    calibration = sim.calibration(first) if cfg.world is None else cfg.world.calibration(first)
    with ExitStack() as stack:
        hosts: dict[str, CellHost] = {}
        for method, path in models.items():
            listeners = [partial(TrendLog, namespace=f'/{method}')] if method == 'trend' else []
            host = HostConfig(
                names=[method],
                model=path,
                params={
                    'lot_detection': LotConfig.detect,
                    **as_params(calibration),  # each sim_cell then sets its own
                },
                cell_params={},
                sim=sim,
                grasps=cfg.grasps,
                period_s=cfg.period_s,
                start_timeout_s=cfg.start_timeout_s,
                event_timeout_s=cfg.settle_timeout_s,
                show_cell=False,
                log_name=f'fleet_host_{method}',
                listeners=listeners,
                world=cfg.world,
                grasp_timeout_s=cfg.grasp_timeout_s,
            )
            hosts[method] = stack.enter_context(CellHost(host, out, out / f'state_{method}', log))
        for method, h in hosts.items():
            try:
                h.wait_ready()
            except DemoError as e:
                raise DemoError(f'the {LABELS[method]} node did not start: {e}') from e
            for trend in h.listeners:
                assert isinstance(trend, TrendLog)
                h.wait(partial(trend.has, 1), f'{topics.TREND} of the Trend node', 10.0)
        runs = []
        for k, env in enumerate(envs):
            log(
                f'environment {k + 1}/{len(envs)}: factory {env.factory}, {env.material}, seed '
                f'{env.seed} (unseen in training); target {sim.target_weight_g:g} +- '
                f'{sim.tolerance_g:g} g'
            )
            for method, h in hosts.items():
                log(f'  {LABELS[method]} model ({models[method]}):')
                runs.append(_run_cell(cfg, h, method, f'E{k + 1}', env))
        return runs


def _run_cell(cfg: DemoConfig, h: CellHost, method: str, label: str, env: Environment) -> Run:
    """One ``sim_cell`` run of ``env`` against the station's node."""
    trend = h.listeners[0] if h.listeners else None
    assert trend is None or isinstance(trend, TrendLog)
    start = trend.count() if trend is not None else 0
    records = h.run_lots([Meeting(method, label, '', env)])[0]
    z = None
    if trend is not None:
        h.wait(partial(trend.has, start + len(records)), 'the Trend update of the last grasp')
        z = trend.since(start)
    run = _to_run(cfg, env, method, records, z)
    if trend is None:
        return run
    lots = trend.lots(stamps(env, cfg.sim, len(records), cfg.world))
    for n in lots:
        h.log(
            f'  lot change {n.reason} at grasp {n.grasp} (score {n.score:.1f}, onset '
            f'{n.onset}): the new lot starts from {n.component}'
        )
    return dataclasses.replace(run, lots=lots)


def _to_run(
    cfg: DemoConfig,
    env: Environment,
    method: str,
    records: list[CycleRecord],
    trend_z: np.ndarray | None,
) -> Run:
    """The records as arrays, with the simulator's expected weights at their depths.

    On a world: NaN (no E[w]; the run's weights were already checked against a replay).
    """
    depth = np.array([r.executed_mm for r in records])
    if cfg.world is None:
        _, expected = replay(env, cfg.sim, depth)
    else:
        expected = np.full(len(depth), np.nan)
    return Run(
        env=env,
        method=method,
        chosen_mm=np.array([r.chosen_mm for r in records]),
        depth_mm=depth,
        mean_g=np.array([r.mean_g for r in records]),
        std_g=np.array([r.std_g for r in records]),
        weight_g=np.array([r.weight_g for r in records]),
        expected_g=expected,
        trend_z=trend_z if trend_z is not None else np.zeros((0, 0)),
    )
