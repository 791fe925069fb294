# mypy: disable-error-code="no-untyped-call"
"""`trendid demo --plant`: the model grows with the plant, end to end over DDS.

One ``fleet_host`` child serves the cells ``cell1..cellN`` (cell k a robot of factory
``f1``, ``f2``, ``f3`` in turn, started with its factory's cell calibration; fleet sharing off:
``fleet_topic`` empty), each with its journal and lot library in ``OUT/plant_state/<cell>``
(emptied at the start); lot detection is off, the demo announces every lot (``lot/start``).
Each cell meets ``lots + after`` simulated lots (`plan`: materials alternating, new seeds),
all cells side by side, ``grasps`` grasps a lot:

1. the shift on the current (shipped) model: lots ``L1..L(lots-1)``;
2. ``trendid train`` writes a candidate from the shipped training set (the model's own
   simulated sessions as bags, ``trendid simulate`` into ``OUT/shipped_sessions``) and the
   cells' ``state_dir`` s (each lot a session), with the current model's inputs (no input
   selection) and the default schedule (``quick_train``: ``--quick``);
3. the cells go on with lot ``L(lots)`` on the current model: the held-out lot, which neither
   model trained on;
4. ``trendid validate --candidate OUT/candidate.pt --current MODEL`` on the same inputs
   scores both on the held-out lots (fresh) and on the shipped sessions (trained: nothing
   forgotten), prints its table and says promote or keep;
5. the candidate is swapped into every running cell (`plant_swap`: ``~/load_model``),
   whatever validate said (a plant follows its decision; the show shows the swap), and each
   cell's ``/diagnostics`` must name the candidate's fingerprint;
6. the cells meet ``after`` more lots on the candidate.

Every grasp is recorded from the topics (`CellMonitor`) and checked against the simulator
replayed on its depths; when the host has stopped, each journal's labelled grasps are
counted against the grasps its cell made (none lost across the swap). `plant_report` gives
the table, ``demo_plant.json`` and ``plant_before_after.png``. Children are started from the
main thread and always stopped.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.lots import model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo import plant_report
from trendid_ros.demo.children import ChildOwner, finish_sim_cells, start_sim_cell, wait_for
from trendid_ros.demo.config import (
    CHANGEOVER_S,
    UNSEEN_SEED,
    DemoConfig,
    DemoError,
    Environment,
    make_out_dir,
)
from trendid_ros.demo.fleet_show import FleetDemoResult
from trendid_ros.demo.fleet_watch import FleetWatch
from trendid_ros.demo.models import trend_model
from trendid_ros.demo.plant_swap import ModelSwapper, SwapOutcome
from trendid_ros.demo.sim_check import first_mismatch, replay
from trendid_ros.evaluation.report import machine_info
from trendid_ros.nodes import process
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.journal_sessions import JournalLots
from trendid_ros.nodes.monitor import CellMonitor, CycleRecord
from trendid_ros.nodes.spinner import BackgroundSpinner

FACTORIES = ('f1', 'f2', 'f3')
"""Cell k's factory (robot and gripper): FACTORIES[(k - 1) % 3]."""
MATERIALS = ('green_onion', 'chili')
"""Lot i of cell k is of MATERIALS[(k + i) % 2]: the cells alternate."""
CLI = 'trendid_ros.cli.main'
"""The ``trendid`` command, run as ``python -m`` with this interpreter."""


