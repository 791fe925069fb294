"""The region of interest of a camera frame: the crop, the refusals, the scale check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trendid_ros.core.model import ModelConfig
from trendid_ros.core.model.errors import ModelConfigError
from trendid_ros.core.model.train_data import region_mm
from trendid_ros.core.roi import Roi, RoiError, crop, scale_problem
from trendid_ros.core.session import Session
from trendid_ros.nodes.params import NodeParams, problems

FRAME = np.arange(480 * 640, dtype=np.float32).reshape(480, 640)


def test_crop_takes_exactly_the_region_and_zero_sizes_reach_the_edge() -> None:
    np.testing.assert_array_equal(crop(FRAME, Roi(100, 50, 64, 32)), FRAME[50:82, 100:164])
    np.testing.assert_array_equal(crop(FRAME, Roi()), FRAME)
    np.testing.assert_array_equal(crop(FRAME, Roi(600, 400)), FRAME[400:, 600:])
    np.testing.assert_array_equal(crop(FRAME, Roi(576, 416, 64, 64)), FRAME[416:, 576:])


@pytest.mark.parametrize(
    'roi',
    [Roi(577, 0, 64, 64), Roi(0, 417, 64, 64), Roi(640, 0), Roi(0, 480), Roi(-1, 0, 8, 8)],
)
def test_a_region_not_inside_the_frame_is_refused_not_clipped(roi: Roi) -> None:
    with pytest.raises(RoiError, match=r'640 x 480 frame|negative'):
        crop(FRAME, roi)


def test_scale_matches_within_the_tolerance_and_unknowns_are_not_checked() -> None:
    assert scale_problem(64, 1.0, 64.0, 0.2) is None
    assert scale_problem(76, 1.0, 64.0, 0.2) is None  # +18.75 %
    assert scale_problem(52, 1.0, 64.0, 0.2) is None  # -18.75 %
    why = scale_problem(128, 1.0, 64.0, 0.2)
    assert why is not None and '128 mm' in why and '64 mm' in why and 'about 64 px' in why
    assert scale_problem(64, 2.0, 64.0, 0.2) is not None  # 128 mm
    assert scale_problem(32, 2.0, 64.0, 0.2) is None
    assert scale_problem(500, 0.0, 64.0, 0.2) is None  # camera scale unknown
    assert scale_problem(500, 1.0, 0.0, 0.2) is None  # model's region unknown


def test_params_refuse_a_sized_region_of_the_wrong_scale() -> None:
    p = NodeParams().replace(roi_x=100, roi_y=50, roi_width=64, roi_height=64, roi_mm_per_px=1.0)
    assert problems(p, (10.0, 50.0), 64.0) == {}
    assert problems(p, (10.0, 50.0), 0.0) == {}  # an older model: not checked
    bad = problems(p.replace(roi_width=200, roi_height=150), (10.0, 50.0), 64.0)
    assert 'trained on 64 mm regions' in bad['roi_width']
    assert problems(p.replace(roi_width=0), (10.0, 50.0), 64.0) == {}  # checked per image
    assert 'roi_mm_per_px' in problems(p.replace(roi_mm_per_px=-1.0))
    assert 'roi_width' in problems(p.replace(roi_width=-5))


def _session(px: int, facts: dict[str, str]) -> Session:
    n = 2
    return Session(
        'x', np.zeros((n, px, px + 8), np.float32), np.ones(n), np.ones(n), np.arange(n), facts
    )


def test_training_records_the_region_size_from_the_facts() -> None:
    assert region_mm([_session(64, {'mm_per_px': '1.0'})] * 2, 0.0) == 64.0
    assert region_mm([_session(48, {'mm_per_px': '0.5'})], 0.0) == 24.0
    mixed = [_session(64, {'mm_per_px': '1.0'}), _session(64, {'mm_per_px': '2.0'})]
    assert region_mm(mixed, 0.0) == 0.0
    assert region_mm([_session(64, {})], 7.0) == 7.0
    assert region_mm([_session(64, {'mm_per_px': 'abc'})], 0.0) == 0.0


def test_checkpoints_without_the_region_read_as_unknown() -> None:
    raw = ModelConfig().to_dict()
    del raw['region_mm']
    assert ModelConfig.from_dict(raw).region_mm == 0.0
    assert ModelConfig.from_dict(ModelConfig(region_mm=64.0).to_dict()).region_mm == 64.0
    with pytest.raises(ModelConfigError, match='region_mm'):
        ModelConfig(region_mm=math.nan)
