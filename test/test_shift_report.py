"""`trendid report`: the shift's figures from a node's journal and from a bag of its topics.

Ground truth: the simulated grasps themselves (shift_data.py), the figures recomputed here
with the standard library (statistics.stdev), compared exactly for counts and within 1e-9
relative for sums and ratios (float summation order differs).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shift_data as sd
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from trendid_ros.bagio import TopicConfig
from trendid_ros.bagio.layout import TYPESTORE
from trendid_ros.cli.main import main
from trendid_ros.core.average_quantity import compliance
from trendid_ros.core.packs import PackDone
from trendid_ros.nodes.journal import Journal, LotMark
from trendid_ros.shift_report import (
    ReportSourceError,
    ShiftData,
    TargetOptions,
    build_report,
    load_source,
    report_dict,
    shift_stats,
)
from trendid_ros.shift_report.bag_data import NODE_TOPICS

OPTIONS = TargetOptions(sd.TARGET_G, sd.TOL_G)


@pytest.fixture(scope='module')
def shift() -> sd.SimShift:
    return sd.simulate()


@pytest.fixture(scope='module')
def state_dir(shift: sd.SimShift, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('state')
    sd.write_state_dir(shift, path)
    return path


@pytest.fixture(scope='module')
def bag(shift: sd.SimShift, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('bags') / 'shift'
    sd.write_bag(shift, path)
    return path


def _assert_shift(data: ShiftData, shift: sd.SimShift) -> None:
    """Everything the report computes, against the simulated grasps."""
    w = shift.weights
    assert len(data) == len(w) == 80
    assert data.t_s.tolist() == [g.t_s for g in shift.grasps]  # stamps read back exactly
    assert data.weight_g.tolist() == w
    assert [s.index for s in data.lot_starts] == shift.lot_firsts
    assert [s.reason for s in data.lot_starts] == ['announced', 'detected']
    assert data.lot_starts[1].score == 7.25

    stats = shift_stats(data, window=20)
    numbers = report_dict(data, stats)
    sd.assert_figures(numbers, sd.direct_figures(w, sd.TARGET_G, sd.TOL_G))
    # The simulated controller misses on both sides: the figures are not trivially 0 or 1.
    assert 0.6 < numbers['success_rate'] < 0.97
    assert numbers['below_limit'] and numbers['above_limit']
    assert numbers['lot_changes'] == {'detected': 1, 'announced': 1}

    bounds = [0, *shift.lot_firsts, len(w)]
    assert [lot['grasps'] for lot in numbers['lots']] == [30, 26, 24]
    for lot, lo, hi in zip(numbers['lots'], bounds[:-1], bounds[1:], strict=True):
        sd.assert_figures(lot, sd.direct_figures(w[lo:hi], sd.TARGET_G, sd.TOL_G))
        assert lot['first_s'] == shift.grasps[lo].t_s and lot['last_s'] == shift.grasps[hi - 1].t_s
    assert [lot['started'] for lot in numbers['lots']] == ['record start', 'announced', 'detected']

    # Per grasp and rolling, at every grasp.
    for i, wi in enumerate(w):
        assert stats.success[i] == (abs(wi - sd.TARGET_G) <= sd.TOL_G)
        assert stats.give_away_g[i] == max(wi - sd.TARGET_G, 0.0)
        assert stats.under_fill_g[i] == max(sd.TARGET_G - wi, 0.0)
        window = w[max(0, i - 19) : i + 1]
        assert stats.rolling_success[i] == pytest.approx(
            sum(abs(x - sd.TARGET_G) <= sd.TOL_G for x in window) / len(window), rel=sd.REL
        )
        if i == 0:
            assert np.isnan(stats.rolling_cv[i])
        else:
            cv = statistics.stdev(window) / statistics.fmean(window)
            assert stats.rolling_cv[i] == pytest.approx(cv, rel=sd.REL)


def test_a_journal_gives_the_figures_of_its_grasps(shift: sd.SimShift, state_dir: Path) -> None:
    data = load_source(state_dir, OPTIONS)
    assert data.kind == 'journal'
    _assert_shift(data, shift)
    announced = data.lot_starts[0]
    assert (announced.material, announced.batch) == ('chili', 'B-17')
    assert data.target_from == 'given with --target-g and --tol-g'
    # The Trend: this node's two closed lots from lots.json (not the fleet's, not the seeds).
    assert data.trend is not None and data.trend.pairs
    a, b = shift.lot_firsts
    times = [shift.grasps[i].t_s for i in (0, a - 1, a, b - 1)]
    assert data.trend.t_s.tolist() == times
    want = [shift.trend_z[i] for i in (0, a - 1, a, b - 1)]
    np.testing.assert_array_equal(data.trend.z, np.stack(want))


def test_a_bag_of_the_node_topics_gives_the_same_figures(shift: sd.SimShift, bag: Path) -> None:
    data = load_source(bag)  # target and tolerance from grasp/prediction
    assert data.kind == 'bag'
    assert data.target_g == pytest.approx(sd.TARGET_G, rel=1e-12)
    assert data.tolerance_g == pytest.approx(sd.TOL_G, rel=1e-12)
    assert 'grasp/prediction' in data.target_from
    _assert_shift(data, shift)
    # One Trend state per grasp (the prior published after the announced change left out).
    assert data.trend is not None and not data.trend.pairs
    assert data.trend.t_s.tolist() == [g.t_s for g in shift.grasps]
    np.testing.assert_array_equal(data.trend.z, np.stack(shift.trend_z))


def test_the_target_options_replace_what_a_bag_records(shift: sd.SimShift, tmp_path: Path) -> None:
    path = tmp_path / 'other_target'
    sd.write_bag(shift, path, target_g=6.5)
    w = shift.weights
    recorded = report_dict(*_loaded(path, TargetOptions()))
    sd.assert_figures(recorded, sd.direct_figures(w, 6.5, sd.TOL_G))
    given = report_dict(*_loaded(path, TargetOptions(target_g=sd.TARGET_G)))
    sd.assert_figures(given, sd.direct_figures(w, sd.TARGET_G, sd.TOL_G))
    assert given['target_from'].startswith('given with --target-g, the other recorded')


def _loaded(path: Path, options: TargetOptions) -> tuple[ShiftData, object]:
    data = load_source(path, options)
    return data, shift_stats(data)


def test_the_journal_is_read_only_and_a_torn_tail_is_counted(
    shift: sd.SimShift, tmp_path: Path
) -> None:
    sd.write_state_dir(shift, tmp_path)
    journal = tmp_path / 'journal.jsonl'
    with open(journal, 'ab') as f:
        f.write(b'0badc0de {"kind": "grasp", "t_s": 1')  # a kill -9 mid-write
    before = journal.read_bytes()
    data = load_source(tmp_path, OPTIONS)
    assert journal.read_bytes() == before  # never cut: the node may be running
    assert len(data) == 80
    assert '1 torn journal record skipped' in data.notes


def test_the_page_holds_every_figure_and_the_numbers(state_dir: Path) -> None:
    report = build_report(state_dir, OPTIONS)
    assert [p.key for p in report.plots] == [
        'weight',
        'packs',
        'success',
        'cv',
        'giveaway',
        'trend',
    ]
    page = report.html
    for p in report.plots:
        assert f'id="fig-{p.key}"' in page
        assert p.svg.startswith(b'<?xml') and b'<svg' in p.svg
    assert 'http://' not in page.replace('http://www.w3.org', '')  # nothing fetched
    blob = page.split('<script type="application/json" id="shift-figures">')[1]
    assert json.loads(blob.split('</script>')[0]) == report_dict(report.data, report.stats)
    assert '87.5 % (70 of 80)' in page  # the summary table, as the plant manager reads it


def test_trendid_report_writes_the_page_and_json(
    state_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, js = tmp_path / 'r' / 'shift.html', tmp_path / 'r' / 'shift.json'
    args = ['report', str(state_dir), '--out', str(out), '--json', str(js)]
    assert main([*args, '--target-g', '6', '--tol-g', '0.75']) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f'wrote {out}: 80 grasps, success 87.5 %')
    numbers = json.loads(js.read_text())
    assert numbers['grasps'] == 80 and numbers['kind'] == 'journal'
    assert out.read_text().startswith('<!DOCTYPE html>')


@pytest.mark.parametrize(
    ('make', 'extra', 'message'),
    [
        (lambda p: p / 'nothing', [], 'nothing: no such state_dir or bag'),
        (lambda p: p, [], 'empty directory (no journal.jsonl, no bag)'),
        (
            lambda p: (p / 'journal.jsonl').write_bytes(b'') and p,
            ['--target-g', '6', '--tol-g', '1'],
            'no labelled grasps in this journal',
        ),
        (lambda p: (p / 'x.txt').write_text('x') and p, [], 'neither a node state_dir'),
    ],
    ids=['missing', 'empty_dir', 'empty_journal', 'other_dir'],
)
def test_an_unusable_source_gets_one_line_naming_it(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: object,
    extra: list[str],
    message: str,
) -> None:
    made = make(tmp_path)
    source = made if isinstance(made, Path) else tmp_path
    assert main(['report', str(source), '--out', str(tmp_path / 'o.html'), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('trendid report: ')
    assert message in err and str(source) in err
    assert not (tmp_path / 'o.html').exists()


def test_a_journal_without_target_options_names_them(state_dir: Path) -> None:
    with pytest.raises(ReportSourceError, match=r'give --target-g and --tol-g'):
        load_source(state_dir)
    with pytest.raises(ReportSourceError, match=r'give --tol-g \(the node'):
        load_source(state_dir, TargetOptions(target_g=6.0))


def test_a_bag_without_the_cell_topics_names_every_missing_one(tmp_path: Path) -> None:
    bag = Path(__file__).resolve().parents[1] / 'bags' / 'f1_chili_2026-03-06'
    with pytest.raises(ReportSourceError) as err:
        load_source(bag, OPTIONS, TopicConfig(weight='/loadcell', image='/cam/depth'))
    text = str(err.value)
    assert str(bag) in text and '/cam/depth' in text and '/loadcell' in text
    assert '/scale/weight' in text  # the topics it has


def test_the_report_layer_starts_no_ros() -> None:
    code = 'import sys, trendid_ros.shift_report; print("rclpy" in sys.modules)'
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == 'False'


def test_sqlite3_and_loose_mcap_bags_give_the_same_figures(bag: Path, tmp_path: Path) -> None:
    db3 = tmp_path / 'db3'
    with Reader(bag) as src, Writer(db3, version=8, storage_plugin=StoragePlugin.SQLITE3) as dst:
        conns = {
            c.id: dst.add_connection(c.topic, c.msgtype, typestore=TYPESTORE)
            for c in src.connections
        }
        for c, t_ns, raw in src.messages():
            dst.write(conns[c.id], t_ns, raw)
    want = report_dict(*_loaded(bag, TargetOptions()))
    for path in (db3, db3 / 'db3.db3', next(bag.glob('*.mcap'))):
        got = report_dict(*_loaded(path, TargetOptions()))
        assert {**got, 'source': ''} == {**want, 'source': ''}, path


def test_the_bag_reader_knows_the_node_topic_names() -> None:
    from trendid_ros.nodes import topics

    assert {name for name, _ in NODE_TOPICS.values()} == {
        topics.INSERTION_DEPTH,
        topics.GRASP_PREDICTION,
        topics.LOT_CHANGE,
        topics.TREND_STAMPED,
        topics.TREND,
    }


def test_the_compliance_of_recorded_packs_per_lot_and_shift(tmp_path: Path) -> None:
    """Ground truth: the packs written, judged here by `compliance` on each lot's own list.

    Lot 1: packs of one grasp at Qn 6 g; lot 2: packs of two grasps at Qn 12 g (T1 1.1 g:
    9 % = 1.08, rounded up), so the shift has no single verdict.
    """
    shift = sd.simulate()
    journal = Journal(tmp_path)
    lot1, lot2, pair = [], [], 0.0
    for i, g in enumerate(shift.grasps[:40]):
        if i == 20:
            journal.append_reset(LotMark('announced', t_s=g.t_s - 1.0))
        journal.append_grasp(g, g.depth_mm)
        if i < 20:
            lot1.append(g.weight_g)
            journal.append_pack(PackDone(i + 1, g.weight_g, 1, 'filled', g.t_s, 6.0, 0.6))
        elif i % 2:
            lot2.append(pair + g.weight_g)
            journal.append_pack(PackDone(i + 1, lot2[-1], 2, 'filled', g.t_s, 12.0, 1.1))
        else:
            pair = g.weight_g
    journal.close()
    report = build_report(tmp_path, OPTIONS)
    numbers = report_dict(report.data, report.stats)
    assert numbers['packs'] == 30 and numbers['packs_recorded'] is True
    assert numbers['compliance'] is None  # two Qn: a verdict per lot only
    first, second = (lot['compliance'] for lot in numbers['lots'])
    for got, want in ((first, compliance(lot1, 6.0, 0.6)), (second, compliance(lot2, 12.0, 1.1))):
        assert got['packs'] == want.packs and got['rejects'] == want.rejects
        assert got['below_t1'] == want.below_t1 and got['verdict'] == want.verdict
        assert got['mean_g'] == pytest.approx(want.mean_g, abs=1e-6)
        assert got['giveaway_pct'] == pytest.approx(want.giveaway_pct, abs=1e-6)
    assert second['grasps_per_pack'] == 2.0
    page = report.html
    assert '<table id="compliance">' in page and 'several Qn: see each lot' in page
    assert 'id="fig-packs"' in page


def test_a_source_without_pack_records_counts_each_grasp_a_pack(
    shift: sd.SimShift, state_dir: Path
) -> None:
    report = build_report(state_dir, OPTIONS)
    numbers = report_dict(report.data, report.stats)
    assert numbers['packs'] == 80 and numbers['packs_recorded'] is False
    want = compliance(shift.weights, 6.0, 0.6)  # Qn = the target, T1 by Annex I
    got = numbers['compliance']
    assert got is not None and got['verdict'] == want.verdict
    assert got['below_t1'] == want.below_t1 and got['rejects'] == want.rejects
    lots = numbers['lots']
    assert sum(lot['compliance']['packs'] for lot in lots) == 80
    assert 'each grasp is counted as a pack of one' in report.html
