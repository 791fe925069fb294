"""The node journals the cell calibration in force: at configure and when a parameter changes it.

The node runs in the test process (its behaviour is the subject, not DDS); the journal it
wrote is read back as training sessions, the lot split where the calibration changed.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from node_harness import WAIT_S, cell_client, node_in_process, sim_images, wait_until

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.nodes.journal import Journal
from trendid_ros.nodes.journal_sessions import JournalLots

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CAL = CellCalibration(
    mm_per_px=1.0,
    floor_mm=400.0,
    footprint_length_mm=30.0,
    footprint_width_mm=20.0,
    footprint_angle_deg=15.0,
    surface_patch_mm=8.0,
    surface_ref='median',
)
PARAMS = {
    'roi_mm_per_px': CAL.mm_per_px,
    'calibration_floor_mm': CAL.floor_mm,
    'calibration_footprint_length_mm': CAL.footprint_length_mm,
    'calibration_footprint_width_mm': CAL.footprint_width_mm,
    'calibration_footprint_angle_deg': CAL.footprint_angle_deg,
    'calibration_surface_patch_mm': CAL.surface_patch_mm,
    'calibration_surface_ref': CAL.surface_ref,
}


def test_the_calibration_in_force_is_journaled_and_splits_the_lot(tmp_path: Path) -> None:
    state = tmp_path / 'state'
    images, times = sim_images(4)
    params = {'state_dir': str(state), 'image_reliability': 'reliable', **PARAMS}
    with node_in_process(tmp_path, params) as node, cell_client(beside=node) as c:
        c.wait_ready()
        for img, t in zip(images[:2], times[:2], strict=True):
            c.decide(c.image(img, t))
            c.weigh(6.0)
        wait_until(lambda: c.counter('labelled_grasps_total') == 2, WAIT_S, 'two grasps')
        assert all(r.successful for r in c.set_params(calibration_floor_mm=420.0))
        for img, t in zip(images[2:], times[2:], strict=True):
            c.decide(c.image(img, t))
            c.weigh(6.5)
        wait_until(lambda: c.counter('labelled_grasps_total') == 4, WAIT_S, 'four grasps')
        assert node.poll() is None
    node.stop()
    j = Journal(state)
    assert (j.report.calibrations, j.report.unknown_records) == (2, 0)
    j.close()
    sessions = list(JournalLots(state))
    moved = CellCalibration(**{**CAL.to_dict(), 'floor_mm': 420.0})
    assert [s.calibration for s in sessions] == [CAL, moved]
    assert [list(s.times_s) for s in sessions] == [times[:2], times[2:]]
    assert [list(s.weights_g) for s in sessions] == [[6.0, 6.0], [6.5, 6.5]]
    # a restart under the same calibration writes no record: the file's is in force
    with node_in_process(tmp_path, {**params, 'calibration_floor_mm': 420.0}) as node:
        assert node.poll() is None
    node.stop()
    assert Journal(state).report.calibrations == 2
