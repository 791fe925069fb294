# mypy: disable-error-code="no-untyped-call"
"""The packs through the live node: closed loop against ``sim_cell``, per pack policy.

For each variant (:data:`VARIANTS`: the node's pack parameters) and each environment
(:data:`ENVIRONMENTS`, seeds ``seed`` + k: the demo's unseen seeds), one run: a fresh
``grasp_weight_node`` process (its own namespace and ``state_dir``; ``lot_detection`` off, so
the run is one lot; the factory's cell calibration as parameters, which ``sim_cell`` sets
again) and one ``sim_cell`` process of that environment for ``grasps`` grasps (per-grasp
scale, each image after the node's Trend update of the grasp before), both children with this
process's DDS isolation (`process.child_env`: its own domain id, LOCALHOST) and stopped before
the next run. Once the cell exited, a listener here waits for two ``/diagnostics`` of the node
that count every grasp journaled and applied and every done pack in the lot, and keeps the
node's own figures of the lot (``lot_pack*``, ``lot_giveaway_*``, ``lot_compliance``); then the
node is stopped and its journal read (`nodes.journal.read_lots`, what ``trendid report``
reads).

Per run: the node's figures (``node``); the same rule (`core.average_quantity.compliance`)
over the journal's pack records (``journal``: must equal ``node``, ``cross_check``), and over
the packs whose first grasp is grasp ``shots`` + 1 or later (``after_shots``: the issue's
"grasps 6 on"); each pack's weight against the sum of the journal's grasp weights it holds
(``cross_check.packs_equal_grasp_sums``: the raw weights); the grasps within +-tolerance; the
decisions at the cell's deepest insertion (``decided_at_deepest``: where no deeper grasp can
add weight).
Per variant: the lots that comply, and every lot's packs pooled as one batch (``pooled``,
``pooled_after_shots``; a figure, not a lot's verdict). Machine facts and wall times beside.

``trendid bench --packs --out FILE`` (``--model FILE``; ``--quick``: 1 environment x 10
grasps), or ``python -m trendid_ros.bench.node_packs --out FILE`` with ``--variants``,
``--environments``, ``--grasps`` (the committed run: docs/results/node_packs.json;
docs/BENCHMARKS.md, "Packs through the live node").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from trendid_ros.bench.errors import BenchError
from trendid_ros.bench.machine import machine_facts
from trendid_ros.core.average_quantity import (
    Compliance,
    Tolerance,
    compliance,
    tolerable_negative_error,
)
from trendid_ros.core.machine import load_average
from trendid_ros.core.packs import PackDone
from trendid_ros.core.sim import SimConfig
from trendid_ros.evaluation.report import plain
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.diagnostics import NodeStats, pack_values
from trendid_ros.nodes.journal import JOURNAL_NAME, JournaledLot, read_lots
from trendid_ros.nodes.spinner import BackgroundSpinner, background_spinner

MODULE = 'trendid_ros.bench.node_packs'
DEEPEST_MM = 0.05
"""``decided_at_deepest``: decisions within this of the cell's deepest insertion, mm."""
DEFAULT_MODEL = Path(__file__).resolve().parents[2] / 'models' / 'default.pt'
"""The shipped model (a source checkout's)."""

VARIANTS: dict[str, dict[str, process.ParamValue]] = {
    'max_in_tolerance': {'policy': 'max_in_tolerance', 'pack_max_topups': 0},
    'average_quantity': {'policy': 'average_quantity', 'pack_max_topups': 0},
    'average_quantity_topup1': {'policy': 'average_quantity', 'pack_max_topups': 1},
    'average_quantity_topup2': {'policy': 'average_quantity', 'pack_max_topups': 2},
}
"""Name: the node parameters of each variant (every other pack parameter its default).
``max_in_tolerance`` one grasp a pack is the node's default, the issue's baseline."""

ENVIRONMENTS = (
    ('f1', 'green_onion'),
    ('f2', 'chili'),
    ('f3', 'green_onion'),
    ('f1', 'chili'),
    ('f2', 'green_onion'),
)
"""(factory, material) of environment k, seed ``seed`` + k; its latent condition is drawn
from the seed."""

UNSEEN_SEED = 90_000
"""The demo's first unseen seed (far from the training data's; models/README.md)."""

