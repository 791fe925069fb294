# mypy: disable-error-code="no-untyped-call"
"""The demo's closed loops over DDS: one ``grasp_weight_node`` per model, ``sim_cell`` runs.

Each model gets a station: its node in a namespace of its own (``/trend``, ``/no_trend``),
started once, with a `CellMonitor` (one record per grasp) and, for the Trend model, a
`TrendLog` of every ``trend/state`` and ``trend/lot_change``, all listening from this process.
For each environment, each station in turn runs a ``sim_cell`` with the environment's seed,
date and condition in its namespace; the node starts with the first environment's cell
calibration, and each ``sim_cell`` sets its own factory's before its first image
(``calibrate_node``), so a model that computes footprint volumes sees each gripper's. Nobody
resets the Trend between environments: the lot changes are unannounced, and the Trend node (lot
detection on, its lot library in ``OUT/state_trend``, emptied at the start) must notice them
itself. After a cell exits, the station waits for its last records and the Trend update of its
last grasp.
Children are started from the calling (main) thread and always stopped on the way out.
"""

from __future__ import annotations

import dataclasses
import shutil
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from trendid_interfaces.msg import LotChange

from trendid_ros.demo.children import ChildOwner, finish_sim_cells, start_sim_cell, wait_for
from trendid_ros.demo.config import ENVIRONMENTS, LABELS, DemoConfig, DemoError, Environment
from trendid_ros.demo.results import LotNote, Run
from trendid_ros.demo.sim_check import first_mismatch, replay, stamps
from trendid_ros.nodes import process, ros_messages, topics
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.monitor import CellMonitor, CycleRecord
from trendid_ros.nodes.spinner import BackgroundSpinner


class TrendLog(Node):
    """Every ``trend/state`` z and ``trend/lot_change`` of one node (thread-safe reads)."""

    def __init__(self, **kw: Any) -> None:
        """``kw``: of `rclpy.node.Node` (context, namespace)."""
        super().__init__('trendid_demo_trend_log', **kw)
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


@dataclass
class _Tally:
    """What a station's monitor saw in the current environment (its executor thread writes)."""

    records: list[CycleRecord] = field(default_factory=list)
    """One record per grasp, in order."""


@dataclass
class _Station:
    """One model's node and this process's listeners on it."""

    method: str
    """``trend`` or ``no_trend``."""
    namespace: str
    """Namespace of the node, its cells and the listeners."""
    node: process.RosProcess
    """The node's process."""
    monitor: CellMonitor
    """Records every grasp of the station's cell."""
    tally: _Tally
    """The current environment's records."""
    trend: TrendLog | None
    """Every ``trend/state`` (the Trend model only)."""


