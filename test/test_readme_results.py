"""The README's result figures are the committed reports' (docs/results/*.json), to the digit."""

from __future__ import annotations

from readme_results import MARK, REPO, load, render

README = (REPO / 'README.md').read_text()


def test_every_result_table_matches_its_report() -> None:
    tables = MARK.findall(README)
    kinds = {(file, kind) for file, kind, _ in tables}
    assert ('evaluate.json', 'methods') in kinds and ('evaluate.json', 'closed_loop') in kinds
    assert ('evaluate_seed1.json', 'methods') in kinds
    for file, kind, text in tables:
        assert text == render(load(file), kind), f'README table {file} {kind} is stale'


def test_reports_are_real_runs_and_name_their_machine() -> None:
    for name in ('evaluate.json', 'evaluate_seed1.json'):
        report = load(name)
        assert report['smoke_run'] == '' and report['splits'] == 5, name
        assert report['machine']['cpu_model'] in README, name


def test_spread_and_speed_tables_are_real_runs() -> None:
    tables = {(file, kind) for file, kind, _ in MARK.findall(README)}
    assert {('spread.json', 'seeds'), ('spread.json', 'shape'), ('bench.json', 'speed')} <= tables
    assert ('spread_f4x4.json', 'shape') in tables  # the first, smaller draw, shown beside
    assert ('spread.json', 'shape_draws') in tables
    spread, bench = load('spread.json'), load('bench.json')
    assert spread['smoke_run'] == '' and spread['seeds']['train_seeds'] >= 3
    assert load('spread_f4x4.json')['shape']['sessions'] == {'f4': 4, 'known': 12}
    assert spread['seeds']['splits'] == load('evaluate.json')['splits']
    assert bench['quick'] is False
    for report in (spread, bench):
        assert report['machine']['cpu_model'] in README


def test_lot_tables_are_there_and_the_lot_report_is_a_real_run() -> None:
    kinds = {(file, kind) for file, kind, _ in MARK.findall(README)}
    for kind in ('lot_change', 'lot_sensitivity', 'recurrence', 'lot_targets'):
        assert ('lots.json', kind) in kinds, kind
    report = load('lots.json')
    assert report['smoke'] is False and report['config']['splits'] == 5
    assert ('fleet_eval.json', 'fleet') in kinds
    fleet = load('fleet_eval.json')
    assert fleet['smoke'] is False and fleet['config']['splits'] == 5
    assert fleet['machine']['cpu_model'] in README
    assert report['machine']['cpu_model'] in README
    assert report['false_alarms']['grasps'] >= 1000
