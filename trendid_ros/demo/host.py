# mypy: disable-error-code="no-untyped-call"
"""The demos' one driver: cells of one ``fleet_host`` child, the lots they meet, one printer.

`CellHost` starts the host (cells ``names``, each with its journal and lot library in
``state/<cell>``, emptied at the start; per-cell parameters from a params file), and in this
process a `CellMonitor` per cell (one record per grasp, printed by `grasp_line`) and a
`FleetWatch` (announcements, lot changes, ``/fleet/lots``, ``/diagnostics``, ``~/load_model``).
A scenario is a sequence of its steps: `meet` (each cell of a group announces a lot on
``lot/start`` and a ``sim_cell`` runs it in its namespace; every grasp checked against the
simulator replayed on its depths), `command` (a ``trendid`` subcommand as a child), `swap`
(``~/load_model`` of a running cell), `caught_up`. ``trendid demo --cells N``
(`fleet_show`) and ``trendid demo --plant`` (`plant_show`) are such scenarios; ``trendid demo``
(`loop`) is one with a host per model. Children are `process.RosProcess` es with the parent's
DDS isolation (`process.child_env`), started from the main thread (their parent-death signal
follows it) and always stopped on the way out (`ChildOwner`).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Self

import numpy as np
from rclpy.context import Context
from rclpy.node import Node
from trendid_interfaces.msg import LotChange

from trendid_ros.core.sim import SimConfig
from trendid_ros.demo.config import DemoError, Environment
from trendid_ros.demo.fleet_watch import FleetWatch, SwapOutcome
from trendid_ros.demo.sim_check import first_mismatch, replay
from trendid_ros.nodes import process
from trendid_ros.nodes.monitor import CellMonitor, CycleRecord
from trendid_ros.nodes.spinner import BackgroundSpinner

if TYPE_CHECKING:
    from trendid_ros.core.world import WorldConfig

CLI = 'trendid_ros.cli.main'
"""The ``trendid`` command, run as ``python -m`` with this interpreter."""


class ChildOwner:
    """Owns the listeners of this process (``_spin``) and the children it starts.

    A context manager: entering runs the subclass's ``_start``; leaving (also when ``_start``
    failed) stops listening, then every child, the last started first.
    """

    def __init__(self) -> None:
        self._env = process.child_env()  # isolates this process too, before rclpy starts
        self._children: list[process.RosProcess] = []
        self._spin: BackgroundSpinner | None = None

    def _start(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        try:
            self._start()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._spin is not None:
            self._spin.close()
        for child in reversed(self._children):
            child.stop()


def wait_for(
    ready: Callable[[], bool], timeout_s: float, watched: Sequence[process.RosProcess]
) -> bool:
    """Poll ``ready`` until true (True) or timeout (False); DemoError if a watched child exits."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        for child in watched:
            if child.poll() is not None:
                raise DemoError(
                    f'{child.log_path.stem} exited with code {child.poll()}:\n'
                    f'{child.log_text()[-2000:]}'
                )
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def start_sim_cell(
    env: Environment,
    sim: SimConfig,
    grasps: int,
    period_s: float,
    namespace: str,
    log_path: Path,
    child_env: Mapping[str, str],
    min_subscribers: int = 2,
    world: WorldConfig | None = None,
) -> process.RosProcess:
    """A ``sim_cell`` of ``env`` in ``namespace`` for ``grasps`` grasps.

    ``min_subscribers``: listeners on its weight before it starts (the node and a monitor);
    ``world``: the cell of that world file (``world_file``), not the closed-form one.
    """
    return process.RosProcess.module(
        process.SIM_CELL_MODULE,
        {
            'world_file': str(Path(world.source).resolve()) if world is not None else '',
            'factory': env.factory,
            'material': env.material,
            'seed': env.seed,
            'start_s': env.start_s,
            'condition': env.condition,
            'grasps': grasps,
            'period_s': float(period_s),
            'image_px': sim.image_px,
            'min_subscribers': min_subscribers,
        },
        log_path,
        remaps={'__ns': namespace},
        env=child_env,
    )