class DemoLoop(ChildOwner):
    """Runs the environments on every station (module docstring); use as a context manager."""

    def __init__(
        self,
        cfg: DemoConfig,
        models: dict[str, Path],
        out: Path,
        log: Callable[[str], None] = print,
    ) -> None:
        """One station per (method, checkpoint) of ``models``; child logs go to ``out``."""
        super().__init__()
        self.cfg = cfg
        self.out = out
        self.log = log
        self._models = models
        self._stations: list[_Station] = []

    def _start(self) -> None:
        """Start every node (at once, so they load in parallel) and this process's listeners."""
        self._spin = spin = BackgroundSpinner()
        sim = self.cfg.sim
        for method, path in self._models.items():
            ns = f'/{method}'
            params: dict[str, Any] = {
                'model_path': str(path.resolve()),
                'target_weight_g': sim.target_weight_g,
                'tolerance_g': sim.tolerance_g,
                **as_params(sim.calibration(ENVIRONMENTS[0][0])),  # each sim_cell sets its own
            }
            if method == 'trend':  # its lot library, for the figure: a fresh one each run
                state = self.out / 'state_trend'
                shutil.rmtree(state, ignore_errors=True)
                params['state_dir'] = str(state.resolve())
            node = process.RosProcess.module(
                process.NODE_MODULE,
                params,
                self.out / f'grasp_weight_node_{method}.log',
                remaps={'__ns': ns},
                env=self._env,
            )
            self._children.append(node)
            tally = _Tally()
            monitor = CellMonitor(self._printer(tally), context=spin.context, namespace=ns)
            trend = TrendLog(context=spin.context, namespace=ns) if method == 'trend' else None
            for listener in (monitor, trend):
                if listener is not None:
                    spin.add(listener)
            self._stations.append(_Station(method, ns, node, monitor, tally, trend))
        spin.start()

    def _printer(self, tally: _Tally) -> Callable[[CycleRecord], None]:
        target, tol = self.cfg.sim.target_weight_g, self.cfg.sim.tolerance_g

        def on_cycle(r: CycleRecord) -> None:
            tally.records.append(r)
            ok = abs(r.weight_g - target) <= tol
            self.log(
                f'    grasp {len(tally.records):2d}/{self.cfg.grasps}  '
                f'depth {r.executed_mm:4.1f} mm  predicted {r.mean_g:5.2f} +- {r.std_g:4.2f} g  '
                f'weighed {r.weight_g:5.2f} g  '
                f'{"in tolerance" if ok else "OUT of tolerance"}'
            )

        return on_cycle

    def run(self) -> list[Run]:
        """Every environment on every station, in order; one `Run` each."""
        cfg = self.cfg
        for st in self._stations:
            if not wait_for(st.monitor.hears_node, cfg.start_timeout_s, [st.node]):
                raise DemoError(
                    f'the {LABELS[st.method]} node was not discovered within '
                    f'{cfg.start_timeout_s:g} s (log: {st.node.log_path})'
                )
            if st.trend is not None and not wait_for(partial(st.trend.has, 1), 10.0, [st.node]):
                raise DemoError(f'no {topics.TREND} from the Trend node (log: {st.node.log_path})')
        runs = []
        envs = cfg.envs()
        for k, env in enumerate(envs):
            self.log(
                f'environment {k + 1}/{len(envs)}: factory {env.factory}, {env.material}, seed '
                f'{env.seed} (unseen in training); target {cfg.sim.target_weight_g:g} +- '
                f'{cfg.sim.tolerance_g:g} g'
            )
            for st in self._stations:
                runs.append(self._run_cell(k, env, st))
        return runs

    def _run_cell(self, k: int, env: Environment, st: _Station) -> Run:
        """One ``sim_cell`` run of ``env`` against the station's node."""
        cfg = self.cfg
        st.tally.records = []
        start = st.trend.count() if st.trend is not None else 0
        self.log(f'  {LABELS[st.method]} model ({self._models[st.method]}):')
        cell = start_sim_cell(
            env,
            cfg.sim,
            cfg.grasps,
            cfg.period_s,
            st.namespace,
            self.out / f'sim_cell_{k + 1}_{st.method}.log',
            self._env,
        )
        self._children.append(cell)
        limit = cfg.start_timeout_s + cfg.grasps * (cfg.period_s + 2.0)
        finish_sim_cells([cell], limit, [st.node])
        settle = cfg.settle_timeout_s
        wait_for(lambda: len(st.tally.records) >= cfg.grasps, settle, [st.node])
        records = list(st.tally.records)
        if len(records) < cfg.grasps:
            self.log(f'  warning: {len(records)} of {cfg.grasps} grasps seen on the topics')
        log = st.trend
        if log is not None:
            wait_for(partial(log.has, start + len(records)), settle, [st.node])
        run = self._to_run(env, st.method, records, log.since(start) if log else None)
        if log is None:
            return run
        lots = log.lots(stamps(env, cfg.sim, len(records)))
        for n in lots:
            self.log(
                f'  lot change {n.reason} at grasp {n.grasp} (score {n.score:.1f}, onset '
                f'{n.onset}): the new lot starts from {n.component}'
            )
        return dataclasses.replace(run, lots=lots)

    def _to_run(
        self,
        env: Environment,
        method: str,
        records: list[CycleRecord],
        trend_z: np.ndarray | None,
    ) -> Run:
        """The records as arrays, checked against the simulator replayed on their depths."""
        depth = np.array([r.executed_mm for r in records])
        weight = np.array([r.weight_g for r in records])
        replayed, expected = replay(env, self.cfg.sim, depth)
        bad = first_mismatch(weight, replayed)
        if bad is not None:
            raise DemoError(
                f'{env.name}, {LABELS[method]} grasp {bad + 1}: weight {weight[bad]:.6f} g on '
                f'{topics.WEIGHT} but the simulator gives {replayed[bad]:.6f} g at the same depth '
                '(the topics were not joined grasp by grasp)'
            )
        return Run(
            env=env,
            method=method,
            chosen_mm=np.array([r.chosen_mm for r in records]),
            depth_mm=depth,
            mean_g=np.array([r.mean_g for r in records]),
            std_g=np.array([r.std_g for r in records]),
            weight_g=weight,
            expected_g=expected,
            trend_z=trend_z if trend_z is not None else np.zeros((0, 0)),
        )