@dataclass(frozen=True)
class PlantDemoConfig:
    """Options of the plant demo; the defaults run in a few minutes on 2 cores."""

    cells: int = 2
    """Cells (>= 2: validate's spread between lots needs 2 held-out lots)."""
    lots: int = 3
    """Lots of the shift per cell (>= 2): the first lots - 1 train the candidate, the last
    is held out for validate."""
    after: int = 1
    """Lots per cell after the swap (>= 1)."""
    grasps: int = 30
    """Grasps per lot and cell."""
    quick_train: bool = False
    """Train the candidate with ``trendid train --quick`` (a few epochs: smoke runs)."""
    period_s: float = DemoConfig().period_s
    """Wall seconds between a weight and the next image."""
    seed: int = UNSEEN_SEED + 700
    """Seed of cell 1's first lot; cell k's lot i (from 0): seed + 100 (k - 1) + i."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The cell: target weight, tolerance, image size; its seed and sessions are those of the
    shipped training set (``trendid simulate``)."""
    start_timeout_s: float = 120.0
    """Longest wait for the host to load the model and every cell to be discovered, s."""
    event_timeout_s: float = 60.0
    """Longest wait for one event (a lot change, a cell's last records, a swap), s."""
    command_timeout_s: float = 900.0
    """Longest run of ``trendid simulate``, ``train`` or ``validate``, s."""

    def __post_init__(self) -> None:
        if self.cells < 2:
            raise DemoError(
                f'--plant needs at least 2 cells (validate compares held-out lots), got '
                f'{self.cells}'
            )
        if self.lots < 2:
            raise DemoError(f'lots must be >= 2 (trained and held out), got {self.lots}')
        if self.after < 1:
            raise DemoError(f'after must be >= 1, got {self.after}')
        if self.grasps < 2:
            raise DemoError(f'grasps must be >= 2, got {self.grasps}')
        if not self.period_s >= 0:
            raise DemoError(f'period must be >= 0 s, got {self.period_s}')

    @property
    def names(self) -> list[str]:
        """``cell1``..``cellN``."""
        return [f'cell{k}' for k in range(1, self.cells + 1)]

    def phase(self, i: int) -> str:
        """``shift`` (trains the candidate), ``held_out`` or ``after`` (the swap) of lot i."""
        if i < self.lots - 1:
            return 'shift'
        return 'held_out' if i == self.lots - 1 else 'after'


@dataclass(frozen=True)
class PlantLot:
    """One lot of one cell."""

    cell: str
    label: str
    """``L1``, ``L2``, ... (the batch code announced is ``<cell>-<label>``)."""
    phase: str
    """`PlantDemoConfig.phase`."""
    env: Environment


def plan(cfg: PlantDemoConfig) -> dict[str, list[PlantLot]]:
    """Per cell, its lots in order: each starts ``CHANGEOVER_S`` after the one before."""
    out = {}
    for k, cell in enumerate(cfg.names):
        factory = FACTORIES[k % len(FACTORIES)]
        t_s = SimCell(cfg.sim, factory, MATERIALS[k % 2], cfg.seed + 100 * k).t_s
        lots = []
        for i in range(cfg.lots + cfg.after):
            env = Environment(factory, MATERIALS[(k + i) % 2], cfg.seed + 100 * k + i, t_s)
            sim = env.cell(cfg.sim)
            env = replace(env, condition=sim.condition)
            for _ in range(cfg.grasps):
                sim.observe()
            t_s = sim.t_s + CHANGEOVER_S
            lots.append(PlantLot(cell, f'L{i + 1}', cfg.phase(i), env))
        out[cell] = lots
    return out


@dataclass
class _Cell:
    """One served cell and this process's monitor on it."""

    name: str
    factory: str
    monitor: CellMonitor
    model: str = 'current'
    """The model it serves now (``current`` or ``candidate``; for the live lines)."""
    label: str = ''
    start: int = 0
    """Monitor records before the current lot."""
    seen: int = 0
    grasps: int = 0
    """Grasps its node weighed so far."""

    def has(self, n: int) -> bool:
        """True once the monitor recorded ``n`` grasps."""
        return self.monitor.count() >= n


