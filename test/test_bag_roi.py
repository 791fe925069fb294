"""The region of interest in training: `trendid train` crops as the node does (core/roi.py).

A camera's 160 x 120 frames at 1 mm/px with the tray region (64 x 64 at x 40, y 30); the
rest is the floor. Trained on the region, the checkpoint's region is 64 mm and the node with
that crop starts and decides; trained on full frames it would be 120 mm, which the node's
scale check refuses for that crop.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from cell_bags import CELL, FLOOR_MM, CellBag, calibration_file, region, write_cell_bag
from node_harness import BIN, cell_client, log_on_failure, start_node

from trendid_ros.bagio import BagMessageError, read_session
from trendid_ros.bagio.reader import ReadConfig
from trendid_ros.core.model import GraspModel
from trendid_ros.core.roi import Roi, scale_problem
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset

FRAMED = CellBag(camera_hz=0, frame=(120, 160), region_at=(40, 30))
TOPIC_OPTIONS = [
    '--image-topic',
    CELL.image,
    '--executed-depth-topic',
    CELL.executed_depth,
    '--weight-topic',
    CELL.weight,
    '--roi-topic',
    CELL.roi,
]


def _session() -> Session:
    return generate_dataset(SimConfig(seed=79, sessions_per_material=1, grasps_per_session=12))[0]


def _as_16uc1(images: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(images), np.clip(np.rint(images), 1, 65535), np.nan)


def test_the_reader_crops_to_the_roi_option_or_the_bags_roi_topic(tmp_path: Path) -> None:
    s = _session()
    bag = tmp_path / 'framed'
    write_cell_bag(bag, s, FRAMED)
    full = read_session(bag, topics=CELL).session
    assert full.images_mm.shape[1:] == (120, 160)
    assert np.all(full.images_mm[:, 0, :] == FLOOR_MM)
    cropped = read_session(bag, topics=CELL, config=ReadConfig(roi=region(FRAMED, s))).session
    np.testing.assert_array_equal(cropped.images_mm, _as_16uc1(s.images_mm))
    # The region recorded on the bag's roi topic is the node's depth/roi: it overrides the
    # option (here a wrong one) from its first message on.
    topic_bag = tmp_path / 'framed_roi_topic'
    write_cell_bag(topic_bag, s, CellBag(**{**FRAMED.__dict__, 'roi_topic': True}))
    wrong = ReadConfig(roi=Roi(0, 0, 10, 10))
    by_topic = read_session(topic_bag, topics=CELL, config=wrong).session
    np.testing.assert_array_equal(by_topic.images_mm, _as_16uc1(s.images_mm))


def test_a_region_outside_the_frame_names_the_image_and_the_region(tmp_path: Path) -> None:
    bag = tmp_path / 'framed'
    write_cell_bag(bag, _session(), FRAMED)
    with pytest.raises(BagMessageError, match=r'image 1 on .*x 120, y 30, 64 x 64 px.*160 x 120'):
        read_session(bag, topics=CELL, config=ReadConfig(roi=Roi(120, 30, 64, 64)))


@pytest.mark.ros
@pytest.mark.slow
def test_a_model_trained_on_the_crop_runs_in_the_node_with_that_crop(tmp_path: Path) -> None:
    s = _session()
    bags = tmp_path / 'bags'
    write_cell_bag(bags / 'framed', s, FRAMED)
    out = tmp_path / 'cropped.pt'
    done = subprocess.run(
        [
            str(BIN / 'trendid'),
            'train',
            '--bags',
            str(bags),
            '--roi',
            '40,30,64,64',
            '--calibration',
            str(calibration_file(tmp_path)),
            '--out',
            str(out),
            '--quick',
            '--no-progress',
            *TOPIC_OPTIONS,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert '(64 x 64 px images, region 64 mm)' in done.stdout
    region_mm = GraspModel.load(out).config.region_mm
    assert region_mm == 64.0
    assert scale_problem(64, 1.0, region_mm, 0.1) is None  # the node's check of that crop
    assert scale_problem(64, 1.0, 120.0, 0.1) is not None  # a full-frame model's: refused
    params = {
        'model_path': str(out),
        'roi_x': 40,
        'roi_y': 30,
        'roi_width': 64,
        'roi_height': 64,
        'roi_mm_per_px': 1.0,
    }
    frame = np.full((120, 160), FLOOR_MM, np.float32)
    frame[30:94, 40:104] = s.images_mm[0]
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        rows, depth = c.decide(c.image(frame, float(s.times_s[0])))
        assert node.poll() is None and c.counter('rejected_total') == 0
    assert rows.shape[1] == 3 and np.isfinite(depth)