FIGURES = (
    'packs',
    'grasps',
    'mean_g',
    'below_t1',
    'below_t1_fraction',
    'rejects',
    'giveaway_g',
    'giveaway_pct',
    'grasps_per_pack',
    'verdict',
)
"""The compliance figures a run reports (`Compliance.as_dict`'s keys)."""

NODE_KEYS = {
    'packs': 'lot_packs',
    'mean_g': 'lot_pack_mean_g',
    'below_t1': 'lot_packs_below_t1',
    'below_t1_fraction': 'lot_packs_below_t1_fraction',
    'rejects': 'lot_pack_rejects',
    'giveaway_g': 'lot_giveaway_g',
    'giveaway_pct': 'lot_giveaway_pct',
    'grasps_per_pack': 'lot_pack_grasps_per_pack',
    'verdict': 'lot_compliance',
}
"""Figure: the node's ``/diagnostics`` key of it (docs/INTERFACE.md)."""


@dataclass(frozen=True)
class NodePacksConfig:
    """What the measurement runs (module docstring)."""

    model: Path = DEFAULT_MODEL
    """The node's checkpoint."""
    variants: tuple[str, ...] = tuple(VARIANTS)
    """The variants to run, :data:`VARIANTS` names, in order."""
    environments: int = len(ENVIRONMENTS)
    """Environments per variant (1..len(ENVIRONMENTS))."""
    grasps: int = 90
    """Grasps of each run."""
    seed: int = UNSEEN_SEED
    """Seed of environment 0 (k: seed + k)."""
    shots: int = 5
    """``after_shots``: the packs whose first grasp comes after this many grasps."""
    target_g: float = 6.0
    """Qn, the node's ``target_weight_g``."""
    tolerance_g: float = 0.75
    """The node's ``tolerance_g`` (``max_in_tolerance``'s band; the success rate's)."""
    period_s: float = 0.0
    """``sim_cell`` ``period_s``: wall seconds between a weight and the next image (the cell
    waits for the node's Trend update in any case)."""
    start_timeout_s: float = 180.0
    """Longest a run may take to start (the node loading its model, discovery), s."""
    grasp_timeout_s: float = 10.0
    """Longest a grasp cycle may take on average (the run's limit is start + grasps x this), s."""
    settle_timeout_s: float = 60.0
    """Longest wait after the cell exits for the node's diagnostics to count every grasp, s."""
    diagnostics_period_s: float = 0.2
    """The node's ``diagnostics_period_s``."""

    def __post_init__(self) -> None:
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown or not self.variants:
            raise BenchError(f'variants {unknown or "(none)"}: known {sorted(VARIANTS)}')
        if not 1 <= self.environments <= len(ENVIRONMENTS):
            raise BenchError(f'environments must be 1..{len(ENVIRONMENTS)}')
        if self.grasps < 1 or self.shots < 0:
            raise BenchError('grasps must be >= 1 and shots >= 0')

    def envs(self) -> list[tuple[str, str, int]]:
        """(factory, material, seed) of each environment."""
        return [
            (f, m, self.seed + k) for k, (f, m) in enumerate(ENVIRONMENTS[: self.environments])
        ]


