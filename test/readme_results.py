"""The result tables of docs/RESULTS.md and the README's summary, rendered from docs/results/.

A table in docs/RESULTS.md or docs/BENCHMARKS.md is preceded by ``<!-- table: FILE KIND -->``;
`render` gives the text the table must have for that report. The README's summary table follows
``<!-- summary -->``; `summary` renders it from every report at once. `test_readme_results`
holds both equal to what these give. After a new run, ``python test/readme_results.py
FILE:KIND ...`` prints those tables, ``python test/readme_results.py summary`` the summary.
"""

from __future__ import annotations

import itertools
import json
import re
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'docs' / 'results'
MARK = re.compile(r'<!-- table: (\S+) (\w+) -->\n((?:\|.*\n)+)')
SUMMARY_MARK = re.compile(r'<!-- summary -->\n((?:\|.*\n)+)')

WHAT = {
    'trend': "ours, the paper's form (the node runs it): LM tracker, trained state space",
    'trend_tuned': 'ours: tracker process noise scaled, scale picked on training sessions',
    'trend_ekf': 'ours: the same state space filtered by an iterated EKF (gain fixed at 1)',
    'trend_ekf_gain': 'ours: Trend + log-gain state in one state space, iterated EKF',
    'trend_gain': 'ours: LM tracker times a separate gain filter',
    'static_trend': 'ablation: one constant z from the shots',
    'no_trend': 'competitor: base model, no Trend input, never adapts',
    'finetune': 'competitor: fine-tune G grasp to grasp (lr, steps, wd picked), sigma floor',
    'autotune': 'competitor: no_trend x online gain (scalar Kalman filter)',
    'trend_autotune': 'competitor: Trend model at the population z x the same gain',
    'rls_affine': 'competitor: no_trend + forgetting RLS on (1, mu)',
    'context_only': 'competitor: static z on a sliding window, no state-space prior',
    'fixed_depth': 'competitor: the best fixed depth on the training sessions',
    'volume_density': "competitor, the plant's: rho x V(a), rho by a Kalman filter on the scale",
    'volume_density_sat': 'competitor: rho x C (1 - exp(-V(a) / C)), one capacity C fitted',
    'hindsight_trend': 'floor: Trend fitted on the whole unseen session',
    'physics_oracle': 'floor: true latent state and noise',
}
"""One line per method, for the result tables."""
TUNED_KEYS = {
    'trend_tuned': ('noise_scale',),
    'trend_ekf': ('noise_scale',),
    'trend_ekf_gain': ('noise_scale', 'q_l', 'p0_l'),
    'trend_gain': ('q_v', 'q_g', 'p0'),
    'finetune': ('lr', 'update_steps', 'weight_decay'),
    'autotune': ('q_v', 'q_g', 'p0'),
    'trend_autotune': ('q_v', 'q_g', 'p0'),
    'rls_affine': ('forgetting', 'p0_offset_g'),
    'context_only': ('window',),
}
"""The picked hyperparameters RESULTS.md shows per method (the report has them all)."""
BY_DEPTH = (
    'trend',
    'trend_ekf_gain',
    'context_only',
    'trend_autotune',
    'autotune',
    'rls_affine',
    'no_trend',
)
"""The methods RESULTS.md's MAE-by-depth table shows."""
TARGETS_OF = ('trend_vs_', 'trend_ekf_gain_vs_')
"""The methods whose competitor targets RESULTS.md lists (the report has every variant's)."""


def _pm(d: dict[str, float], key: str) -> str:
    if d[key] is None:  # a row the world cannot score (no oracle) or a policy not run
        return '-'
    return f'{d[key]:.3f} +- {d[key + "_std"]:.3f}'


def _num(d: dict[str, float], key: str) -> str:
    return '-' if d[key] is None else f'{d[key]:.3f}'


def _seed_pm(d: dict[str, Any], key: str) -> str:
    return f'{d[key]:.3f} +- {d[key + "_seed_std"]:.3f}'


def _met(report: dict[str, Any], name: str) -> str:
    c = next(c for c in report['checks'] if c['name'] == name)
    unit = {'': '', 'x': 'x'}.get(c['unit'], f' {c["unit"]}')
    return f'{c["op"]} {c["goal"]:g}{unit}: ' + ('met' if c['passed'] else '**missed**')


