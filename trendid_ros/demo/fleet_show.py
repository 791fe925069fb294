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

A scenario of the demo driver (`host.CellHost`: every grasp recorded from the topics and
checked against the simulator replayed on its depths); the scores, table, ``demo_fleet.json``
and ``fleet_cold_start.png`` are `fleet_report`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo import fleet_report
from trendid_ros.demo.config import (
    UNSEEN_SEED,
    DemoConfig,
    DemoError,
    Environment,
    make_out_dir,
)
from trendid_ros.demo.host import CellHost, HostConfig, Meeting
from trendid_ros.demo.models import trend_model
from trendid_ros.evaluation.report import machine_info
from trendid_ros.nodes.cell_calibration import as_params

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
        t_s, _ = env.next_start_s(sim, grasps)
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


def _scenario(
    host: CellHost, cfg: FleetDemoConfig
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Both phases; (per lot: both cells' runs; the sender records heard)."""
    host.wait_ready()
    log, watch = host.log, host.watch
    lots = plan(cfg)
    sent: dict[str, str] = {}  # batch -> the lot_id its sender closed
    rounds = -(-len(lots) // len(cfg.senders))
    log(
        f'phase 1: {", ".join(cfg.senders)} meet {len(lots)} lots ({cfg.grasps} grasps '
        'each) and close them; every closed lot goes out on /fleet/lots'
    )
    last: dict[str, str] = {}
    for r in range(rounds):
        group = lots[r * len(cfg.senders) : (r + 1) * len(cfg.senders)]
        ended = host.meet([Meeting(lot.sender, lot.batch, lot.batch, lot.sent) for lot in group])
        for lot, (change, _) in zip(group, ended, strict=True):
            if lot.sender in last:
                sent[last[lot.sender]] = change.ended_lot
            last[lot.sender] = lot.batch
    for sender, batch in last.items():
        change = host.announce(sender, '', '', 0.0)
        sent[batch] = change.ended_lot
        log(f'  {sender}: end of shift announced; lot {batch} closed')
    missing = sorted(b for b, lot_id in sent.items() if not lot_id)
    if missing:
        raise DemoError(f'lots {", ".join(missing)} were not recorded in a lot library')
    for batch, lot_id in sorted(sent.items()):
        log(f'  lot {batch}: record {lot_id}')
    ids = set(sent.values())
    receiver = cfg.receiver

    def all_heard() -> bool:
        added = int(watch.diagnostics(receiver).get('fleet_lots_added', '-1'))
        return ids <= set(watch.heard()) and added >= len(ids)

    host.wait(all_heard, f'{receiver} to add the {len(ids)} records of /fleet/lots')
    records = [
        {
            'lot_id': h.lot_id,
            'cell': h.cell,
            'batch': h.batch,
            'material': h.material,
            'grasps': h.grasps,
        }
        for h in watch.heard().values()
        if h.lot_id in ids
    ]
    log(
        f'the fleet: {receiver} heard and added {len(ids)} records on /fleet/lots; '
        f'{DEAF} heard nothing (fleet_topic empty)'
    )
    log(
        f'phase 2: {receiver} (heard the fleet) and {DEAF} (heard nothing) meet the same '
        'lots, each announced with its batch code'
    )
    out = []
    for lot in lots:
        pair = host.meet([Meeting(c, lot.batch, lot.batch, lot.met) for c in (receiver, DEAF)])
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
    host = HostConfig(
        names=[*cfg.senders, cfg.receiver, DEAF],
        model=model_path,
        params=as_params(cfg.sim.calibration(FLEET_LOTS[0][0])),  # each sim_cell sets its own
        cell_params={DEAF: {'fleet_topic': ''}},
        sim=cfg.sim,
        grasps=cfg.grasps,
        period_s=cfg.period_s,
        start_timeout_s=cfg.start_timeout_s,
        event_timeout_s=cfg.event_timeout_s,
    )
    with CellHost(host, out, out / 'fleet_state', log) as demo:
        lots, records = _scenario(demo, cfg)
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