@dataclass
class _Listener:
    """The newest ``/diagnostics`` status of each node (by ``hardware_id``), and a count."""

    node: Node
    lock: threading.Lock = field(default_factory=threading.Lock)
    status: dict[str, tuple[int, dict[str, str]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.DIAGNOSTICS_QOS
        )

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for s in msg.status:
                n = self.status.get(s.hardware_id, (0, {}))[0]
                self.status[s.hardware_id] = (n + 1, {kv.key: kv.value for kv in s.values})

    def get(self, hardware_id: str) -> tuple[int, dict[str, str]]:
        with self.lock:
            return self.status.get(hardware_id, (0, {}))


def _settled(d: dict[str, str], grasps: int) -> bool:
    """Every grasp journaled and applied, every done pack in the lot's figures."""
    return (
        int(d.get('labelled_grasps_total', '-1')) >= grasps
        and d.get('trend_updates_pending') == '0'
        and d.get('lot_packs') == d.get('packs_total')
    )


def _wait_settled(
    listen: _Listener, hw: str, grasps: int, timeout_s: float, node: process.RosProcess
) -> dict[str, str]:
    """Two statuses in a row that are settled and agree on the packs: the second one."""
    deadline = time.monotonic() + timeout_s
    seen, first = 0, None
    d: dict[str, str] = {}
    while time.monotonic() < deadline:
        if node.poll() is not None:
            raise BenchError(node.exit_reason() or 'the node exited')
        n, d = listen.get(hw)
        if n > seen:
            seen = n
            if _settled(d, grasps):
                if first is not None and first.get('lot_packs') == d.get('lot_packs'):
                    return d
                first = d
            else:
                first = None
        time.sleep(0.05)
    raise BenchError(f'{hw}: no settled /diagnostics within {timeout_s:g} s (last: {d})')


def _node_figures(d: dict[str, str]) -> dict[str, Any]:
    """The node's figures of the lot, parsed from its status."""
    out: dict[str, Any] = {}
    for fig, key in NODE_KEYS.items():
        v = d[key]
        if fig == 'verdict':
            out[fig] = v
        elif fig in ('packs', 'below_t1', 'rejects'):
            out[fig] = int(v)
        else:
            out[fig] = float(v) if v != 'nan' else None
    out['packs_total'] = int(d['packs_total'])
    out['packs_timed_out'] = int(d['packs_timed_out'])
    out['pack_open_grasps'] = int(d['pack_open_grasps'])
    out['decision_ms_p50'] = float(d['decision_ms_p50'])
    out['labelled_grasps_total'] = int(d['labelled_grasps_total'])
    out['model_fingerprint'] = d.get('model_fingerprint', '')
    out['model_info'] = d.get('model_info', '')
    return out


def _figures(c: Compliance) -> dict[str, Any]:
    d = c.as_dict()
    return {k: plain(d[k]) for k in FIGURES}


def _judge(packs: Sequence[PackDone], qn: float, t1: float) -> Compliance:
    return compliance([p.weight_g for p in packs], qn, t1, [p.grasps for p in packs])


def _node_equals_journal(status: dict[str, str], packs: list[PackDone], tol: Tolerance) -> bool:
    """The node's ``lot_*`` keys equal, as text, what its rule makes of the journal's packs."""
    stats = NodeStats(quantity=tol, lot_packs=packs, packs_total=len(packs))
    again = pack_values(stats)
    return all(status.get(k) == v for k, v in again.items() if k.startswith('lot_'))


def _weight_and_decision(body: dict[str, Any]) -> tuple[float, float]:
    """A grasp record's weight and the depth the node decided, g and mm."""
    return float(body['weight_g']), float(body.get('decided_depth_mm', math.nan))


def _read_journal(state: Path) -> JournaledLot[tuple[float, float]]:
    with open(state / JOURNAL_NAME, 'rb') as f:
        lots = list(read_lots(f, _weight_and_decision))
    if len(lots) != 1:
        raise BenchError(f'{state}: {len(lots)} lots in the journal, expected 1')
    return lots[0]


def _run_one(
    cfg: NodePacksConfig,
    variant: str,
    env: tuple[str, str, int],
    namespace: str,
    work: Path,
    listen: _Listener,
    child_env: dict[str, str],
) -> dict[str, Any]:
    """One run (module docstring): the node's figures, the journal's, the cross-checks."""
    factory, material, seed = env
    sim = SimConfig()
    state = work / namespace.strip('/') / 'state'
    params: dict[str, process.ParamValue] = {
        'model_path': str(cfg.model.resolve()),
        'state_dir': str(state),
        'target_weight_g': cfg.target_g,
        'tolerance_g': cfg.tolerance_g,
        'lot_detection': False,
        'diagnostics_period_s': cfg.diagnostics_period_s,
        **as_params(sim.calibration(factory)),
        **VARIANTS[variant],
    }
    remaps = {'__ns': namespace}
    logs = work / namespace.strip('/')
    t0 = time.monotonic()
    with process.RosProcess.module(
        process.NODE_MODULE, params, logs / 'grasp_weight_node.log', remaps, child_env
    ) as node:
        cell_params: dict[str, process.ParamValue] = {
            'factory': factory,
            'material': material,
            'seed': seed,
            'grasps': cfg.grasps,
            'period_s': cfg.period_s,
            'image_px': sim.image_px,
            'min_subscribers': 1,
        }
        with process.RosProcess.module(
            process.SIM_CELL_MODULE, cell_params, logs / 'sim_cell.log', remaps, child_env
        ) as cell:
            limit = cfg.start_timeout_s + cfg.grasps * (cfg.period_s + cfg.grasp_timeout_s)
            deadline = time.monotonic() + limit
            while cell.poll() is None:
                if node.poll() is not None:
                    raise BenchError(node.exit_reason() or 'the node exited')
                if time.monotonic() > deadline:
                    raise BenchError(
                        f'sim_cell did not finish within {limit:g} s ({cell.log_path})'
                    )
                time.sleep(0.05)
            if cell.poll() != 0:
                raise BenchError(cell.exit_reason() or 'sim_cell failed')
        cell_s = time.monotonic() - t0
        hw = f'{namespace}/{topics.NODE_NAME}'
        status = _wait_settled(listen, hw, cfg.grasps, cfg.settle_timeout_s, node)
        code = node.stop()
        if code != 0:
            raise BenchError(node.exit_reason() or f'the node exited with {code}')
    lot = _read_journal(state)
    weights = [g.value[0] for g in lot.grasps]
    decided = [g.value[1] for g in lot.grasps]
    tol = tolerable_negative_error(cfg.target_g)
    packs = lot.packs
    node_fig = _node_figures(status)
    journal_fig = _figures(_judge(packs, cfg.target_g, tol.t1_g))
    first, sums_ok, late = 0, True, []
    for p in packs:  # a pack holds the next p.grasps journaled grasps (per-grasp scale)
        held = weights[first : first + p.grasps]
        sums_ok &= len(held) == p.grasps and math.isclose(
            math.fsum(held), p.weight_g, rel_tol=1e-9, abs_tol=1e-9
        )
        if first >= cfg.shots:
            late.append(p)
        first += p.grasps
    in_tol = sum(abs(w - cfg.target_g) <= cfg.tolerance_g for w in weights)
    return {
        'environment': {'factory': factory, 'material': material, 'seed': seed},
        'namespace': namespace,
        'grasps': len(weights),
        'in_tolerance_rate': in_tol / len(weights) if weights else None,
        'packs_open_grasps': len(weights) - first,
        'decided_at_deepest': sum(d >= sim.depth_max_mm - DEEPEST_MM for d in decided),
        'node': node_fig,
        'journal': journal_fig,
        'after_shots': _figures(_judge(late, cfg.target_g, tol.t1_g)),
        'timeouts': sum(p.reason == 'timeout' for p in packs),
        'cross_check': {
            'node_equals_journal': _node_equals_journal(status, packs, tol),
            'packs_equal_grasp_sums': bool(sums_ok),
            'journal_grasps_equal_node': len(weights) == node_fig['labelled_grasps_total'],
        },
        'cell_wall_s': cell_s,
        'wall_s': time.monotonic() - t0,
        'load_average_end': load_average(),
        '_packs': packs,
    }


def _pooled(runs: list[dict[str, Any]], cfg: NodePacksConfig, after_shots: bool) -> dict[str, Any]:
    t1 = tolerable_negative_error(cfg.target_g).t1_g
    packs: list[PackDone] = []
    for r in runs:
        ps = r['_packs']
        if after_shots:
            first, kept = 0, []
            for p in ps:
                if first >= cfg.shots:
                    kept.append(p)
                first += p.grasps
            ps = kept
        packs += ps
    return _figures(_judge(packs, cfg.target_g, t1))


def run_node_packs(cfg: NodePacksConfig, log: Callable[[str], None] = print) -> dict[str, Any]:
    """The report (module docstring)."""
    machine = machine_facts()
    tol = tolerable_negative_error(cfg.target_g)
    report: dict[str, Any] = {
        'kind': 'node_packs',
        'machine': machine,
        'model': _shown(cfg.model),
        'config': {
            'environments': cfg.environments,
            'grasps': cfg.grasps,
            'seed': cfg.seed,
            'shots': cfg.shots,
            'target_g': cfg.target_g,
            'tolerance_g': cfg.tolerance_g,
            't1_g': tol.t1_g,
            't2_g': tol.t2_g,
            'period_s': cfg.period_s,
        },
        'environments': [{'factory': f, 'material': m, 'seed': s} for f, m, s in cfg.envs()],
        'variants': {},
    }
    start = time.monotonic()
    child_env = process.child_env()  # isolates this process first, before rclpy starts
    with (
        tempfile.TemporaryDirectory(prefix='trendid_node_packs_') as tmp,
        background_spinner() as spin,
    ):
        listen = _start_listener(spin)
        for i, variant in enumerate(cfg.variants):
            t0 = time.monotonic()
            runs = []
            for k, env in enumerate(cfg.envs()):
                f, m, seed = env
                log(f'{variant}: environment {k + 1}/{cfg.environments} {f} {m} seed {seed}')
                r = _run_one(
                    cfg, variant, env, f'/node_packs_{i}_{k}', Path(tmp), listen, child_env
                )
                n = r['node']
                log(
                    f'  {n["packs"]} packs, mean {n["mean_g"]:.3f} g, below Qn - T1 '
                    f'{n["below_t1"]}, rejects {n["rejects"]}, give-away '
                    f'{n["giveaway_pct"]:.2f} %, {n["grasps_per_pack"]:.3f} grasps a pack: '
                    f'{n["verdict"]} ({r["wall_s"]:.1f} s)'
                )
                runs.append(r)
            report['variants'][variant] = {
                'params': dict(VARIANTS[variant]),
                'lots_comply': sum(r['node']['verdict'] == 'complies' for r in runs),
                'lots': len(runs),
                'pooled': _pooled(runs, cfg, False),
                'pooled_after_shots': _pooled(runs, cfg, True),
                'in_tolerance_rate': sum(r['in_tolerance_rate'] * r['grasps'] for r in runs)
                / max(sum(r['grasps'] for r in runs), 1),
                'decided_at_deepest': sum(r['decided_at_deepest'] for r in runs),
                'cross_check_ok': all(all(r['cross_check'].values()) for r in runs),
                'model_fingerprints': sorted({r['node']['model_fingerprint'] for r in runs}),
                'wall_s': time.monotonic() - t0,
                'runs': [{k: v for k, v in r.items() if k != '_packs'} for r in runs],
            }
    machine['load_average_end'] = load_average()
    machine['seconds'] = time.monotonic() - start
    return report


def _shown(path: Path) -> str:
    """``path`` relative to the source checkout when inside it (the report's model)."""
    try:
        return str(path.resolve().relative_to(DEFAULT_MODEL.parents[1]))
    except ValueError:
        return str(path)


def _start_listener(spin: BackgroundSpinner) -> _Listener:
    node = Node('node_packs_bench', context=spin.context)
    spin.add(node)
    listen = _Listener(node)
    spin.start()
    return listen


def table(report: dict[str, Any]) -> str:
    """One line per variant and environment, then the pooled line."""
    c = report['config']
    lines = [
        f'Qn {c["target_g"]:g} g, T1 {c["t1_g"]:g} g, T2 {c["t2_g"]:g} g; {c["environments"]} '
        f'environments x {c["grasps"]} grasps; model {report["model"]}',
        f'{"variant":26s}{"env":>4s}{"packs":>6s}{"mean g":>8s}{"<T1 %":>7s}{"<T2":>5s}'
        f'{"give-away %":>12s}{"grasps/pack":>12s}  verdict',
    ]
    for name, v in report['variants'].items():
        rows = [(str(k + 1), r['node']) for k, r in enumerate(v['runs'])]
        rows.append(('all', v['pooled']))
        for label, n in rows:
            lines.append(
                f'{name:26s}{label:>4s}{n["packs"]:6d}{n["mean_g"]:8.3f}'
                f'{100 * n["below_t1_fraction"]:7.1f}{n["rejects"]:5d}{n["giveaway_pct"]:12.2f}'
                f'{n["grasps_per_pack"]:12.3f}  {n["verdict"]}'
            )
    m = report['machine']
    lines.append(
        f'machine: {m["cpu_model"]}, {m["cores"]:g} cores, load {m["load_average_start"]:.2f} -> '
        f'{m["load_average_end"]:.2f}, {m["seconds"]:.0f} s'
    )
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the measurement; write ``--out`` (JSON) and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--model', type=Path, default=DEFAULT_MODEL, help='the node checkpoint')
    parser.add_argument('--out', type=Path, required=True, help='write the report as JSON')
    parser.add_argument('--variants', nargs='+', choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument('--environments', type=int, default=len(ENVIRONMENTS))
    parser.add_argument('--grasps', type=int, default=NodePacksConfig.grasps)
    args = parser.parse_args(argv)
    if not args.model.is_file():
        parser.error(f'--model {args.model}: no such file')
    try:
        cfg = NodePacksConfig(
            model=args.model,
            variants=tuple(args.variants),
            environments=args.environments,
            grasps=args.grasps,
        )
        report = run_node_packs(cfg, lambda s: print(s, file=sys.stderr, flush=True))
    except BenchError as e:
        print(f'error: {e}', file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + '\n')
    print(table(report))
    print(f'report: {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
