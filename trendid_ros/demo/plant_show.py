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
5. the cells follow validate's decision, as a plant does: PROMOTE swaps the candidate into
   every running cell (``~/load_model``; each cell's ``/diagnostics`` must then name the
   candidate's fingerprint), KEEP leaves the current model in force;
6. the cells meet ``after`` more lots on the model in force: the candidate after a swap, the
   current model when kept (what keeping gave).

A scenario of the demo driver (`host.CellHost`: every grasp recorded from the topics and
checked against the simulator replayed on its depths); when the host has stopped, each
journal's labelled grasps are counted against the grasps its cell made (none lost across a
swap). `plant_report` gives the table, ``demo_plant.json`` and ``plant_before_after.png``.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trendid_ros.core.lots import model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo import plant_report
from trendid_ros.demo.config import (
    UNSEEN_SEED,
    DemoConfig,
    DemoError,
    Environment,
    make_out_dir,
)
from trendid_ros.demo.fleet_show import FleetDemoResult
from trendid_ros.demo.host import CellHost, HostConfig, Meeting
from trendid_ros.demo.models import trend_model
from trendid_ros.evaluation.report import machine_info
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.journal_sessions import JournalLots

FACTORIES = ('f1', 'f2', 'f3')
"""Cell k's factory (robot and gripper): FACTORIES[(k - 1) % 3]."""
MATERIALS = ('green_onion', 'chili')
"""Lot i of cell k is of MATERIALS[(k + i) % 2]: the cells alternate."""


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
        """``shift`` (trains the candidate), ``held_out`` or ``after`` (the decision) of lot i."""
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
            next_s, sim = env.next_start_s(cfg.sim, cfg.grasps)
            env, t_s = replace(env, condition=sim.condition), next_s
            lots.append(PlantLot(cell, f'L{i + 1}', cfg.phase(i), env))
        out[cell] = lots
    return out