class PlantDemo(ChildOwner):
    """Runs the plant's steps over DDS (module docstring); use as a context manager."""

    def __init__(
        self, cfg: PlantDemoConfig, model: Path, out: Path, log: Callable[[str], None] = print
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.out = out
        self.log = log
        self.model = model.resolve()
        self.state = out.resolve() / 'plant_state'
        self.shipped = out.resolve() / 'shipped_sessions'
        self.candidate = out.resolve() / 'candidate.pt'
        self._cells: dict[str, _Cell] = {}
        self._host: process.RosProcess | None = None
        self._watch: FleetWatch | None = None
        self._swapper: ModelSwapper | None = None

    def _start(self) -> None:
        """The host (one process, every cell) and this process's listeners."""
        sim = self.cfg.sim
        shutil.rmtree(self.state, ignore_errors=True)
        self.state.mkdir(parents=True)
        params_file = self.out / 'plant_params.yaml'
        factories = {c: FACTORIES[k % len(FACTORIES)] for k, c in enumerate(self.cfg.names)}
        text = ''
        for cell, factory in factories.items():
            text += f'/{cell}/grasp_weight_predictor:\n  ros__parameters:\n'
            text += '    fleet_topic: ""\n'
            for name, value in as_params(sim.calibration(factory)).items():
                text += f'    {name}: {json.dumps(value)}\n'
        params_file.write_text(text)
        params: dict[str, process.ParamValue] = {
            'model_path': str(self.model),
            'state_root': str(self.state),
            'target_weight_g': sim.target_weight_g,
            'tolerance_g': sim.tolerance_g,
            'lot_detection': False,
            'diagnostics_period_s': 0.2,
        }
        cmd = [sys.executable, '-m', process.FLEET_HOST_MODULE, *process.ros_args(params)]
        cmd += ['-p', f'cells:=[{",".join(self.cfg.names)}]', '--params-file', str(params_file)]
        self._host = process.RosProcess(cmd, self.out / 'fleet_host.log', self._env)
        self._children.append(self._host)
        self._spin = spin = BackgroundSpinner()
        self._watch = FleetWatch(self.cfg.names, context=spin.context)
        self._swapper = ModelSwapper(self.cfg.names, context=spin.context)
        spin.add(self._watch)
        spin.add(self._swapper)
        for cell, factory in factories.items():
            monitor = CellMonitor(self._printer(cell), context=spin.context, namespace=f'/{cell}')
            spin.add(monitor)
            self._cells[cell] = _Cell(cell, factory, monitor)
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
                f'    {cell.name:<6} {cell.label:<3} {cell.model:<9} grasp {k:2d}/'
                f'{self.cfg.grasps}  depth {r.executed_mm:4.1f} mm  predicted {r.mean_g:5.2f} '
                f'+- {r.std_g:4.2f} g  weighed {r.weight_g:5.2f} g  '
                f'{"in tolerance" if ok else "OUT of tolerance"}'
            )

        return on_cycle

    @property
    def watch(self) -> FleetWatch:
        """The demo's own node on the plant (announcements, lot changes, diagnostics)."""
        assert self._watch is not None
        return self._watch

    def _wait(self, ready: Callable[[], bool], what: str, timeout_s: float | None = None) -> None:
        """Wait for an event (DemoError naming it on timeout or if the host exits)."""
        assert self._host is not None
        limit = self.cfg.event_timeout_s if timeout_s is None else timeout_s
        if not wait_for(ready, limit, [self._host]):
            raise DemoError(f'timed out after {limit:g} s waiting for {what} (logs in {self.out})')

    def _caught_up(self, cell: str) -> None:
        """Wait until the cell's node journaled and applied every grasp it weighed."""
        c = self._cells[cell]

        def done() -> bool:
            d = self.watch.diagnostics(cell)
            return (
                int(d.get('labelled_grasps_total', '-1')) >= c.grasps
                and d.get('trend_updates_pending') == '0'
            )

        self._wait(done, f'{cell} to journal and apply its {c.grasps} grasps')

    def _announce(self, lot: PlantLot) -> str:
        """Announce ``lot`` on its cell's ``lot/start``; the component it starts from."""
        cell = lot.cell
        self._caught_up(cell)
        self._wait(partial(self.watch.listened, cell), f'{cell} to subscribe to lot/start')
        n = len(self.watch.changes(cell))
        self.watch.announce(cell, lot.env.material, f'{cell}-{lot.label}', lot.env.start_s)
        self._wait(lambda: len(self.watch.changes(cell)) > n, f'the lot change of {cell}')
        return str(self.watch.changes(cell)[n].component)

    def _meet(self, group: list[PlantLot]) -> list[dict[str, Any]]:
        """Every cell announces and meets its lot of ``group``, side by side."""
        cfg = self.cfg
        for lot in group:
            component = self._announce(lot)
            self.log(
                f'  {lot.cell}: lot {lot.label} announced ({lot.env.factory} '
                f'{lot.env.material}, cell seed {lot.env.seed}); it starts from {component}'
            )
        sims = []
        for lot in group:
            c = self._cells[lot.cell]
            c.label, c.start = lot.label, c.monitor.count()
            log_path = self.out / f'sim_cell_{lot.cell}_{lot.label}.log'
            sims.append(
                start_sim_cell(
                    lot.env, cfg.sim, cfg.grasps, cfg.period_s, f'/{lot.cell}', log_path, self._env
                )
            )
            self._children.append(sims[-1])
        assert self._host is not None
        limit = cfg.start_timeout_s + cfg.grasps * (cfg.period_s + 2.0)
        finish_sim_cells(sims, limit, [self._host])
        out = []
        for lot in group:
            c = self._cells[lot.cell]
            self._wait(partial(c.has, c.start + cfg.grasps), f'the last grasps of {lot.cell}')
            recs = list(c.monitor.records[c.start : c.start + cfg.grasps])
            c.grasps += len(recs)
            weights = np.array([r.weight_g for r in recs])
            replayed, _ = replay(lot.env, cfg.sim, np.array([r.executed_mm for r in recs]))
            bad = first_mismatch(weights, replayed)
            if bad is not None:
                raise DemoError(
                    f'{lot.cell} {lot.label} grasp {bad + 1}: weighed {weights[bad]:.6f} g but '
                    f'the simulator gives {replayed[bad]:.6f} g (the topics were not joined)'
                )
            out.append(
                {
                    'cell': lot.cell,
                    'label': lot.label,
                    'phase': lot.phase,
                    'model': c.model,
                    'factory': lot.env.factory,
                    'material': lot.env.material,
                    'seed': lot.env.seed,
                    'condition': lot.env.condition,
                    'start_s': lot.env.start_s,
                    'chosen_mm': [r.chosen_mm for r in recs],
                    'executed_mm': [r.executed_mm for r in recs],
                    'mean_g': [r.mean_g for r in recs],
                    'weight_g': [r.weight_g for r in recs],
                }
            )
        return out

    def _command(self, args: list[str], name: str) -> tuple[int, str, float]:
        """Run ``trendid ARGS`` (exit code, its log, seconds), watching the host."""
        self.log(f'  $ trendid {" ".join(args)}')
        t0 = time.monotonic()
        child = process.RosProcess(
            [sys.executable, '-m', CLI, *args], self.out / f'{name}.log', self._env
        )
        self._children.append(child)
        self._wait(lambda: child.poll() is not None, f'trendid {name}', self.cfg.command_timeout_s)
        return child.stop(), child.log_text(), time.monotonic() - t0

    def _simulate(self) -> None:
        """The shipped training set as bags (the sessions the shipped model trained on)."""
        shutil.rmtree(self.shipped, ignore_errors=True)
        sim = self.cfg.sim
        args = ['simulate', '--out', str(self.shipped)]
        args += ['--sessions', str(sim.sessions_per_material), '--seed', str(sim.seed)]
        code, text, _ = self._command(args, 'simulate')
        if code != 0:
            raise DemoError(f'trendid simulate exited with code {code}:\n{text[-2000:]}')

    def _train(self, inputs: str) -> dict[str, Any]:
        """``trendid train`` of the candidate on the shipped sessions and the journals."""
        records = [str(self.shipped), *(str(self.state / c) for c in self.cfg.names)]
        args = ['train', *records, '--inputs', inputs, '--out', str(self.candidate)]
        args += ['--no-progress', *(['--quick'] if self.cfg.quick_train else [])]
        code, text, seconds = self._command(args, 'train')
        if code != 0:
            raise DemoError(f'trendid train exited with code {code}:\n{text[-2000:]}')
        said = [line for line in text.splitlines() if line.startswith('trained on ')]
        self.log(f'  {said[-1] if said else "trained"} ({seconds:.0f} s)')
        return {
            'command': ['trendid', *args],
            'seconds': seconds,
            'schedule': 'quick (--quick: a few epochs)'
            if self.cfg.quick_train
            else 'the default (trendid train)',
            'inputs': inputs,
            'summary': said[-1] if said else '',
        }

    def _validate(self) -> dict[str, Any]:
        """``trendid validate`` of the candidate against the current model (its report)."""
        sim = self.cfg.sim
        path = self.out.resolve() / 'validate.json'
        records = [str(self.shipped), *(str(self.state / c) for c in self.cfg.names)]
        args = ['validate', '--candidate', str(self.candidate), '--current', str(self.model)]
        args += [*records, '--last', '0', '--json', str(path)]
        args += ['--target-g', repr(sim.target_weight_g), '--tol-g', repr(sim.tolerance_g)]
        code, text, seconds = self._command(args, 'validate')
        if code not in (0, 3):
            raise DemoError(f'trendid validate exited with code {code}:\n{text[-2000:]}')
        lines = text.splitlines()
        first = next((i for i, line in enumerate(lines) if line.startswith('lots ')), None)
        last = next(
            (i for i, line in enumerate(lines) if line.startswith(('PROMOTE ', 'KEEP '))), None
        )
        if first is None or last is None:
            raise DemoError(f'trendid validate printed no table:\n{text[-2000:]}')
        printed = '\n'.join(lines[first : last + 1])
        self.log(printed)
        report = json.loads(path.read_text())
        return {
            'command': ['trendid', *args],
            'seconds': seconds,
            'exit_code': code,
            'decision': report['rule']['decision'],
            'table': printed,
            'report': report,
        }

    def _swap(self, fingerprint: str) -> dict[str, dict[str, Any]]:
        """Swap the candidate into every cell; their answers and diagnostics after."""
        assert self._swapper is not None
        swapper, out = self._swapper, {}
        for cell in self.cfg.names:
            before = self.watch.diagnostics(cell).get('model_fingerprint', '')
            self._wait(partial(swapper.offered, cell), f'{cell} to offer ~/load_model')
            t0 = time.monotonic()
            answer: SwapOutcome = swapper.swap(cell, str(self.candidate), self.cfg.event_timeout_s)
            wall = time.monotonic() - t0
            if not answer.success:
                raise DemoError(f'{cell} refused the candidate: {answer.message}')
            if answer.fingerprint != fingerprint:
                raise DemoError(f'{cell} serves {answer.fingerprint}, not the candidate')

            def shows(c: str = cell) -> bool:
                return self.watch.diagnostics(c).get('model_fingerprint') == fingerprint

            self._wait(shows, f"{cell}'s /diagnostics to name the candidate's fingerprint")
            d = self.watch.diagnostics(cell)
            self._cells[cell].model = 'candidate'
            self.log(
                f'  {cell}: ~/load_model in {answer.swap_s:.3f} s (call {wall:.2f} s): '
                f'{answer.refit_grasps} grasps of the current lot refitted, '
                f'{answer.reseeded_lots} library lots re-seeded, {answer.dropped_lots} '
                f'dropped; fingerprint {before[:12]} -> {answer.fingerprint[:12]}'
            )
            out[cell] = {
                **answer.as_dict(),
                'call_s': wall,
                'fingerprint_before': before,
                'diagnostics_fingerprint': d.get('model_fingerprint', ''),
                'diagnostics_model': d.get('model', ''),
                'diagnostics_swaps': d.get('model_swaps', ''),
            }
        return out

    def run(self) -> dict[str, Any]:
        """Every step (module docstring); what each measured."""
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
        current = GraspModel.load(self.model)
        by_step: list[list[PlantLot]] = [
            [lots[c][i] for c in cfg.names] for i in range(cfg.lots + cfg.after)
        ]
        met: list[dict[str, Any]] = []
        self.log(
            f'1. the shift on the current model: {", ".join(cfg.names)} meet lots '
            f'L1..L{cfg.lots - 1} ({cfg.grasps} grasps each), side by side'
        )
        for group in by_step[: cfg.lots - 1]:
            met += self._meet(group)
        for cell in cfg.names:
            self._caught_up(cell)
        self.log(
            '2. train a candidate on the shipped training set (its sessions as bags) and what '
            'the cells recorded (their state_dirs, each lot a session)'
        )
        self._simulate()
        shipped = {p.name for p in self.shipped.iterdir() if p.is_dir()}
        known = shipped & {s.name for s in current.sessions}
        self.log(
            f"  {len(known)} of the {len(shipped)} shipped sessions are the current model's "
            'training sessions (validate checks nothing is forgotten on those)'
        )
        trained = self._train(current.config.inputs)
        self.log(
            f'3. the cells go on with lot L{cfg.lots} on the current model: the held-out lot '
            '(neither model trained on it)'
        )
        met += self._meet(by_step[cfg.lots - 1])
        for cell in cfg.names:
            self._caught_up(cell)
        self.log(
            '4. trendid validate: the candidate against the current model on the held-out lots '
            '(fresh) and on the shipped sessions (trained: nothing forgotten)'
        )
        validated = self._validate()
        decision = validated['decision']
        self.log(
            f'5. swap the candidate into the running cells (~/load_model); validate said '
            f'{decision.upper()}'
            + (
                ''
                if decision == 'promote'
                else ': swapped anyway to show the swap (a plant keeps the current model: '
                "validate's exit code 3)"
            )
        )
        fingerprint = model_fingerprint(GraspModel.load(self.candidate))
        swaps = self._swap(fingerprint)
        self.log(f'6. the cells go on with {cfg.after} more lot(s) on the candidate')
        for group in by_step[cfg.lots :]:
            met += self._meet(group)
        for cell in cfg.names:
            self._caught_up(cell)
        return {
            'lots': met,
            'train': trained,
            'validate': validated,
            'swaps': swaps,
            'candidate_fingerprint': fingerprint,
            'current_fingerprint': model_fingerprint(current),
            'grasps_made': {c: self._cells[c].grasps for c in cfg.names},
        }


