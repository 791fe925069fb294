"""`bench/node_packs.py` at a small size: the live node's pack figures are its journal's.

One environment x 8 grasps under two variants (one grasp a pack, and average_quantity with a
top-up): the report's keys, every grasp journaled, the node's ``lot_*`` figures equal to the
same rule over the journal's packs, and each pack's weight the sum of the grasps it holds.
"""

from __future__ import annotations

import json

import pytest

from trendid_ros.bench.node_packs import FIGURES, NodePacksConfig, run_node_packs

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GRASPS = 8


def test_small_run_reports_the_nodes_pack_figures() -> None:
    cfg = NodePacksConfig(
        variants=('max_in_tolerance', 'average_quantity_topup1'), environments=1, grasps=GRASPS
    )
    report = json.loads(json.dumps(run_node_packs(cfg, log=lambda _: None)))  # plain JSON
    assert report['kind'] == 'node_packs'
    assert {'cores', 'cpu_model', 'load_average_start', 'load_average_end', 'seconds'} <= set(
        report['machine']
    )
    assert report['config']['t1_g'] == pytest.approx(0.6)  # Annex I at 6 g
    assert list(report['variants']) == list(cfg.variants)
    for name, v in report['variants'].items():
        (run,) = v['runs']
        node, journal = run['node'], run['journal']
        assert run['grasps'] == GRASPS == node['labelled_grasps_total'], name
        assert run['cross_check'] == {
            'node_equals_journal': True,
            'packs_equal_grasp_sums': True,
            'journal_grasps_equal_node': True,
        }, name
        assert set(FIGURES) <= set(journal) and set(FIGURES) - {'grasps'} <= set(node)
        assert node['packs'] == journal['packs'] == node['packs_total'] >= 1, name
        assert node['mean_g'] == pytest.approx(journal['mean_g'], abs=1e-5)
        assert node['giveaway_pct'] == pytest.approx(journal['giveaway_pct'], rel=1e-3)  # .4g
        assert node['verdict'] == journal['verdict'] == v['pooled']['verdict']
        assert journal['grasps'] + run['packs_open_grasps'] == GRASPS
        assert 0 <= run['decided_at_deepest'] <= GRASPS
        assert v['pooled']['packs'] == node['packs']  # one lot: the pool is that lot
        assert v['lots'] == 1 and v['lots_comply'] == (node['verdict'] == 'complies')
        assert v['wall_s'] > 0
    one = report['variants']['max_in_tolerance']['runs'][0]['node']
    assert one['packs'] == GRASPS and one['grasps_per_pack'] == 1.0  # one grasp a pack
