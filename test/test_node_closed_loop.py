"""The node and sim_cell in closed loop over DDS, as two processes, both encodings and scales."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from node_harness import WAIT_S, cell_client, start_node, start_sim_cell, wait_until

from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes.monitor import CellMonitor
from trendid_ros.nodes.spinner import background_spinner

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GRASPS = 15


@pytest.mark.parametrize(('encoding', 'scale'), [('16UC1', 'float64'), ('32FC1', 'wrench')])
def test_closed_loop_runs_every_cycle(tmp_path: Path, encoding: str, scale: str) -> None:
    cfg = SimConfig()
    node_params = {
        'scale_msg_type': scale,
        'image_reliability': 'reliable' if scale == 'wrench' else 'best_effort',
        'target_weight_g': cfg.target_weight_g,
        'tolerance_g': cfg.tolerance_g,
    }
    with background_spinner() as spinner:
        monitor = CellMonitor(context=spinner.context) if scale == 'float64' else None
        if monitor is not None:
            spinner.add(monitor)
        spinner.start()
        with start_node(tmp_path, node_params) as node, cell_client(scale == 'wrench') as c:
            c.wait_ready()
            if monitor is not None:
                wait_until(monitor.hears_node, WAIT_S, 'the monitor to hear the node')
            cell = start_sim_cell(
                tmp_path,
                {
                    'seed': 4242,
                    'grasps': GRASPS,
                    'image_encoding': encoding,
                    'scale_msg_type': scale,
                    'material': 'chili',
                    'factory': 'f2',
                    'min_subscribers': 1 if monitor is None else 2,
                },
            )
            assert cell.wait(60.0) == 0, cell.log_text()
            wait_until(lambda: c.counter('trend_updates') == GRASPS, WAIT_S, 'every update')
            assert c.counter('decisions') == GRASPS
            assert c.counter('labelled_grasps_total') == GRASPS
            assert c.counter('rejected_total') == 0, c.diag
            assert len(c.depths) == GRASPS
            assert all(cfg.depth_min_mm - 1 <= d <= cfg.depth_max_mm + 1 for d in c.depths)
            assert 0 < float(c.diag['last_decision_ms']) < math.inf  # timed in the bench
            assert node.poll() is None
            if monitor is not None:
                wait_until(lambda: monitor.count() == GRASPS, WAIT_S, 'the monitor')
                recs = monitor.records
                assert all(np.isfinite(r.mean_g) and r.std_g > 0 for r in recs)
                assert [r.chosen_mm for r in recs] == pytest.approx(c.depths)
                # the executed depth is the commanded one (in range, so not clipped)
                assert [r.executed_mm for r in recs] == pytest.approx(c.depths)
