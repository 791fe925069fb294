# mypy: disable-error-code="no-untyped-call"
"""`trendid demo --cells N`: N simulated cells over DDS, the last meeting lots others closed.

One ``fleet_host`` child serves the senders ``cell1..cell(N-1)``, the receiver ``cellN``
(all on ``/fleet/lots``) and ``deaf``, a cell that heard nothing (``fleet_topic`` empty),
each with its journal and lot library in ``OUT/fleet_state/<cell>`` (emptied at the start);
lot detection is off: the announcements (`FleetDemo.announce`) drive the lots. The cells
start with the first lot's cell calibration; each ``sim_cell`` sets its own factory's on its
cell's node before its first image. The lots
(`FLEET_LOTS`, batch codes ``B1``..) each have a factory, material and latent condition.

1. The senders meet the lots (lot i goes to sender i mod (N-1), the senders side by side):
   for each, an announcement (material and batch) on ``/<cell>/lot/start``, the ``LotChange``
   it causes, then a ``sim_cell`` in that namespace for ``grasps`` grasps. One more
   announcement closes a sender's last lot. Every closed lot goes out on ``/fleet/lots``; the
   demo waits until it heard every one there and the receiver added every one.
2. The receiver and ``deaf`` meet the same lots (both the same new cell seed per lot: another
   cell, the same environment), each announced with the same batch code: the receiver starts
   it from the record of that batch it heard, ``deaf`` from the population prior.

Every grasp is recorded from the topics (`CellMonitor`) and checked against the simulator
replayed on its depths; the scores, table, ``demo_fleet.json`` and ``fleet_cold_start.png``
are `fleet_report`'s. Children are started from the main thread and always stopped.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from trendid_interfaces.msg import LotChange

from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo import fleet_report
from trendid_ros.demo.children import ChildOwner, finish_sim_cells, start_sim_cell, wait_for
from trendid_ros.demo.config import (
    CHANGEOVER_S,
    UNSEEN_SEED,
    DemoConfig,
    DemoError,
    Environment,
    make_out_dir,
)
from trendid_ros.demo.fleet_watch import FleetWatch
from trendid_ros.demo.models import trend_model
from trendid_ros.demo.sim_check import first_mismatch, replay
from trendid_ros.evaluation.report import machine_info
from trendid_ros.nodes import process
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.monitor import CellMonitor, CycleRecord
from trendid_ros.nodes.spinner import BackgroundSpinner

FLEET_LOTS = (
    ('f1', 'green_onion'),
    ('f2', 'chili'),
    ('f3', 'green_onion'),
    ('f1', 'chili'),
)
"""(factory, material) of the demo's lots, batch codes B1, B2, ...; each lot's latent
condition is drawn from its sender's seed, and the receiver meets the same condition."""
DEAF = 'deaf'
"""The cell that heard nothing."""
MIN_GRASPS = 10
"""The node's default ``fleet_min_grasps``: shorter lots are not shared."""


