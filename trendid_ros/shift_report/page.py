"""The shift report page: one self-contained HTML file (figures inline, nothing fetched).

The page's Content-Security-Policy allows only inline styles, inline scripts and ``data:``
images, so it never reaches the network. A small inline script marks the ``<body>`` with
``data-figures-loaded="K/N"`` once the page has loaded: K of its N figure images decoded
(complete with a natural width > 0), which a headless browser test reads back.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import json
import math
from collections.abc import Sequence

from trendid_ros import __version__
from trendid_ros.shift_report.data import ShiftData
from trendid_ros.shift_report.figures import UNIX_STAMPS_FROM_S, Plot
from trendid_ros.shift_report.stats import ShiftStats, Summary, report_dict

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"

STYLE = """
body { font-family: 'DejaVu Sans', Arial, Helvetica, sans-serif; color: #212121;
       margin: 0 auto; padding: 1.2em 1.6em 3em; max-width: 1060px; line-height: 1.4; }
h1 { font-size: 1.6em; margin: 0.2em 0 0.1em; }
h2 { font-size: 1.15em; margin: 1.6em 0 0.4em; border-bottom: 1px solid #cfd8dc; }
.sub { color: #546e7a; margin: 0 0 1em; }
.cards { display: flex; flex-wrap: wrap; gap: 0.7em; margin: 1em 0; }
.card { border: 1px solid #cfd8dc; border-radius: 6px; padding: 0.5em 0.9em; min-width: 9em; }
.card b { display: block; font-size: 1.5em; }
.card span { color: #546e7a; font-size: 0.85em; }
table { border-collapse: collapse; font-size: 0.92em; }
th, td { padding: 0.25em 0.8em; border-bottom: 1px solid #eceff1; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
figure { margin: 0.8em 0 1.4em; }
figure img { width: 100%; height: auto; display: block; }
figcaption { color: #455a64; font-size: 0.9em; margin-top: 0.3em; }
dl.defs dt { font-weight: bold; margin-top: 0.5em; }
dl.defs dd { margin-left: 1.2em; }
.notes li { color: #6d4c41; }
footer { margin-top: 2.5em; color: #78909c; font-size: 0.85em; }
"""

LOADED_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.querySelectorAll('figure img'));
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; });
  document.body.setAttribute('data-figures-loaded', ok.length + '/' + imgs.length);
});
"""

DEFINITIONS = (
    ('Delivered weight w', 'the weight the scale reported for a labelled grasp, in grams.'),
    (
        'Target T, tolerance tol',
        'the target weight and tolerance in force for the grasp (see "Target" above).',
    ),
    ('In tolerance (success)', '|w - T| <= tol.'),
    ('Success rate', 'grasps in tolerance / grasps.'),
    (
        'Below / above the limit',
        'w < T - tol (under-weight portion) / w > T + tol (over-weight portion).',
    ),
    (
        'Give-away',
        'max(w - T, 0) per grasp: the weight delivered above the target, in grams. '
        'Total: the sum over the grasps; per grasp: the total / grasps.',
    ),
    (
        'Under-fill',
        'max(T - w, 0) per grasp: the weight short of the target, in grams (total and per '
        'grasp as for give-away). Give-away - under-fill = the sum of (w - T).',
    ),
    (
        'CV',
        'coefficient of variation s / m of the delivered weights: s the sample standard '
        'deviation (n - 1), m the mean. Rolling: over the last W grasps (fewer at the start).',
    ),
    (
        'Lot',
        'the grasps from one lot change (detected by the node, or announced to it) to the '
        'next; a change is drawn at the first grasp of its new lot.',
    ),
    (
        'Pack, Qn, T1, T2',
        'a pack is one grasp or more (top-ups) the node counted as one; Qn its nominal quantity '
        '(the target), T1 the tolerable negative error of Annex I of Directive 76/211/EEC '
        '(5-50 g: 9 % of Qn rounded up to 0.1 g; 50-100 g: 4.5 g; ...), T2 = 2 T1.',
    ),
    (
        'Complies',
        'the average-quantity rules: mean pack weight >= Qn (rule "mean"); at most 2.5 % of '
        'packs below Qn - T1 ("tail"); no pack below Qn - T2 ("reject": such packs must be '
        'rejected). Give-away: mean - Qn, in g and in % of Qn.',
    ),
    (
        'Trend z',
        "the node's latent estimate of the material's state, re-estimated after every "
        'weighed grasp; a jump or drift means the material changed.',
    ),
)


def clock(t_s: float) -> str:
    """A stamp as ``YYYY-mm-dd HH:MM:SS UTC`` (UNIX times) or ``T s``."""
    if t_s >= UNIX_STAMPS_FROM_S:
        return dt.datetime.fromtimestamp(t_s, dt.timezone.utc).strftime('%Y-%m-%d %H:%M:%S UTC')
    return f'{t_s:.1f} s'


def duration(seconds: float) -> str:
    """``H h MM min`` (or ``S s`` under a minute)."""
    if seconds < 60:
        return f'{seconds:.0f} s'
    minutes = round(seconds / 60)
    return f'{minutes // 60} h {minutes % 60:02d} min' if minutes >= 60 else f'{minutes} min'


def _f(v: float, spec: str, unit: str = '') -> str:
    return f'{v:{spec}}{unit}' if math.isfinite(v) else '-'


def _pct(v: float) -> str:
    return _f(100 * v, '.1f', ' %')


def _n(*values: object) -> str:
    """Right-aligned number cells."""
    return ''.join(f'<td class="n">{v}</td>' for v in values)


def _grams(lo: float, hi: float) -> str:
    return f'{lo:.2f} g' if lo == hi else f'{lo:.2f} .. {hi:.2f} g'


def _summary_rows(data: ShiftData, s: Summary) -> list[tuple[str, str, str]]:
    """(key, label, value) of the summary table."""
    t0, t1 = float(data.t_s.min()), float(data.t_s.max())
    detected = sum(x.reason == 'detected' for x in data.lot_starts)
    announced = len(data.lot_starts) - detected
    what = 'node state_dir (journal)' if data.kind == 'journal' else 'bag'
    return [
        ('source', 'Source', f'{what}: {data.path}'),
        ('span', 'Time span', f'{clock(t0)} to {clock(t1)} ({duration(t1 - t0)})'),
        ('grasps', 'Labelled grasps', f'{s.grasps}'),
        (
            'target',
            'Target',
            f'{_grams(float(data.target_g.min()), float(data.target_g.max()))} '
            f'± {_grams(float(data.tolerance_g.min()), float(data.tolerance_g.max()))} '
            f'({data.target_from})',
        ),
        (
            'lot_changes',
            'Lot changes',
            f'{len(data.lot_starts)} ({detected} detected, {announced} announced)',
        ),
        (
            'success_rate',
            'Success rate',
            f'{_pct(s.success_rate)} ({s.in_tolerance} of {s.grasps})',
        ),
        ('below_limit', 'Below T - tol', f'{s.below_limit} grasps'),
        ('above_limit', 'Above T + tol', f'{s.above_limit} grasps'),
        ('mean_g', 'Mean weight', f'{_f(s.mean_g, ".2f", " g")} (s = {_f(s.std_g, ".2f", " g")})'),
        ('cv', 'CV of weight', _pct(s.cv)),
        (
            'give_away',
            'Give-away',
            f'{_f(s.give_away_g, ".1f", " g")} in total, '
            f'{_f(s.give_away_per_grasp_g, ".2f", " g")} per grasp',
        ),
        (
            'under_fill',
            'Under-fill',
            f'{_f(s.under_fill_g, ".1f", " g")} in total, '
            f'{_f(s.under_fill_per_grasp_g, ".2f", " g")} per grasp',
        ),
    ]


def _cards(s: Summary) -> str:
    cards = (
        ('success rate', _pct(s.success_rate)),
        ('CV of weight', _pct(s.cv)),
        ('give-away per grasp', _f(s.give_away_per_grasp_g, '.2f', ' g')),
        ('under-fill per grasp', _f(s.under_fill_per_grasp_g, '.2f', ' g')),
        ('grasps', str(s.grasps)),
    )
    return ''.join(
        f'<div class="card"><b>{html.escape(v)}</b><span>{html.escape(k)}</span></div>'
        for k, v in cards
    )


def _lot_table(data: ShiftData, stats: ShiftStats) -> str:
    head = (
        '<tr><th>lot</th><th>started</th><th>from</th><th>to</th><th>grasps</th>'
        '<th>success</th><th>mean, g</th><th>CV</th><th>give-away, g</th>'
        '<th>under-fill, g</th></tr>'
    )
    rows = []
    for lot in stats.lots:
        s = lot.summary
        how = lot.started + ''.join(
            f', {k} {v}' for k, v in (('material', lot.material), ('batch', lot.batch)) if v
        )
        first, last = clock(float(data.t_s[lot.first])), clock(float(data.t_s[lot.end - 1]))
        cells = _n(lot.number) + f'<td>{html.escape(how)}</td><td>{first}</td><td>{last}</td>'
        cells += _n(s.grasps, _pct(s.success_rate), _f(s.mean_g, '.2f'), _pct(s.cv))
        cells += _n(_f(s.give_away_g, '.1f'), _f(s.under_fill_g, '.1f'))
        rows.append(f'<tr data-lot="{lot.number}">{cells}</tr>')
    return f'<table id="lots">{head}{"".join(rows)}</table>'


def _compliance_table(stats: ShiftStats) -> str:
    head = (
        '<tr><th>lot</th><th>packs</th><th>grasps per pack</th><th>mean, g</th><th>Qn, g</th>'
        '<th>T1, g</th><th>below Qn - T1</th><th>rejects (below Qn - T2)</th>'
        '<th>give-away, g</th><th>give-away, % of Qn</th><th>verdict</th></tr>'
    )
    rows = [(str(lot.number), lot.compliance) for lot in stats.lots]
    p = stats.packs
    shift = p.overall if p is not None else None
    rows.append(('shift', shift))
    out = []
    for name, c in rows:
        if c is None:
            cells = [f'<td>{name}</td>', _n(*['-'] * 9)]
            why = 'several Qn: see each lot' if name == 'shift' and p is not None else 'no packs'
            cells.append(f'<td>{why}</td>')
        else:
            cells = [
                f'<td>{name}</td>',
                _n(c.packs, _f(c.grasps_per_pack, '.2f'), _f(c.mean_g, '.3f'), f'{c.nominal_g:g}'),
                _n(f'{c.t1_g:g}', f'{c.below_t1} ({_pct(c.below_t1_fraction)})', c.rejects),
                _n(_f(c.giveaway_g, '.3f'), _f(c.giveaway_pct, '.2f', ' %')),
                f'<td data-verdict="{"complies" if c.complies else "fails"}">'
                f'{html.escape(c.verdict)}</td>',
            ]
        out.append(f'<tr data-lot="{name}">{"".join(cells)}</tr>')
    note = ''
    if p is not None and not p.recorded:
        note = (
            '<p class="sub">The source records no packs: each grasp is counted as a pack of '
            'one, Qn its target, T1 from Annex I.</p>'
        )
    return f'{note}<table id="compliance">{head}{"".join(out)}</table>'


def _figure(p: Plot) -> str:
    src = 'data:image/svg+xml;base64,' + base64.b64encode(p.svg).decode('ascii')
    return (
        f'<figure id="fig-{p.key}" data-figure="{p.key}">'
        f'<h2>{html.escape(p.title)}</h2>'
        f'<img alt="{html.escape(p.title)}" src="{src}">'
        f'<figcaption>{html.escape(p.caption)}</figcaption></figure>'
    )


def render_page(
    data: ShiftData,
    stats: ShiftStats,
    plots: Sequence[Plot],
    title: str,
    generated: dt.datetime | None = None,
) -> str:
    """The whole page (module docstring)."""
    s = stats.overall
    summary = ''.join(
        f'<tr data-key="{k}"><th>{html.escape(label)}</th><td>{html.escape(v)}</td></tr>'
        for k, label, v in _summary_rows(data, s)
    )
    notes = list(data.notes)
    if data.trend is None:
        notes.append('no Trend state recorded in this source: the Trend figure is left out')
    notes_html = (
        '<h2>Notes</h2><ul class="notes">'
        + ''.join(f'<li>{html.escape(n)}</li>' for n in dict.fromkeys(notes))
        + '</ul>'
        if notes
        else ''
    )
    defs = ''.join(
        f'<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>' for k, v in DEFINITIONS
    ).replace('last W grasps', f'last W = {stats.window} grasps')
    numbers = json.dumps(report_dict(data, stats), sort_keys=True).replace('</', '<\\/')
    when = (generated or dt.datetime.now(dt.timezone.utc)).strftime('%Y-%m-%d %H:%M UTC')
    span = f'{clock(float(data.t_s.min()))} to {clock(float(data.t_s.max()))}'
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{CSP}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title>
<style>{STYLE}</style>
</head>
<body data-figures="{len(plots)}">
<h1>{html.escape(title)}</h1>
<p class="sub">{html.escape(span)} &middot; {s.grasps} labelled grasps</p>
<div class="cards">{_cards(s)}</div>
<h2>Summary</h2>
<table id="summary">{summary}</table>
<h2>Lots</h2>
{_lot_table(data, stats)}
<h2>Compliance (average-quantity system, e-mark)</h2>
{_compliance_table(stats)}
{''.join(_figure(p) for p in plots)}
{notes_html}
<h2>Definitions</h2>
<dl class="defs">{defs}</dl>
<footer>trendid report {html.escape(__version__)}, generated {when}.</footer>
<script type="application/json" id="shift-figures">{numbers}</script>
<script>{LOADED_SCRIPT}</script>
</body>
</html>
"""
