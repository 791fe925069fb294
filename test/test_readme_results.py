"""The result figures are the committed reports' (docs/results/*.json), to the digit.

The full tables live in docs/RESULTS.md (the live-node pack run: docs/BENCHMARKS.md), each after
its ``<!-- table: FILE KIND -->`` line;
the README keeps a summary table rendered from the same reports (`readme_results.summary`).
"""

from __future__ import annotations

from readme_results import MARK, REPO, RESULTS, SUMMARY_MARK, load, render, summary

README = (REPO / 'README.md').read_text()
RESULTS_MD = (REPO / 'docs' / 'RESULTS.md').read_text()
BENCHMARKS_MD = (REPO / 'docs' / 'BENCHMARKS.md').read_text()
TABLES = MARK.findall(RESULTS_MD) + MARK.findall(BENCHMARKS_MD)
KINDS = {(file, kind) for file, kind, _ in TABLES}


def test_every_result_table_matches_its_report() -> None:
    assert ('evaluate.json', 'methods') in KINDS and ('evaluate.json', 'closed_loop') in KINDS
    assert ('evaluate_seed1.json', 'methods') in KINDS
    for file, kind, text in TABLES:
        assert text == render(load(file), kind), f'docs table {file} {kind} is stale'


def test_readme_summary_is_rendered_from_the_reports() -> None:
    found = SUMMARY_MARK.findall(README)
    assert len(found) == 1, 'the README has one summary table'
    assert found[0] == summary(), (
        'the README summary is stale: python test/readme_results.py summary'
    )
    rows = found[0].splitlines()[2:]
    assert 8 <= len(rows) <= 14, len(rows)  # a summary of about a dozen lines
    assert all('](docs/RESULTS.md#' in row for row in rows), 'each row links its details'
    assert MARK.findall(README) == [], 'the full tables belong to docs/RESULTS.md'


def test_every_report_is_shown() -> None:
    # delivery: a row of the summary; world_check: docs/WORLD.md's tables (test_world.py holds
    # the report to the shipped world file)
    shown = {file for file, _ in KINDS} | {'delivery.json', 'world_check.json'}
    assert shown == {p.name for p in RESULTS.glob('*.json')}


def test_reports_are_real_runs_and_name_their_machine() -> None:
    for name in ('evaluate.json', 'evaluate_seed1.json'):
        report = load(name)
        assert report['smoke_run'] == '' and report['splits'] == 5, name
        assert report['machine']['cpu_model'] in RESULTS_MD, name
        assert report['machine']['cpu_model'] in README, name


def test_spread_and_speed_tables_are_real_runs() -> None:
    assert {('spread.json', 'seeds'), ('spread.json', 'shape'), ('bench.json', 'speed')} <= KINDS
    assert ('spread_f4x4.json', 'shape') in KINDS  # the first, smaller draw, shown beside
    assert ('spread.json', 'shape_draws') in KINDS
    assert ('bench.json', 'fleet_host') in KINDS  # the same run's fleet rows
    spread, bench = load('spread.json'), load('bench.json')
    assert spread['smoke_run'] == '' and spread['seeds']['train_seeds'] >= 3
    assert load('spread_f4x4.json')['shape']['sessions'] == {'f4': 4, 'known': 12}
    assert spread['seeds']['splits'] == load('evaluate.json')['splits']
    assert bench['quick'] is False and 'fleet' in bench
    for report in (spread, bench):
        assert report['machine']['cpu_model'] in RESULTS_MD


def test_lot_tables_are_there_and_the_lot_report_is_a_real_run() -> None:
    for kind in ('lot_change', 'lot_sensitivity', 'recurrence', 'lot_targets'):
        assert ('lots.json', kind) in KINDS, kind
    report = load('lots.json')
    assert report['smoke'] is False and report['config']['splits'] == 5
    assert ('fleet_eval.json', 'fleet') in KINDS
    fleet = load('fleet_eval.json')
    assert fleet['smoke'] is False and fleet['config']['splits'] == 5
    assert fleet['machine']['cpu_model'] in RESULTS_MD
    assert report['machine']['cpu_model'] in RESULTS_MD
    assert report['false_alarms']['grasps'] >= 1000