def finish_sim_cells(
    cells: Sequence[process.RosProcess], limit_s: float, watched: Sequence[process.RosProcess]
) -> None:
    """Wait for every cell to exit 0 within ``limit_s`` (DemoError if not, or a watched exits)."""
    if not wait_for(lambda: all(c.poll() is not None for c in cells), limit_s, watched):
        late = [c.log_path for c in cells if c.poll() is None]
        raise DemoError(f'sim_cell did not finish within {limit_s:g} s (log: {late[0]})')
    for cell in cells:
        code = cell.stop()
        if code != 0:
            raise DemoError(f'sim_cell exited with code {code}:\n{cell.log_text()[-2000:]}')


def grasp_line(
    r: CycleRecord, k: int, grasps: int, target_g: float, tol_g: float, tags: str = ''
) -> str:
    """The live line of grasp ``k`` of ``grasps``; ``tags`` (cell, lot, model) go first."""
    ok = abs(r.weight_g - target_g) <= tol_g
    return (
        f'    {tags}grasp {k:2d}/{grasps}  depth {r.executed_mm:4.1f} mm  predicted '
        f'{r.mean_g:5.2f} +- {r.std_g:4.2f} g  weighed {r.weight_g:5.2f} g  '
        f'{"in tolerance" if ok else "OUT of tolerance"}'
    )


@dataclass(frozen=True)
class Meeting:
    """A cell meets a lot: announced as ``batch``, shown as ``label``, run as ``env``."""

    cell: str
    label: str
    batch: str
    env: Environment


@dataclass(frozen=True)
class HostConfig:
    """What the host serves and how long the driver waits."""

    names: list[str]
    """The served cells (namespaces ``/<cell>``)."""
    model: Path
    """The checkpoint every cell starts on."""
    params: Mapping[str, process.ParamValue]
    """Further node parameters of every cell."""
    cell_params: Mapping[str, Mapping[str, process.ParamValue]]
    """Per cell: parameters of its node only (the params file)."""
    sim: SimConfig
    grasps: int
    """Grasps per lot and cell."""
    period_s: float
    start_timeout_s: float
    event_timeout_s: float
    show_cell: bool = True
    """The live lines name the cell and its lot."""
    show_model: bool = False
    """The live lines name the model a cell serves (``current`` / ``candidate``)."""
    log_name: str = 'fleet_host'
    """The host's log, ``OUT/<log_name>.log``."""
    listeners: Sequence[Callable[[Context], Node]] = field(default_factory=tuple)
    """Further nodes of this process to spin beside the monitors (made with its context)."""
    world: WorldConfig | None = None
    """The MuJoCo world the ``sim_cell`` s run (its file; None: the closed-form simulator)."""
    grasp_timeout_s: float = 2.0
    """Longest a cell may take for one grasp beyond ``period_s``, s."""


@dataclass
class _Cell:
    """One served cell and this process's monitor on it."""

    name: str
    monitor: CellMonitor
    label: str = ''
    """The lot it meets now (for the live lines)."""
    model: str = 'current'
    """The model it serves now (for the live lines with ``show_model``)."""
    start: int = 0
    """Monitor records before the current lot."""
    seen: int = 0
    """Monitor records so far (the live lines' count)."""
    grasps: int = 0
    """Grasps its node weighed so far."""

    def has(self, n: int) -> bool:
        """True once the monitor recorded ``n`` grasps."""
        return self.monitor.count() >= n