def _speed(r: dict[str, Any]) -> list[str]:
    """The speed table of a bench report: each figure beside its same-run baseline."""
    d, u, t, p, n = r['decision'], r['update'], r['train'], r['replay'], r['node']
    size = f'{d["image_width"]:.0f}x{d["image_height"]:.0f}'
    large = f'{d["large_image_width"]:.0f}x{d["large_image_height"]:.0f}'
    rows = [
        '| figure | measured | baseline, same run | ratio | target |',
        '| --- | --- | --- | --- | --- |',
        f'| decision, {size} image in -> depth out, K = {d["candidates"]:.0f} '
        f'| p50 {d["p50_ms"]:.2f} ms, p99 {d["p99_ms"]:.2f} ms '
        f'| plain batched pass (F once, one G pass) p99 {d["batched_p99_ms"]:.2f} ms '
        f'| {d["batched_ratio_p99"]:.2f}x (CPU time {d["batched_cpu_ratio_p99"]:.2f}x) '
        f'| {_met(r, "decision p99 / batched p99")}; {_met(r, "decision p99")} |',
        f'| decision, {large} frame, conversion included '
        f'| p50 {d["large_p50_ms"]:.2f} ms, p99 {d["large_p99_ms"]:.2f} ms '
        f'| the {size} decision p99 {d["p99_ms"]:.2f} ms (batched pass at {large}: '
        f'{d["batched_large_p99_ms"]:.2f} ms) '
        f'| {d["large_ratio_p99"]:.2f}x (CPU time {d["large_cpu_ratio_p99"]:.2f}x) '
        f'| {_met(r, "decision 640x480 p99 / 64x64 p99")} |',
        f'| decision against one model pass per candidate | | naive p99 '
        f'{d["naive_p99_ms"]:.1f} ms | {d["naive_p99_ms"] / d["p99_ms"]:.1f}x faster '
        f'| {_met(r, "decision naive p99 / p99")} |',
        f'| online Trend update, {u["grasps_per_session"]:.0f}-grasp sessions '
        f'| p50 {u["p50_ms"]:.2f} ms, p99 {u["p99_ms"]:.2f} ms '
        f'| gain filter update (`autotune`) p99 {u["gain_p99_ms"]:.3f} ms '
        f'| Trend {u["gain_ratio_p99"]:.0f}x slower | {_met(r, "update p99")} |',
        f'| | | warm-started fine-tune (`finetune`, {u["warm_finetune_steps"]:.0f} Adam steps '
        f'a grasp) p99 {u["warm_finetune_p99_ms"]:.2f} ms '
        f'| Trend {u["warm_finetune_ratio_p99"]:.2f}x faster | reported |',
        f'| | | fine-tuning G from scratch to the same in-sample error p99 '
        f'{u["finetune_p99_ms"]:.0f} ms | Trend {u["speedup_p99"]:.1f}x faster '
        f'| {_met(r, "update fine-tune p99 / p99")} |',
        f'| training, {t["samples"]:.0f} grasps, {t["stage1_epochs"]:.0f} + '
        f'{t["epochs"]:.0f} epochs | {t["seconds"]:.1f} s | | | {_met(r, "train seconds")} |',
        f'| bag replay through the live node over DDS | {p["realtime_factor"]:.0f}x real time, '
        f'{p["labelled_grasps_seen"]:.0f} of {p["labelled_grasps_sent"]:.0f} grasps seen '
        f'| | | {_met(r, "replay real-time factor")} |',
        f'| node resident memory | {n["rss_mb"]:.0f} MB | | | {_met(r, "node RSS")} |',
    ]
    m = r['machine']
    rows.append(
        f'| machine | {m["cpu_model"]}, {m["usable_cores"]:.0f} cores, torch '
        f'{m["torch_version"]}, {d["threads"]:.0f} thread | load average '
        f'{m["load_average_start"]:.2f} -> {m["load_average_end"]:.2f} | run '
        f'{m["bench_seconds"]:.0f} s | |'
    )
    if 'models' in r:
        ms = r['models']
        timed = ms['decision_update']
        timed = 'the trained one' if timed == 'trained' else f'`{timed}`'
        rows.append(
            f'| models | decision and update: {timed} (inputs {ms["decision_update_inputs"]}; '
            f'{size} at {d["mm_per_px"]:g} mm/px, {large} at {d["large_mm_per_px"]:.4g} mm/px) '
            f'| training, replay: trained by the bench (inputs {ms["trained_inputs"]}) | | |'
        )
    return rows