def journal_counts(state: Path, cells: list[str]) -> dict[str, dict[str, Any]]:
    """Per cell: the labelled grasps and lots its journal holds, and its bad records."""
    out = {}
    for cell in cells:
        lots = JournalLots(state / cell)
        sessions = list(lots)
        out[cell] = {
            'grasps': sum(len(s) for s in sessions),
            'sessions': len(sessions),
            'bad_records': list(lots.report.bad),
        }
    return out


def run_plant_demo(
    cfg: PlantDemoConfig,
    out: Path,
    log: Callable[[str], None] = print,
    model: Path | None = None,
) -> FleetDemoResult:
    """Run the demo into ``out``; write the JSON summary and the figure (DemoError: why not)."""
    t0 = time.monotonic()
    make_out_dir(out)
    model_path, _ = trend_model(out, log, model)
    log(
        f'plant demo over DDS: {", ".join(cfg.names)} run a shift on {model_path}, their '
        f'journals train a candidate, trendid validate compares, the candidate is swapped in '
        f'and the cells go on; a grasp every {cfg.period_s:g} s + compute; logs in {out}'
    )
    with PlantDemo(cfg, model_path, out, log) as demo:
        found = demo.run()
        state = demo.state
    journals = journal_counts(state, cfg.names)
    lost = {
        c: (found['grasps_made'][c], j['grasps'])
        for c, j in journals.items()
        if j['grasps'] != found['grasps_made'][c]
    }
    if lost:
        raise DemoError(f'journal grasps differ from the grasps the cells made: {lost}')
    config = {
        'cells': cfg.names,
        'factories': {c: FACTORIES[k % len(FACTORIES)] for k, c in enumerate(cfg.names)},
        'lots': cfg.lots,
        'after': cfg.after,
        'grasps': cfg.grasps,
        'period_s': cfg.period_s,
        'seed': cfg.seed,
        'target_g': cfg.sim.target_weight_g,
        'tolerance_g': cfg.sim.tolerance_g,
        'current_model': str(model_path),
        'candidate_model': str(out / 'candidate.pt'),
        'held_out': f'L{cfg.lots}',
        'swap': '~/load_model',
    }
    seconds = time.monotonic() - t0
    report = plant_report.build(config, found, journals, machine_info(), seconds)
    files = {'summary': out / 'demo_plant.json', 'figure': out / 'plant_before_after.png'}
    plant_report.write(report, files['summary'])
    plant_report.plot(report, files['figure'])
    return FleetDemoResult(plant_report.table(report), files, seconds, report)