@dataclass(frozen=True)
class FleetDemoConfig:
    """Options of the fleet demo; the defaults run in a few minutes on 2 cores."""

    cells: int = 3
    """Cells that hear the fleet: senders 1..cells-1 and the receiver (>= 2); plus ``deaf``."""
    lots: int = len(FLEET_LOTS)
    """Lots (1..len(FLEET_LOTS))."""
    grasps: int = 25
    """Grasps per lot and cell (>= MIN_GRASPS, so that every lot is shared)."""
    first: int = 5
    """A lot's first grasps, scored apart (the cold start)."""
    period_s: float = DemoConfig().period_s
    """Wall seconds between a weight and the next image."""
    seed: int = UNSEEN_SEED + 500
    """Seed of the first lot's sender cell; lot i: seed + i, its receiver cell seed + 100 + i."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The cell: target weight, tolerance, image size."""
    start_timeout_s: float = 120.0
    """Longest wait for the host to load the model and every cell to be discovered, s."""
    event_timeout_s: float = 60.0
    """Longest wait for one event (a lot change, a cell's last records, the fleet), s."""

    def __post_init__(self) -> None:
        if self.cells < 2:
            raise DemoError(f'--cells needs at least 2 (senders and a receiver), got {self.cells}')
        if not 1 <= self.lots <= len(FLEET_LOTS):
            raise DemoError(f'lots must be 1..{len(FLEET_LOTS)}, got {self.lots}')
        if self.grasps < max(MIN_GRASPS, self.first):
            raise DemoError(
                f'grasps must be >= {max(MIN_GRASPS, self.first)} (shorter lots are not '
                f'shared), got {self.grasps}'
            )
        if not self.period_s >= 0:
            raise DemoError(f'period must be >= 0 s, got {self.period_s}')

    @property
    def senders(self) -> list[str]:
        """``cell1``..``cell(N-1)``."""
        return [f'cell{k}' for k in range(1, self.cells)]

    @property
    def receiver(self) -> str:
        """``cellN``."""
        return f'cell{self.cells}'


@dataclass(frozen=True)
class Lot:
    """One lot: its batch, who meets it first, and the cells of both phases."""

    batch: str
    sender: str
    sent: Environment
    """The sender's cell."""
    met: Environment
    """The receiver's and deaf's cell (the same condition, another seed and time)."""


def _timeline(envs: list[Environment], sim: SimConfig, grasps: int, t_s: float) -> float:
    """Set each environment's start to follow the one before (in place); the end time."""
    for k, env in enumerate(envs):
        envs[k] = env = replace(env, start_s=t_s)
        cell = env.cell(sim)
        for _ in range(grasps):
            cell.observe()
        t_s = cell.t_s + CHANGEOVER_S
    return t_s


def plan(cfg: FleetDemoConfig) -> list[Lot]:
    """The lots in order: conditions, seeds and start stamps of both phases."""
    sim, senders = cfg.sim, cfg.senders
    start = SimCell(sim, 'f1', 'green_onion', cfg.seed).t_s
    sent, met, who = [], [], []
    for i, (factory, material) in enumerate(FLEET_LOTS[: cfg.lots]):
        condition = SimCell(sim, factory, material, cfg.seed + i).condition
        sent.append(Environment(factory, material, cfg.seed + i, 0.0, condition))
        met.append(Environment(factory, material, cfg.seed + 100 + i, 0.0, condition))
        who.append(senders[i % len(senders)])
    end = start
    for s in senders:  # each sender's lots follow each other on its own clock
        mine = [k for k, w in enumerate(who) if w == s]
        envs = [sent[k] for k in mine]
        end = max(end, _timeline(envs, sim, cfg.grasps, start))
        for k, env in zip(mine, envs, strict=True):
            sent[k] = env
    _timeline(met, sim, cfg.grasps, end)  # then the receiver's (and deaf's)
    return [Lot(f'B{i + 1}', who[i], sent[i], met[i]) for i in range(cfg.lots)]


@dataclass
class _Cell:
    """One served cell and this process's monitor on it."""

    name: str
    monitor: CellMonitor
    label: str = ''
    """The lot it meets now (for the live lines)."""
    start: int = 0
    """Monitor records before the current lot."""
    seen: int = 0
    """Monitor records so far (the live lines' count)."""
    grasps: int = 0
    """Grasps its node weighed so far."""

    def has(self, n: int) -> bool:
        """True once the monitor recorded ``n`` grasps."""
        return self.monitor.count() >= n