def render(report: dict[str, Any], kind: str) -> str:
    """The RESULTS.md table of one kind for one report."""
    if kind == 'methods':
        rows = ['| method | what | MAE g | NLL | coverage90 |', '| --- | --- | --- | --- | --- |']
        for name, m in report['methods'].items():
            cells = [_pm(m, 'mae_g'), _pm(m, 'nll'), _pm(m, 'coverage90')]
            rows.append(f'| `{name}` | {WHAT[name]} | ' + ' | '.join(cells) + ' |')
    elif kind == 'closed_loop':
        rows = [
            '| policy | success rate | abs(w - target) g | cv | give-away g | under-fill |',
            '| --- | --- | --- | --- | --- | --- |',
        ]
        for name, c in report['closed_loop'].items():
            cells = [_pm(c, 'success_rate')]
            cells += [
                _num(c, k) for k in ('mae_to_target_g', 'cv', 'giveaway_g', 'underfill_rate')
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind == 'average_quantity':
        rows = [
            '| mode | method | lots comply | give-away % (lots min..max) | below T1 | rejects '
            '| grasps/pack | P(w < q_0.025) |',
            '| --- | --- | --- | --- | --- | --- | --- | --- |',
        ]
        for mode in ('no_topup', 'topup'):
            for name, a in report['average_quantity'][mode].items():
                if a is None:
                    rows.append(f'| {mode} | `{name}` |' + ' n/a |' * 6)
                    continue
                cells = [
                    f'{a["lots_comply"]}/{a["lots"]}',
                    f'{a["giveaway_pct"]:.2f} ({a["giveaway_pct_min"]:.1f}..'
                    f'{a["giveaway_pct_max"]:.1f})',
                    f'{a["below_t1_fraction"]:.3f}',
                    f'{a["rejects"]}',
                    f'{a["grasps_per_pack"]:.3f}',
                    f'{a["lower_tail_coverage"]:.3f}',
                ]
                rows.append(f'| {mode} | `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind == 'targets':
        rows = ['| target | measured | goal | met |', '| --- | --- | --- | --- |']
        for name, t in report['targets'].items():
            if '_vs_competitors.' in name and not name.startswith(TARGETS_OF):
                continue
            goal = ', '.join(f'{k} {v}' for k, v in t.items() if k not in ('value', 'met'))
            met = 'met' if t['met'] else '**missed**'
            rows.append(f'| `{name}` | {t["value"]:.3f} | {goal} | {met} |')
    elif kind == 'curve':
        rows = [
            '| M | `trend` prequential MAE g | `trend` frozen after M shots, MAE g (grasps >= '
            f'{report["few_shot"]["scored_from_grasp"]}) |',
            '| --- | --- | --- |',
        ]
        for m in sorted((k for k in report['sweep']), key=int):
            pre, few = report['sweep'][m]['trend'], report['few_shot'][m]['trend']
            rows.append(f'| {m} | {_pm(pre, "mae_g")} | {_pm(few, "mae_g")} |')
    elif kind == 'latent_r2':
        r2 = report['latent_r2']
        rows = [
            '| latent factor | R^2 training trajectories | R^2 unseen, training map | '
            'R^2 unseen, refitted |',
            '| --- | --- | --- | --- |',
        ]
        for name in r2['train']:
            cells = [f'{r2[k][name]:.2f}' for k in ('train', 'unseen', 'unseen_refit')]
            rows.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    elif kind == 'inputs':
        rows = [
            '| model inputs | splits | online MAE g | online NLL | coverage90 | hindsight MAE g '
            '| train s |',
            '| --- | --- | --- | --- | --- | --- | --- |',
        ]
        for name, a in report['inputs'].items():
            cells = [_pm(a, 'mae_g'), _pm(a, 'nll'), _pm(a, 'coverage90')]
            cells += [_pm(a, 'hindsight_mae_g'), f'{a["train_s"]:.1f}']
            rows.append(f'| `{name}` | {a["splits"]} | ' + ' | '.join(cells) + ' |')
    elif kind == 'generalisation':
        rows = [
            '| section | row | `trend` MAE g | `trend_cnn` MAE g | `volume_density_sat` MAE g |',
            '| --- | --- | --- | --- | --- |',
        ]

        def cell(r: dict[str, Any], m: str) -> str:
            return f'{r[m]["mae_g"]:.3f}' if m in r else '-'

        def add(section: str, entries: dict[str, Any]) -> None:
            for name, r in entries.items():
                methods = ('trend', 'trend_cnn', 'volume_density_sat')
                scores = (
                    ' | '.join(cell(r, m) for m in methods)
                    if 'trend' in r
                    else ('refused: ' + r['refused'].split(': ', 1)[-1] + ' | |')
                )
                rows.append(f'| {section} | {name} | {scores} |')

        add('physics variant', report['physics_variants'])
        for kind_ in ('factory', 'condition'):
            h = report['held_out'][kind_]
            add(f'leave one {kind_} out', {**h['folds'], 'pooled': h['pooled']})
            add(f'leave one {kind_} out', {'in_distribution': h['in_distribution']})
        cal = report['calibration']
        add('calibration', {'true': cal['reference'], **cal['perturbed']})
        add('training sessions', report['data_scaling']['rows'])
        for name, t in report['targets'].items():
            met = 'met' if t['met'] else '**missed**'
            value = f'{t["value"]:.3f} (at most {t["at_most"]})'
            rows.append(f'| target | `{name}` | {value} | {met} | |')
    elif kind == 'ablation':
        rows = [
            '| ablation | splits | MAE g | NLL | coverage90 |',
            '| --- | --- | --- | --- | --- |',
        ]
        for name, a in report['ablation'].items():
            cells = [f'{a["mae_g"]:.4g}', f'{a["nll"]:.3f}', f'{a["coverage90"]:.3f}']
            rows.append(f'| `{name}` | {a["splits"]} | ' + ' | '.join(cells) + ' |')
        f = report['forgetting']
        change, spread = f['finetune_train_mae_change_g'], f['finetune_train_mae_change_g_std']
        ft = f'{change:+.3f} +- {spread:.3f}'
        rows.append(
            f'| forgetting: training MAE change after adaptation | {report["splits"]} | '
            f'trend {f["trend_max_abs_change_g"]:.3g} g (max), finetune {ft} g | | |'
        )
    elif kind == 'by_depth':
        bd = report['by_depth']
        edges = bd['edges_mm']
        bins = [f'{a:.0f}-{b:.0f} mm' for a, b in itertools.pairwise(edges)]
        rows = [
            '| method | ' + ' | '.join(f'MAE g, depth {b}' for b in bins) + ' |',
            '| --- |' + ' --- |' * len(bins),
        ]
        for name in BY_DEPTH:
            cells = ['-' if v is None else f'{v:.3f}' for v in bd[name]]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind == 'tuning':
        splits = sorted(report['tuning'], key=int)
        rows = [
            '| method | ' + ' | '.join(f'split {k}' for k in splits) + ' |',
            '| --- |' + ' --- |' * len(splits),
        ]
        for name, keys in TUNED_KEYS.items():
            cells = [
                ' '.join(f'{k}={report["tuning"][i][name][k]:g}' for k in keys) for i in splits
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind in LOT_KINDS:
        rows = _render_lots(report, kind)
    elif kind == 'fleet':
        rows = _render_fleet(report)
    elif kind == 'speed':
        rows = _speed(report)
    elif kind == 'fleet_host':
        rows = _fleet_host(report)
    elif kind in ('node_packs', 'node_packs_lots'):
        rows = _node_packs(report, kind)
    elif kind == 'seeds':
        sd = report['seeds']
        rows = [
            f'| method | MAE g (mean over {sd["train_seeds"]} seeds) | std over seeds | '
            'std over splits | NLL | std over seeds | std over splits | NLL per seed |',
            '| --- | --- | --- | --- | --- | --- | --- | --- |',
        ]
        for name, m in sd['methods'].items():
            per = ', '.join(f'{v:.3f}' for v in m['nll_seeds'])
            cells = [
                f'{m["mae_g"]:.3f}',
                f'{m["mae_g_seed_std"]:.3f}',
                f'{m["mae_g_split_std"]:.3f}',
                f'{m["nll"]:.3f}',
                f'{m["nll_seed_std"]:.3f}',
                f'{m["nll_split_std"]:.3f}',
                per,
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind == 'shape':
        sh = report['shape']
        edges = sh['by_depth']['edges_mm']
        bins = [f'{a:.0f}-{b:.0f} mm' for a, b in itertools.pairwise(edges)]
        rows = [
            '| method | new gripper: MAE g | NLL | coverage90 | known grippers: MAE g | NLL | '
            + ' | '.join(f'new gripper MAE g, depth {b}' for b in bins)
            + ' |',
            '| --- |' + ' --- |' * (5 + len(bins)),
        ]
        for name, m in sh['f4'].items():
            k = sh['known'][name]
            cells = [
                _seed_pm(m, 'mae_g'),
                _seed_pm(m, 'nll'),
                f'{m["coverage90"]:.3f}',
                _seed_pm(k, 'mae_g'),
                _seed_pm(k, 'nll'),
                *(f'{v:.3f}' for v in sh['by_depth']['f4'][name]),
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    elif kind == 'shape_draws':
        draws = report['shape']['draws']
        names = ('trend', 'context_only', 'trend_autotune', 'autotune')
        rows = [
            '| draw (simulator seed) | new-gripper sessions | '
            + ' | '.join(f'`{n}` MAE g | NLL' for n in names)
            + ' |',
            '| --- | --- |' + ' --- | --- |' * len(names),
        ]
        for seed, d in draws.items():
            cells = [f'{d["f4"][n]["mae_g"]:.3f} | {d["f4"][n]["nll"]:.3f}' for n in names]
            rows.append(f'| {seed} | {d["f4_sessions"]} | ' + ' | '.join(cells) + ' |')
        mean = [
            ' | '.join(
                f'{sum(d["f4"][n][k] for d in draws.values()) / len(draws):.3f}'
                for k in ('mae_g', 'nll')
            )
            for n in names
        ]
        rows.append(f'| mean of the {len(draws)} draws | | ' + ' | '.join(mean) + ' |')
    else:
        raise ValueError(f'unknown result table kind {kind}')
    return '\n'.join(rows) + '\n'


LOT_WHAT = {
    'announced': '~/reset_trend called at the change (population prior)',
    'no_reset': "nobody resets (today's node)",
    'detect': 'the detector, new lot from the population prior',
    'detect_library': 'the detector, new lot from the library mixture',
    'announced_library': 'reset at the change, new lot from the library mixture',
}
"""One line per lot-change row, for RESULTS.md."""
LOT_KINDS = ('lot_change', 'lot_sensitivity', 'recurrence', 'lot_targets')
"""Table kinds rendered from docs/results/lots.json."""


def _render_lots(report: dict[str, Any], kind: str) -> list[str]:
    """The tables of `trendid evaluate-lots`."""
    if kind == 'lot_change':
        fa = report['false_alarms']
        rows = [
            '| row | what | MAE after first 5 g | x announced | MAE first 5 g | detected '
            '| within 3 grasps | costly changes within 3 | false alarms / 1000 drift grasps |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- |',
        ]
        for name, r in report['lot_change'].items():
            alarms = f'{fa[name]["per_1000"]:.2f}' if name in fa else '-'
            det = f'{r["detected"]}/{r["pairs"]}' if name.startswith('detect') else '-'
            w3 = f'{r["within_3"]}/{r["pairs"]}' if name.startswith('detect') else '-'
            hard = f'{r["costly_within_3"]}/{r["costly_pairs"]}' if 'costly_pairs' in r else '-'
            rows.append(
                f'| `{name}` | {LOT_WHAT[name]} | {r["mae_after_g"]:.3f} | '
                f'{r["mae_ratio_to_announced"]:.3f} | {r["mae_first_g"]:.3f} | {det} | {w3} | '
                f'{hard} | {alarms} |'
            )
    elif kind == 'lot_sensitivity':
        rows = [
            '| threshold (nats) | false alarms / 1000 | detected within 3 | MAE after first 5 g |',
            '| --- | --- | --- | --- |',
        ]
        for e in report['sensitivity']:
            rows.append(
                f'| {e["threshold"]:g} | {e["false_alarms_per_1000"]:.2f} | '
                f'{e["within_3"]}/{e["pairs"]} | {e["mae_after_g"]:.3f} |'
            )
    elif kind == 'recurrence':
        rows = [
            '| lots | start | success 1-5 | success 6+ | ratio | MAE 1-5 g | MAE 6+ g | ratio '
            '| MAE 2-5 g | ratio | from a library lot |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |',
        ]
        for kind_, pols in report['recurrence'].items():
            for p, v in pols.items():
                rows.append(
                    f'| {kind_} ({v["envs"]}) | `{p}` | {v["success_first"]:.3f} | '
                    f'{v["success_after"]:.3f} | {v["success_ratio"]:.3f} | '
                    f'{v["mae_first_g"]:.3f} | {v["mae_after_g"]:.3f} | {v["mae_ratio"]:.3f} | '
                    f'{v["mae_first_from_2_g"]:.3f} | {v["mae_ratio_from_2"]:.3f} | '
                    f'{v["library_picked"]}/{v["envs"]} |'
                )
    else:
        rows = ['| target | measured | goal | met |', '| --- | --- | --- | --- |']
        for name, t in report['targets'].items():
            goal = ', '.join(f'{k} {v}' for k, v in t.items() if k not in ('value', 'met'))
            met = 'met' if t['met'] else '**missed**'
            rows.append(f'| `{name}` | {t["value"]:.3f} | {goal} | {met} |')
    return rows


FLEET_WHAT = {
    'fleet': 'heard the fleet, lot announced with its batch code (`lot/start`)',
    'fleet_no_batch': 'heard the fleet, lot not announced (`~/reset_trend`)',
    'alone': 'heard nothing (training library), batch code announced',
    'population': 'no library (population prior)',
}
"""One line per receiving-cell policy of `trendid evaluate-fleet`."""


def _render_fleet(report: dict[str, Any]) -> list[str]:
    """The table of `trendid evaluate-fleet`: per kind of lot and receiver."""
    n = report['config']['first']
    rows = [
        f'| lots | receiving cell | success 1-{n} | MAE 1-{n} g | MAE grasp 1 g | success '
        f"{n + 1}+ | MAE {n + 1}+ g | started from a sender's lot |",
        '| --- | --- | --- | --- | --- | --- | --- | --- |',
    ]
    for kind, pols in report['rows'].items():
        for p, v in pols.items():
            first = report['per_grasp'][kind][p]['mae_g'][0]
            rows.append(
                f'| {kind} ({v["lots"]:.0f}) | `{p}`: {FLEET_WHAT[p]} | '
                f'{v["success_first"]:.3f} | {v["mae_first_g"]:.3f} | {first:.3f} | '
                f'{v["success_after"]:.3f} | {v["mae_after_g"]:.3f} | '
                f'{v["fleet_picked"]:.0f}/{v["lots"]:.0f} |'
            )
    return rows


def _fleet_host(r: dict[str, Any]) -> list[str]:
    """One ``fleet_host`` serving 1, then N cells: memory and a cell's decision latency."""
    f = r['fleet']
    one, many = f['one'], f['many']
    return [
        f'| figure | 1 cell | {many["cells"]:.0f} cells | ratio | target |',
        '| --- | --- | --- | --- | --- |',
        f'| host resident memory (one copy of the model) | {one["rss_mb"]:.0f} MB '
        f'| {many["rss_mb"]:.0f} MB | {f["rss_ratio"]:.2f}x '
        f'| {_met(r, "fleet RSS N cells / 1 cell")} |',
        f'| cell1 decision p99, image out -> depth back | {one["p99_ms"]:.1f} ms '
        f'| {many["p99_ms"]:.1f} ms | {f["p99_ratio"]:.2f}x '
        f'| {_met(r, "fleet cell p99 among N / alone")} |',
        f'| cell1 decision p99 in its own callback (`/diagnostics`) | {one["node_p99_ms"]:.1f} ms '
        f'| {many["node_p99_ms"]:.1f} ms | {f["node_p99_ratio"]:.2f}x | |',
        f'| host CPU, cores busy | {one["host_cores"]:.2f} | {many["host_cores"]:.2f} | | |',
    ]


DOC = 'docs/RESULTS.md'
"""Where the README's summary links to: the full tables and what they show."""
SHAPE_GOAL = 0.9
"""The shape-shift test is held to the competitors' MAE target: at most 0.9x the best."""


def _span(values: list[float], fmt: str) -> str:
    return f'{min(values):{fmt}}..{max(values):{fmt}}'


def _node_packs(report: dict[str, Any], kind: str) -> list[str]:
    """node_packs.json: per variant (pooled, the lots' spans), or per variant and lot."""
    if kind == 'node_packs':
        rows = [
            '| variant | lots comply | packs | mean g (lots) | below Qn - T1 (lots) '
            '| below Qn - T2 | give-away (lots, %) | grasps/pack | from grasp '
            f'{report["config"]["shots"] + 1}: below T1, below T2, mean g '
            '| within +-tolerance | wall s |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |',
        ]
        for name, v in report['variants'].items():
            p, a, lots = v['pooled'], v['pooled_after_shots'], [r['node'] for r in v['runs']]
            cells = [
                f'{v["lots_comply"]}/{v["lots"]}',
                f'{p["packs"]}',
                f'{p["mean_g"]:.3f} ({_span([n["mean_g"] for n in lots], ".2f")})',
                f'{100 * p["below_t1_fraction"]:.1f} % '
                f'({_span([100 * n["below_t1_fraction"] for n in lots], ".1f")})',
                f'{p["rejects"]}',
                f'{p["giveaway_g"]:.3f} g, {p["giveaway_pct"]:.2f} % '
                f'({_span([n["giveaway_pct"] for n in lots], ".1f")})',
                f'{p["grasps_per_pack"]:.3f}',
                f'{100 * a["below_t1_fraction"]:.1f} %, {a["rejects"]}, {a["mean_g"]:.3f}',
                f'{100 * v["in_tolerance_rate"]:.1f} %',
                f'{v["wall_s"]:.0f}',
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
        return rows
    rows = [
        '| variant | environment | packs | mean g | below Qn - T1 | below Qn - T2 | give-away % '
        "| grasps/pack | decided at the deepest | verdict (the node's `lot_compliance`) |",
        '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |',
    ]
    for name, v in report['variants'].items():
        for r in v['runs']:
            e, n = r['environment'], r['node']
            cells = [
                f'{e["factory"]} {e["material"]} seed {e["seed"]}',
                f'{n["packs"]}',
                f'{n["mean_g"]:.3f}',
                f'{n["below_t1"]} ({100 * n["below_t1_fraction"]:.1f} %)',
                f'{n["rejects"]}',
                f'{n["giveaway_pct"]:.2f}',
                f'{n["grasps_per_pack"]:.3f}',
                f'{r["decided_at_deepest"]}',
                n['verdict'],
            ]
            rows.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    return rows


def _goal(t: dict[str, Any]) -> str:
    """The goal of a report's target entry, as ``<= 0.6`` or ``in [0.85, 0.95]``."""
    for key, op in (
        ('at_most', '<='),
        ('at_least', '>='),
        ('below', '<'),
        ('<=', '<='),
        ('>=', '>='),
    ):
        if key in t:
            return f'{op} {t[key]:g}'
    lo, hi = t['within']
    return f'in [{lo:g}, {hi:g}]'


def _status(met: list[bool]) -> str:
    return (
        ' / '.join('met' if m else '**missed**' for m in met)
        if len(set(met)) > 1
        else ('met' if met[0] else '**missed**')
    )


def _targets(reports: list[dict[str, Any]], name: str, fmt: str = '{:.3f}') -> str:
    """One target over the reports (seed 0 / seed 1): its values, goal and whether met."""
    ts = [r['targets'][name] for r in reports]
    values = ' / '.join(fmt.format(t['value']) for t in ts)
    return f'{values} ({_goal(ts[0])}: {_status([t["met"] for t in ts])})'


def _goal_met(reports: list[dict[str, Any]], name: str) -> str:
    """One target over the reports, without its values: ``<= 1.1: met``."""
    ts = [r['targets'][name] for r in reports]
    return f'{_goal(ts[0])}: {_status([t["met"] for t in ts])}'


def _best_competitor(report: dict[str, Any]) -> str:
    """The competitor with the lowest MAE (the `mae_over_best` target's best)."""
    names = [n for n in report['methods'] if WHAT[n].startswith('competitor:')]
    return min(names, key=lambda n: report['methods'][n]['mae_g'])


def summary() -> str:
    """The README's summary table: the headline figure of every report, with its target."""
    ev = [load('evaluate.json'), load('evaluate_seed1.json')]
    lots, fleet, spread = load('lots.json'), load('fleet_eval.json'), load('spread.json')
    bench, delivery = load('bench.json'), load('delivery.json')
    host = bench  # the same run's fleet rows

    def both(section: str, name: str, key: str) -> str:
        """One figure of both seeds' reports: ``0.719 / 0.766``."""
        return ' / '.join(f'{r[section][name][key]:.3f}' for r in ev)

    best = [_best_competitor(r) for r in ev]  # by MAE, per seed (they may differ)
    plant = 'volume_density_sat'  # the formula issue 28's targets name, on both seeds
    won = [r['targets']['trend_vs_competitors.success_minus_best']['best'] for r in ev]
    best_success = ' / '.join(
        f'`{w}` {r["closed_loop"][w]["success_rate"]:.3f}' for w, r in zip(won, ev, strict=True)
    )
    nll_gap = max(r['targets']['trend_vs_competitors.nll_minus_best']['value'] for r in ev)
    verdict = 'a tie, not a win' if nll_gap <= 0.02 else 'behind it, not a win'
    hindsight = ' / '.join(
        f'{r["methods"]["hindsight_trend"]["mae_g"] / r["methods"][plant]["mae_g"]:.2f}'
        for r in ev
    )
    best_mae = ' / '.join(
        f'`{n}` {r["methods"][n]["mae_g"]:.3f}' for n, r in zip(best, ev, strict=True)
    )
    plant_mae = '' if set(best) == {plant} else f'; `{plant}` {both("methods", plant, "mae_g")}'
    draws = spread['shape']['draws'].values()
    shape = {
        n: sum(d['f4'][n]['mae_g'] for d in draws) / len(draws)
        for n in ('trend', 'context_only', 'trend_autotune')
    }
    shape_ratio = shape['trend'] / min(shape['context_only'], shape['trend_autotune'])
    shape_met = 'met' if shape_ratio <= SHAPE_GOAL else '**missed**'
    lc, lt, fa = lots['lot_change'], lots['targets'], lots['false_alarms']
    novel, ft = fleet['rows']['novel'], fleet['targets']
    d = bench['decision']
    machines = {
        (r['machine']['cpu_model'], int(r['machine']['cores']))
        for r in (*ev, lots, fleet, spread, host)
    }
    assert len(machines) == 1, machines  # one machine for every report but the speed run's
    ((cpu, cores),) = machines
    bm = bench['machine']
    on = (
        ''
        if (bm['cpu_model'], int(bm['cores'])) == (cpu, cores)
        else f'; on the {bm["cores"]:.0f}-core `{bm["cpu_model"]}`'
    )
    rows = [
        '| result (details: docs/RESULTS.md) | measured | target |',
        '| --- | --- | --- |',
        f'| [Prediction]({DOC}#accuracy-against-the-competitors), 5 unseen-session splits, '
        f'simulator seed 0 / 1 | `trend` MAE {both("methods", "trend", "mae_g")} g, '
        f'coverage90 {both("methods", "trend", "coverage90")}; the no-Trend '
        f'model {both("methods", "no_trend", "mae_g")} g '
        f'| MAE / no-Trend {_targets(ev, "trend_mae_over_no_trend")}; coverage90 '
        f'{_goal_met(ev, "trend_coverage90")} |',
        f'| [Against the best competitor]({DOC}#targets-and-why-they-are-missed) '
        f'| best MAE {best_mae} g{plant_mae}; `hindsight_trend` '
        f'(fitted on the whole session) is {hindsight}x `{plant}`: the online z is the gap '
        f'| MAE / best {_targets(ev, "trend_vs_competitors.mae_over_best")}; NLL - best '
        f'{_targets(ev, "trend_vs_competitors.nll_minus_best", "{:+.3f}")}: {verdict} |',
        f'| [Closed loop]({DOC}#closed-loop), 6 +- 0.75 g '
        f'| success `trend` {both("closed_loop", "trend", "success_rate")}, '
        f'no-Trend {both("closed_loop", "no_trend", "success_rate")}, '
        f'the best competitor {best_success} '
        f'| over no-Trend {_targets(ev, "closed_loop_trend_minus_no_trend", "{:+.3f}")}; over '
        f'the best {_targets(ev, "trend_vs_competitors.success_minus_best", "{:+.3f}")} |',
        f'| [Shape shift]({DOC}#spread-over-training-seeds-and-a-shape-shift), a new gripper, '
        f'{len(draws)} draws | MAE `trend` {shape["trend"]:.3f} g, `context_only` '
        f'{shape["context_only"]:.3f}, `trend_autotune` {shape["trend_autotune"]:.3f} '
        f'| {shape_ratio:.3f}x the best (<= {SHAPE_GOAL:g}: {shape_met}): a small edge, '
        'not robust |',
        f'| [Lot changes]({DOC}#lot-changes-and-recurring-lots), {lc["detect"]["pairs"]} '
        f"unannounced | MAE after the new lot's first 5 grasps "
        f"{lc['detect']['mae_ratio_to_announced']:.3f}x an announced reset's (nobody resets: "
        f'{lc["no_reset"]["mae_ratio_to_announced"]:.3f}x); {lc["detect"]["within_3"]}/'
        f'{lc["detect"]["pairs"]} found within 3 grasps; {fa["detect"]["per_1000"]:.2f} false '
        'alarms / 1000 drift grasps '
        f'| {_goal_met([lots], "detect.mae_ratio_to_announced")}; within 3, all '
        f'({_goal_met([lots], "detect.detected_within_3_fraction")}): changes 1 to 3 sigma off '
        f'add up slowly; {_goal_met([lots], "detect.false_alarms_per_1000")} |',
        f'| [Recurring lots]({DOC}#lot-changes-and-recurring-lots), from the library '
        '| first 5 grasps against after: success ratio '
        f'{lt["library.recurring.success_ratio"]["value"]:.3f}, MAE ratio '
        f'{lt["library.recurring.mae_ratio"]["value"]:.3f} '
        f'| success {_goal_met([lots], "library.recurring.success_ratio")}; MAE '
        f'{_goal_met([lots], "library.recurring.mae_ratio")}: the first grasp has only the '
        'prior |',
        f'| [Fleet cold start]({DOC}#cold-start-on-lots-another-cell-closed), novel lots '
        f'| first 5 grasps, heard the fleet (batch announced) / alone: MAE '
        f'{novel["fleet"]["mae_first_g"]:.3f} / {novel["alone"]["mae_first_g"]:.3f} g, success '
        f'{novel["fleet"]["success_first"]:.3f} / {novel["alone"]["success_first"]:.3f} '
        f'| MAE {ft["mae_first_ratio"]:.3f}x (<= {ft["mae_first_ratio_target"]:g}: '
        f'{"met" if ft["mae_first_ratio_met"] else "**missed**"}); success '
        f'{ft["success_first_gain"]:+.3f} (>= {ft["success_first_gain_target"]:g}: '
        f'{"met" if ft["success_first_gain_met"] else "**missed**"}) |',
        f'| [Decision]({DOC}#speed), {d["image_width"]:.0f}x{d["image_height"]:.0f}, '
        f'K = {d["candidates"]:.0f} | p99 {d["p99_ms"]:.2f} ms; {d["batched_ratio_p99"]:.2f}x a '
        f'plain batched pass; a {d["large_image_width"]:.0f}x{d["large_image_height"]:.0f} '
        f'frame {d["large_ratio_p99"]:.2f}x; {d["naive_p99_ms"] / d["p99_ms"]:.1f}x faster than '
        f'a pass per candidate | {_met(bench, "decision p99")}; '
        f'{_met(bench, "decision p99 / batched p99")}; '
        f'{_met(bench, "decision 640x480 p99 / 64x64 p99")}; '
        f'{_met(bench, "decision naive p99 / p99")} (wall-clock tails under load{on}) |',
        f'| [Trend update, training, replay]({DOC}#speed) '
        f'| update p99 {bench["update"]["p99_ms"]:.2f} ms, {bench["update"]["speedup_p99"]:.1f}x '
        f'faster than fine-tuning G from scratch; training {bench["train"]["seconds"]:.1f} s; '
        f'replay {bench["replay"]["realtime_factor"]:.0f}x real time; node '
        f'{bench["node"]["rss_mb"]:.0f} MB | {_met(bench, "update p99")}; '
        f'{_met(bench, "update fine-tune p99 / p99")}; {_met(bench, "train seconds")}; '
        f'{_met(bench, "replay real-time factor")}; {_met(bench, "node RSS")}'
        f'{f" ({on[2:]})" if on else ""} |',
        f'| [A plant]({DOC}#a-plant-several-cells-in-one-process-shared-lots), '
        f'{host["fleet"]["cells"]:.0f} cells in one `fleet_host` | memory '
        f"{host['fleet']['rss_ratio']:.2f}x one cell's; cell1 decision p99 "
        f'{host["fleet"]["p99_ratio"]:.2f}x | {_met(host, "fleet RSS N cells / 1 cell")}; '
        f'{_met(host, "fleet cell p99 among N / alone")} |',
        f'| [640 x 480 images from a camera process]({DOC}#dds-on-this-machine), best effort, '
        f'10 Hz | {delivery["with_profile"]["received"]} of {delivery["with_profile"]["sent"]} '
        'with the camera on the shipped large-images profile, '
        f'{delivery["without_profile"]["received"]} of {delivery["without_profile"]["sent"]} '
        'with stock Fast DDS | >= 99 % with the profile on the camera side |',
        f'| [Machine]({DOC}#machine-and-reports) | {cores}-core `{cpu}`, no GPU, torch '
        f'{ev[0]["machine"]["torch_version"]} on {ev[0]["machine"]["torch_threads"]} thread, '
        'shared with other jobs | |',
    ]
    return '\n'.join(rows) + '\n'


def load(name: str) -> dict[str, Any]:
    """A committed report of docs/results."""
    out: dict[str, Any] = json.loads((RESULTS / name).read_text())
    return out


if __name__ == '__main__':
    for arg in sys.argv[1:]:
        if arg == 'summary':
            print('<!-- summary -->')
            print(summary())
            continue
        file, kind = arg.split(':')
        print(f'<!-- table: {file} {kind} -->')
        print(render(load(file), kind))