class _Plant:
    """The plant scenario's steps on the driver (module docstring)."""

    def __init__(self, host: CellHost, cfg: PlantDemoConfig, model: Path) -> None:
        self.host, self.cfg, self.log = host, cfg, host.log
        self.model = model.resolve()
        out = host.out.resolve()
        self.shipped = out / 'shipped_sessions'
        self.candidate = out / 'candidate.pt'
        self.validated = out / 'validate.json'

    def _meet(self, group: list[PlantLot]) -> list[dict[str, Any]]:
        """Every cell meets its lot of ``group``, side by side; the lots as the JSON has them."""
        met = self.host.meet(
            [Meeting(x.cell, x.label, f'{x.cell}-{x.label}', x.env) for x in group]
        )
        out = []
        for lot, (_, recs) in zip(group, met, strict=True):
            out.append(
                {
                    'cell': lot.cell,
                    'label': lot.label,
                    'phase': lot.phase,
                    'model': self.host.cells[lot.cell].model,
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
        for cell in self.cfg.names:
            self.host.caught_up(cell)
        return out

    def _command(
        self, args: list[str], name: str, ok: tuple[int, ...] = (0,)
    ) -> tuple[int, str, float]:
        code, text, seconds = self.host.command(args, name, self.cfg.command_timeout_s)
        if code not in ok:
            raise DemoError(f'trendid {name} exited with code {code}:\n{text[-2000:]}')
        return code, text, seconds

    def _records(self) -> list[str]:
        """The inputs of train and validate: the shipped sessions and every cell's state_dir."""
        return [str(self.shipped), *(str(self.host.state / c) for c in self.cfg.names)]

    def _train(self, inputs: str) -> dict[str, Any]:
        """``trendid train`` of the candidate on the shipped sessions and the journals."""
        args = ['train', *self._records(), '--inputs', inputs, '--out', str(self.candidate)]
        args += ['--no-progress', *(['--quick'] if self.cfg.quick_train else [])]
        _, text, seconds = self._command(args, 'train')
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
        args = ['validate', '--candidate', str(self.candidate), '--current', str(self.model)]
        args += [*self._records(), '--last', '0', '--json', str(self.validated)]
        args += ['--target-g', repr(sim.target_weight_g), '--tol-g', repr(sim.tolerance_g)]
        code, text, seconds = self._command(args, 'validate', (0, 3))
        lines = text.splitlines()
        first = next((i for i, line in enumerate(lines) if line.startswith('lots ')), None)
        last = next(
            (i for i, line in enumerate(lines) if line.startswith(('PROMOTE ', 'KEEP '))), None
        )
        if first is None or last is None:
            raise DemoError(f'trendid validate printed no table:\n{text[-2000:]}')
        printed = '\n'.join(lines[first : last + 1])
        self.log(printed)
        report = json.loads(self.validated.read_text())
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
        host, out = self.host, {}
        for cell in self.cfg.names:
            before = host.watch.diagnostics(cell).get('model_fingerprint', '')
            answer, wall = host.swap(cell, self.candidate)
            if not answer.success:
                raise DemoError(f'{cell} refused the candidate: {answer.message}')
            if answer.fingerprint != fingerprint:
                raise DemoError(f'{cell} serves {answer.fingerprint}, not the candidate')

            def shows(c: str = cell) -> bool:
                return host.watch.diagnostics(c).get('model_fingerprint') == fingerprint

            host.wait(shows, f"{cell}'s /diagnostics to name the candidate's fingerprint")
            d = host.watch.diagnostics(cell)
            host.cells[cell].model = 'candidate'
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
        cfg, log = self.cfg, self.log
        self.host.wait_ready()
        lots = plan(cfg)
        current = GraspModel.load(self.model)
        by_step = [[lots[c][i] for c in cfg.names] for i in range(cfg.lots + cfg.after)]
        log(
            f'1. the shift on the current model: {", ".join(cfg.names)} meet lots '
            f'L1..L{cfg.lots - 1} ({cfg.grasps} grasps each), side by side'
        )
        met = [lot for group in by_step[: cfg.lots - 1] for lot in self._meet(group)]
        log(
            '2. train a candidate on the shipped training set (its sessions as bags) and what '
            'the cells recorded (their state_dirs, each lot a session)'
        )
        shutil.rmtree(self.shipped, ignore_errors=True)
        args = ['simulate', '--out', str(self.shipped)]
        args += ['--sessions', str(cfg.sim.sessions_per_material), '--seed', str(cfg.sim.seed)]
        self._command(args, 'simulate')
        shipped = {p.name for p in self.shipped.iterdir() if p.is_dir()}
        known = shipped & {s.name for s in current.sessions}
        log(
            f"  {len(known)} of the {len(shipped)} shipped sessions are the current model's "
            'training sessions (validate checks nothing is forgotten on those)'
        )
        trained = self._train(current.config.inputs)
        log(
            f'3. the cells go on with lot L{cfg.lots} on the current model: the held-out lot '
            '(neither model trained on it)'
        )
        met += self._meet(by_step[cfg.lots - 1])
        log(
            '4. trendid validate: the candidate against the current model on the held-out lots '
            '(fresh) and on the shipped sessions (trained: nothing forgotten)'
        )
        validated = self._validate()
        fingerprint = model_fingerprint(GraspModel.load(self.candidate))
        if validated['decision'] == 'promote':
            log(
                '5. validate said PROMOTE: the candidate is swapped into the running cells '
                '(~/load_model)'
            )
            swaps = self._swap(fingerprint)
            model = 'the candidate'
        else:
            log('5. validate said KEEP: the cells keep the current model (no swap)')
            swaps, model = {}, 'the current model (kept)'
        log(f'6. the cells go on with {cfg.after} more lot(s) on {model}')
        for group in by_step[cfg.lots :]:
            met += self._meet(group)
        return {
            'lots': met,
            'train': trained,
            'validate': validated,
            'swaps': swaps,
            'candidate_fingerprint': fingerprint,
            'current_fingerprint': model_fingerprint(current),
            'grasps_made': {c: self.host.cells[c].grasps for c in cfg.names},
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
    factories = {c: FACTORIES[k % len(FACTORIES)] for k, c in enumerate(cfg.names)}
    host = HostConfig(
        names=cfg.names,
        model=model_path,
        params={},
        cell_params={
            c: {'fleet_topic': '', **as_params(cfg.sim.calibration(f))}
            for c, f in factories.items()
        },
        sim=cfg.sim,
        grasps=cfg.grasps,
        period_s=cfg.period_s,
        start_timeout_s=cfg.start_timeout_s,
        event_timeout_s=cfg.event_timeout_s,
        show_model=True,
    )
    state = out.resolve() / 'plant_state'
    with CellHost(host, out, state, log) as demo:
        found = _Plant(demo, cfg, model_path).run()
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
        'factories': factories,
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
        'swap': '~/load_model on PROMOTE',
    }
    seconds = time.monotonic() - t0
    report = plant_report.build(config, found, journals, machine_info(), seconds)
    files = {'summary': out / 'demo_plant.json', 'figure': out / 'plant_before_after.png'}
    plant_report.write(report, files['summary'])
    plant_report.plot(report, files['figure'])
    return FleetDemoResult(plant_report.table(report), files, seconds, report)
