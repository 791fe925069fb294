"""The bench report: INTERFACE.md's keys, the targets, and the printed table.

Targets (issue 6): decision p99 <= 3 ms and >= 20x faster than naive; update p99 <= 10 ms and
>= 50x faster than fine-tuning to the same error; training <= 60 s; replay >= 100x real time
with every labelled grasp seen; node resident memory <= 500 MB. Issue 11, against competent
baselines timed in the same run: decision p99 <= 1.3x the plain batched pass's, and a 640 x
480 frame's <= 1.5x a 64 x 64 one's (end to end, conversion included). The update's ratios to
the gain filter and to the warm-started fine-tune are reported (``update.gain_ratio_p99``,
``update.warm_finetune_ratio_p99``), not targets. Issue 14: N cells in one
fleet_host use <= 1.5x the memory of one, and one cell's decision p99 among them <= 2x its
p99 alone. Issue 29: ``trendid --help`` and every ``trendid COMMAND --help`` in <= 0.5 s.
Issue 27: a MuJoCo world grasp <= 1.5 s on one core, re-settle included, and the 20 x 45
data set in <= 20 min on 2 cores (estimated from the measured grasp).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Report = dict[str, Any]


@dataclass(frozen=True)
class Target:
    """One pass/miss check of the report."""

    name: str
    """What is checked (the table's first column)."""
    value: Callable[[Report], float]
    """The measured value from the report."""
    op: str
    """``<=``, ``>=`` or ``==``."""
    goal: Callable[[Report], float]
    """The value to meet."""
    unit: str
    """Unit shown after the numbers."""


_OPS: dict[str, Callable[[float, float], bool]] = {
    '<=': operator.le,
    '>=': operator.ge,
    '==': operator.eq,
}


def _key(section: str, key: str) -> Callable[[Report], float]:
    return lambda r: float(r[section][key])


def _t(name: str, key: str, op: str, goal: float, unit: str) -> Target:
    """A target of ``section.key`` (or of the ratio ``section.num/den``) against a constant."""
    section, keys = key.split('.')
    num, _, den = keys.partition('/')

    def value(r: Report) -> float:
        return float(r[section][num]) / (float(r[section][den]) if den else 1.0)

    return Target(name, value, op, lambda r: goal, unit)


TARGETS = (
    _t('decision p99', 'decision.p99_ms', '<=', 3.0, 'ms'),
    _t('decision p99 / batched p99', 'decision.batched_ratio_p99', '<=', 1.3, 'x'),
    _t('decision 640x480 p99 / 64x64 p99', 'decision.large_ratio_p99', '<=', 1.5, 'x'),
    _t('decision naive p99 / p99', 'decision.naive_p99_ms/p99_ms', '>=', 20.0, 'x'),
    _t('update p99', 'update.p99_ms', '<=', 10.0, 'ms'),
    _t('update fine-tune p99 / p99', 'update.finetune_p99_ms/p99_ms', '>=', 50.0, 'x'),
    _t('train seconds', 'train.seconds', '<=', 60.0, 's'),
    _t('replay real-time factor', 'replay.realtime_factor', '>=', 100.0, 'x'),
    Target(
        'replay labelled grasps seen',
        _key('replay', 'labelled_grasps_seen'),
        '==',
        _key('replay', 'labelled_grasps_sent'),
        '',
    ),
    _t('node RSS', 'node.rss_mb', '<=', 500.0, 'MB'),
    _t('fleet RSS N cells / 1 cell', 'fleet.rss_ratio', '<=', 1.5, 'x'),
    _t('fleet cell p99 among N / alone', 'fleet.p99_ratio', '<=', 2.0, 'x'),
    _t('trendid --help (slowest command)', 'cli.help_s', '<=', 0.5, 's'),
    _t('world grasp CPU (MuJoCo, re-settle incl.)', 'world.grasp_cpu_s', '<=', 1.5, 's'),
    _t('world 20 x 45 data set on 2 cores (est.)', 'world.dataset_min_2_cores', '<=', 20.0, 'min'),
)
"""The targets, in table order."""


def checks(report: Report) -> list[dict[str, Any]]:
    """Each target with its value, goal and whether it passed."""
    out = []
    for t in TARGETS:
        value, goal = t.value(report), t.goal(report)
        passed = math.isfinite(value) and _OPS[t.op](value, goal)
        out.append(dict(name=t.name, value=value, op=t.op, goal=goal, unit=t.unit, passed=passed))
    return out


def table(report: Report) -> str:
    """The figures beside their targets, one line each, the machine and the models."""
    rows = [('figure', 'value', 'target', 'result')]
    for c in report['checks']:
        unit = f' {c["unit"]}' if c['unit'] else ''
        rows.append(
            (
                c['name'],
                f'{c["value"]:.4g}{unit}',
                f'{c["op"]} {c["goal"]:.4g}{unit}',
                'pass' if c['passed'] else 'MISS',
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ['  '.join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    m = report['machine']
    lines.append(
        f'machine: {m["cpu_model"]}, {m["cores"]:g} cores ({m["usable_cores"]:g} usable), torch '
        f'{m["torch_version"]} ({m["threads"]:g} threads by default), load average '
        f'{m["load_average_start"]:.2f} -> {m["load_average_end"]:.2f}'
        + ('; QUICK run: not the figures to report' if report['quick'] else '')
    )
    models = report.get('models')
    if models is not None:
        lines.append(
            f'decision and update: model {models["decision_update"]} (inputs '
            f'{models["decision_update_inputs"]}); training, replay, fleet: the trained one '
            f'(inputs {models["trained_inputs"]})'
        )
    return '\n'.join(lines)