class FleetDemo(ChildOwner):
    """Runs both phases over DDS (module docstring); use as a context manager."""

    def __init__(
        self, cfg: FleetDemoConfig, model: Path, out: Path, log: Callable[[str], None] = print
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.out = out
        self.log = log
        self._model = model
        self._cells: dict[str, _Cell] = {}
        self._host: process.RosProcess | None = None
        self._watch: FleetWatch | None = None

    @property
    def names(self) -> list[str]:
        """Every served cell: the senders, the receiver, deaf."""
        return [*self.cfg.senders, self.cfg.receiver, DEAF]

    def _start(self) -> None:
        """The host (one process, every cell) and this process's listeners."""
        sim = self.cfg.sim
        state = self.out / 'fleet_state'
        shutil.rmtree(state, ignore_errors=True)
        state.mkdir(parents=True)
        params_file = self.out / 'fleet_params.yaml'
        params_file.write_text(
            f'/{DEAF}/grasp_weight_predictor:\n  ros__parameters:\n    fleet_topic: ""\n'
        )
        params: dict[str, process.ParamValue] = {
            'model_path': str(self._model.resolve()),
            'state_root': str(state.resolve()),
            'target_weight_g': sim.target_weight_g,
            'tolerance_g': sim.tolerance_g,
            'lot_detection': False,
            'diagnostics_period_s': 0.2,
            **as_params(sim.calibration(FLEET_LOTS[0][0])),  # each sim_cell sets its own
        }
        cmd = [sys.executable, '-m', process.FLEET_HOST_MODULE, *process.ros_args(params)]
        cmd += ['-p', f'cells:=[{",".join(self.names)}]', '--params-file', str(params_file)]
        self._host = process.RosProcess(cmd, self.out / 'fleet_host.log', self._env)
        self._children.append(self._host)
        self._spin = spin = BackgroundSpinner()
        self._watch = FleetWatch(self.names, context=spin.context)
        spin.add(self._watch)
        for name in self.names:
            monitor = CellMonitor(self._printer(name), context=spin.context, namespace=f'/{name}')
            spin.add(monitor)
            self._cells[name] = _Cell(name, monitor)
        spin.start()

    def _printer(self, name: str) -> Callable[[CycleRecord], None]:
        """The live line of each grasp of cell ``name`` (on the spinner thread)."""
        target, tol = self.cfg.sim.target_weight_g, self.cfg.sim.tolerance_g

        def on_cycle(r: CycleRecord) -> None:
            cell = self._cells[name]
            cell.seen += 1
            k = cell.seen - cell.start
            ok = abs(r.weight_g - target) <= tol
            self.log(
                f'    {cell.name:<6} {cell.label:<3} grasp {k:2d}/{self.cfg.grasps}  depth '
                f'{r.executed_mm:4.1f} mm  predicted {r.mean_g:5.2f} +- {r.std_g:4.2f} g  '
                f'weighed {r.weight_g:5.2f} g  {"in tolerance" if ok else "OUT of tolerance"}'
            )

        return on_cycle

    def _wait(self, ready: Callable[[], bool], what: str, timeout_s: float | None = None) -> None:
        """Wait for an event (DemoError naming it on timeout or if the host exits)."""
        assert self._host is not None
        limit = self.cfg.event_timeout_s if timeout_s is None else timeout_s
        if not wait_for(ready, limit, [self._host]):
            raise DemoError(f'timed out after {limit:g} s waiting for {what} (logs in {self.out})')

    @property
    def watch(self) -> FleetWatch:
        """The demo's own node on the plant (FleetWatch)."""
        assert self._watch is not None
        return self._watch

    def announce(self, cell: str, material: str, batch: str, stamp_s: float) -> LotChange:
        """Announce a new lot to ``cell`` (``LotStart`` on its ``lot/start``); its ``LotChange``.

        First waits until the cell's node has applied every grasp it weighed (so that the
        lot closes whole) and listens on ``lot/start``. ``stamp_s``: when the lot starts
        (its first image's stamp; 0: the node's clock on receipt).
        """
        c = self._cells[cell]

        def caught_up() -> bool:
            d = self.watch.diagnostics(cell)
            return (
                int(d.get('labelled_grasps_total', '-1')) >= c.grasps
                and d.get('trend_updates_pending') == '0'
            )

        self._wait(caught_up, f'{cell} to apply its {c.grasps} grasps')
        self._wait(partial(self.watch.listened, cell), f'{cell} to subscribe to lot/start')
        n = len(self.watch.changes(cell))
        self.watch.announce(cell, material, batch, stamp_s)
        self._wait(lambda: len(self.watch.changes(cell)) > n, f'the lot change of {cell}')
        return self.watch.changes(cell)[n]

    def run(self) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """Both phases; (per lot: both cells' runs; the sender records heard)."""
        cfg = self.cfg
        self._wait(
            lambda: all(
                c.monitor.hears_node() and self.watch.diagnostics(c.name)
                for c in self._cells.values()
            ),
            f'the {len(self._cells)} cells of the host',
            cfg.start_timeout_s,
        )
        lots = plan(cfg)
        sent: dict[str, str] = {}  # batch -> the lot_id its sender closed
        rounds = -(-len(lots) // len(cfg.senders))
        self.log(
            f'phase 1: {", ".join(cfg.senders)} meet {len(lots)} lots ({cfg.grasps} grasps '
            'each) and close them; every closed lot goes out on /fleet/lots'
        )
        last: dict[str, str] = {}
        for r in range(rounds):
            group = lots[r * len(cfg.senders) : (r + 1) * len(cfg.senders)]
            ended = self._meet([(lot.sender, lot.batch, lot.sent) for lot in group])
            for lot, (change, _) in zip(group, ended, strict=True):
                if lot.sender in last:
                    sent[last[lot.sender]] = change.ended_lot
                last[lot.sender] = lot.batch
        for sender, batch in last.items():
            change = self.announce(sender, '', '', 0.0)
            sent[batch] = change.ended_lot
            self.log(f'  {sender}: end of shift announced; lot {batch} closed')
        missing = sorted(b for b, lot_id in sent.items() if not lot_id)
        if missing:
            raise DemoError(f'lots {", ".join(missing)} were not recorded in a lot library')
        for batch, lot_id in sorted(sent.items()):
            self.log(f'  lot {batch}: record {lot_id}')
        ids = set(sent.values())
        receiver = cfg.receiver

        def all_heard() -> bool:
            added = int(self.watch.diagnostics(receiver).get('fleet_lots_added', '-1'))
            return ids <= set(self.watch.heard()) and added >= len(ids)

        self._wait(all_heard, f'{receiver} to add the {len(ids)} records of /fleet/lots')
        heard = self.watch.heard()
        records = [
            {
                'lot_id': h.lot_id,
                'cell': h.cell,
                'batch': h.batch,
                'material': h.material,
                'grasps': h.grasps,
            }
            for h in heard.values()
            if h.lot_id in ids
        ]
        self.log(
            f'the fleet: {receiver} heard and added {len(ids)} records on /fleet/lots; '
            f'{DEAF} heard nothing (fleet_topic empty)'
        )
        self.log(
            f'phase 2: {receiver} (heard the fleet) and {DEAF} (heard nothing) meet the same '
            'lots, each announced with its batch code'
        )
        out = []
        for lot in lots:
            pair = self._meet([(receiver, lot.batch, lot.met), (DEAF, lot.batch, lot.met)])
            cells = {}
            for role, (change, recs) in zip(('receiver', 'deaf'), pair, strict=True):
                cells[role] = fleet_report.cell_lot(
                    change.component,
                    change.component in ids,
                    [x.chosen_mm for x in recs],
                    [x.mean_g for x in recs],
                    [x.weight_g for x in recs],
                    cfg.sim.target_weight_g,
                    cfg.sim.tolerance_g,
                    cfg.first,
                )
            out.append(
                {
                    'batch': lot.batch,
                    'factory': lot.met.factory,
                    'material': lot.met.material,
                    'condition': lot.met.condition,
                    'sender': lot.sender,
                    'sender_seed': lot.sent.seed,
                    'seed': lot.met.seed,
                    'sender_record': sent.get(lot.batch, ''),
                    'cells': cells,
                }
            )
        return out, records

    def _meet(
        self, group: list[tuple[str, str, Environment]]
    ) -> list[tuple[LotChange, list[CycleRecord]]]:
        """The cells of ``group`` each announce and meet a lot, side by side."""
        cfg = self.cfg
        changes = []
        for name, batch, env in group:
            change = self.announce(name, env.material, batch, env.start_s)
            changes.append(change)
            self.log(
                f'  {name}: lot {batch} announced ({env.factory} {env.material}, cell seed '
                f'{env.seed}); it starts from {change.component}'
            )
        sims = []
        for name, batch, env in group:
            c = self._cells[name]
            c.label, c.start = batch, c.monitor.count()
            sims.append(
                start_sim_cell(
                    env,
                    cfg.sim,
                    cfg.grasps,
                    cfg.period_s,
                    f'/{name}',
                    self.out / f'sim_cell_{name}_{batch}.log',
                    self._env,
                )
            )
            self._children.append(sims[-1])
        assert self._host is not None
        limit = cfg.start_timeout_s + cfg.grasps * (cfg.period_s + 2.0)
        finish_sim_cells(sims, limit, [self._host])
        out = []
        for (name, batch, env), change in zip(group, changes, strict=True):
            c = self._cells[name]
            self._wait(partial(c.has, c.start + cfg.grasps), f"{name}'s last grasps of {batch}")
            recs = list(c.monitor.records[c.start : c.start + cfg.grasps])
            c.grasps += len(recs)
            weights = np.array([r.weight_g for r in recs])
            replayed, _ = replay(env, cfg.sim, np.array([r.executed_mm for r in recs]))
            bad = first_mismatch(weights, replayed)
            if bad is not None:
                raise DemoError(
                    f'{name} {batch} grasp {bad + 1}: weighed {weights[bad]:.6f} g but the '
                    f'simulator gives {replayed[bad]:.6f} g (the topics were not joined)'
                )
            out.append((change, recs))
        return out


@dataclass(frozen=True)
class FleetDemoResult:
    """What the demo printed and wrote."""

    table: str
    files: dict[str, Path]
    seconds: float
    report: dict[str, Any]


def run_fleet_demo(
    cfg: FleetDemoConfig,
    out: Path,
    log: Callable[[str], None] = print,
    model: Path | None = None,
) -> FleetDemoResult:
    """Run the demo into ``out``; write the JSON summary and the figure (DemoError: why not)."""
    t0 = time.monotonic()
    make_out_dir(out)
    model_path, _ = trend_model(out, log, model)
    log(
        f'fleet demo over DDS: {", ".join(cfg.senders)} close {cfg.lots} lots, {cfg.receiver} '
        f'then meets them beside {DEAF}, a cell that heard nothing; model {model_path}, a '
        f'grasp every {cfg.period_s:g} s + compute; logs in {out}'
    )
    with FleetDemo(cfg, model_path, out, log) as demo:
        lots, records = demo.run()
    config = {
        'cells': cfg.cells,
        'senders': cfg.senders,
        'receiver': cfg.receiver,
        'deaf': DEAF,
        'lots': cfg.lots,
        'grasps': cfg.grasps,
        'first': cfg.first,
        'period_s': cfg.period_s,
        'target_g': cfg.sim.target_weight_g,
        'tolerance_g': cfg.sim.tolerance_g,
        'model': str(model_path),
        'announcement': 'lot/start',
    }
    seconds = time.monotonic() - t0
    report = fleet_report.build(config, lots, records, machine_info(), seconds)
    files = {'summary': out / 'demo_fleet.json', 'figure': out / 'fleet_cold_start.png'}
    fleet_report.write(report, files['summary'])
    fleet_report.plot(report, files['figure'])
    return FleetDemoResult(fleet_report.table(report), files, seconds, report)