class CellHost(ChildOwner):
    """The host, its cells and the scenario steps (module docstring); a context manager."""

    def __init__(
        self, cfg: HostConfig, out: Path, state: Path, log: Callable[[str], None] = print
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.out = out
        self.state = state
        self.log = log
        self.cells: dict[str, _Cell] = {}
        self._host: process.RosProcess | None = None
        self._watch: FleetWatch | None = None
        self.listeners: list[Node] = []

    def _start(self) -> None:
        cfg = self.cfg
        shutil.rmtree(self.state, ignore_errors=True)
        self.state.mkdir(parents=True)
        text = ''
        for cell, values in cfg.cell_params.items():
            text += f'/{cell}/grasp_weight_predictor:\n  ros__parameters:\n'
            text += ''.join(f'    {k}: {json.dumps(v)}\n' for k, v in values.items())
        params_file = self.state.with_name(f'{self.state.name}_params.yaml')
        params_file.write_text(text)
        params: dict[str, process.ParamValue] = {
            'model_path': str(cfg.model.resolve()),
            'state_root': str(self.state.resolve()),
            'target_weight_g': cfg.sim.target_weight_g,
            'tolerance_g': cfg.sim.tolerance_g,
            'lot_detection': False,
            'diagnostics_period_s': 0.2,
            **cfg.params,
        }
        cmd = [sys.executable, '-m', process.FLEET_HOST_MODULE, *process.ros_args(params)]
        cmd += ['-p', f'cells:=[{",".join(cfg.names)}]', '--params-file', str(params_file)]
        self._host = process.RosProcess(cmd, self.out / f'{cfg.log_name}.log', self._env)
        self._children.append(self._host)
        self._spin = spin = BackgroundSpinner()
        self._watch = FleetWatch(cfg.names, context=spin.context)
        spin.add(self._watch)
        for name in cfg.names:
            monitor = CellMonitor(self._printer(name), context=spin.context, namespace=f'/{name}')
            spin.add(monitor)
            self.cells[name] = _Cell(name, monitor)
        self.listeners = [make(spin.context) for make in cfg.listeners]
        for node in self.listeners:
            spin.add(node)
        spin.start()

    def _printer(self, name: str) -> Callable[[CycleRecord], None]:
        """The live line of each grasp of cell ``name`` (on the spinner thread)."""
        cfg = self.cfg

        def on_cycle(r: CycleRecord) -> None:
            c = self.cells[name]
            c.seen += 1
            tags = f'{c.name:<6} {c.label:<3} ' if cfg.show_cell else ''
            tags += f'{c.model:<9} ' if cfg.show_model else ''
            target, tol = cfg.sim.target_weight_g, cfg.sim.tolerance_g
            self.log(grasp_line(r, c.seen - c.start, cfg.grasps, target, tol, tags))

        return on_cycle

    @property
    def host(self) -> process.RosProcess:
        """The ``fleet_host`` child."""
        assert self._host is not None
        return self._host

    @property
    def watch(self) -> FleetWatch:
        """The driver's own node on the plant (`FleetWatch`)."""
        assert self._watch is not None
        return self._watch

    def wait(self, ready: Callable[[], bool], what: str, timeout_s: float | None = None) -> None:
        """Wait for an event (DemoError naming it on timeout or if the host exits)."""
        assert self._host is not None
        limit = self.cfg.event_timeout_s if timeout_s is None else timeout_s
        if not wait_for(ready, limit, [self._host]):
            raise DemoError(f'timed out after {limit:g} s waiting for {what} (logs in {self.out})')

    def wait_ready(self) -> None:
        """Wait until every cell's node is discovered and has published ``/diagnostics``."""
        self.wait(
            lambda: all(
                c.monitor.hears_node() and self.watch.diagnostics(c.name)
                for c in self.cells.values()
            ),
            f'the {len(self.cells)} cells of the host',
            self.cfg.start_timeout_s,
        )

    def caught_up(self, cell: str) -> None:
        """Wait until the cell's node journaled and applied every grasp it weighed."""
        c = self.cells[cell]

        def done() -> bool:
            d = self.watch.diagnostics(cell)
            return (
                int(d.get('labelled_grasps_total', '-1')) >= c.grasps
                and d.get('trend_updates_pending') == '0'
            )

        self.wait(done, f'{cell} to journal and apply its {c.grasps} grasps')

    def announce(self, cell: str, material: str, batch: str, stamp_s: float) -> LotChange:
        """Announce a new lot to ``cell`` once it caught up (the lot closes whole); its change.

        ``stamp_s``: when the lot starts (its first image's stamp; 0: the node's clock).
        """
        self.caught_up(cell)
        self.wait(partial(self.watch.listened, cell), f'{cell} to subscribe to lot/start')
        n = len(self.watch.changes(cell))
        self.watch.announce(cell, material, batch, stamp_s)
        self.wait(lambda: len(self.watch.changes(cell)) > n, f'the lot change of {cell}')
        return self.watch.changes(cell)[n]

    def meet(self, group: list[Meeting]) -> list[tuple[LotChange, list[CycleRecord]]]:
        """Every cell of ``group`` announces and meets its lot, side by side."""
        changes = []
        for m in group:
            change = self.announce(m.cell, m.env.material, m.batch, m.env.start_s)
            changes.append(change)
            self.log(
                f'  {m.cell}: lot {m.label} announced ({m.env.factory} {m.env.material}, cell '
                f'seed {m.env.seed}); it starts from {change.component}'
            )
        return list(zip(changes, self.run_lots(group), strict=True))

    def run_lots(self, group: list[Meeting]) -> list[list[CycleRecord]]:
        """A ``sim_cell`` per meeting, side by side, unannounced; each cell's records of it."""
        cfg = self.cfg
        sims = []
        for m in group:
            c = self.cells[m.cell]
            c.label, c.start = m.label, c.monitor.count()
            log_path = self.out / f'sim_cell_{m.cell}_{m.label}.log'
            sims.append(
                start_sim_cell(
                    m.env,
                    cfg.sim,
                    cfg.grasps,
                    cfg.period_s,
                    f'/{m.cell}',
                    log_path,
                    self._env,
                    world=cfg.world,
                )
            )
            self._children.append(sims[-1])
        assert self._host is not None
        limit = cfg.start_timeout_s + cfg.grasps * (cfg.period_s + cfg.grasp_timeout_s)
        finish_sim_cells(sims, limit, [self._host])
        out = []
        for m in group:
            c = self.cells[m.cell]
            self.wait(partial(c.has, c.start + cfg.grasps), f'the last grasps of {m.cell}')
            recs = list(c.monitor.records[c.start : c.start + cfg.grasps])
            c.grasps += len(recs)
            weights = np.array([r.weight_g for r in recs])
            depths = np.array([r.executed_mm for r in recs])
            replayed, _ = replay(m.env, cfg.sim, depths, cfg.world)
            bad = first_mismatch(weights, replayed)
            if bad is not None:
                raise DemoError(
                    f'{m.cell} {m.label} grasp {bad + 1}: weighed {weights[bad]:.6f} g but the '
                    f'simulator gives {replayed[bad]:.6f} g (the topics were not joined)'
                )
            out.append(recs)
        return out

    def command(self, args: list[str], name: str, timeout_s: float) -> tuple[int, str, float]:
        """Run ``trendid ARGS`` as a child (exit code, its log, seconds), watching the host."""
        self.log(f'  $ trendid {" ".join(args)}')
        t0 = time.monotonic()
        child = process.RosProcess(
            [sys.executable, '-m', CLI, *args], self.out / f'{name}.log', self._env
        )
        self._children.append(child)
        self.wait(lambda: child.poll() is not None, f'trendid {name}', timeout_s)
        return child.stop(), child.log_text(), time.monotonic() - t0

    def swap(self, cell: str, model: Path) -> tuple[SwapOutcome, float]:
        """``~/load_model`` of ``cell`` to ``model`` (its answer, the call's wall time, s)."""
        self.wait(partial(self.watch.offered, cell), f'{cell} to offer ~/load_model')
        t0 = time.monotonic()
        answer = self.watch.swap(cell, str(model), self.cfg.event_timeout_s)
        return answer, time.monotonic() - t0
