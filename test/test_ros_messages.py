"""Message <-> array conversion: REP-118 depth images, prediction/trend arrays, wrench."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sensor_msgs.msg import Image

from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.ros_messages import InputRejectedError

shapes = st.tuples(st.integers(1, 12), st.integers(1, 12))


def _raw_image(arr: np.ndarray, encoding: str, pad: int, big: bool) -> Image:
    h, w = arr.shape
    dtype = arr.dtype.newbyteorder('>' if big else '<')
    rows = np.zeros((h, arr.itemsize * w + pad), np.uint8)
    rows[:, : arr.itemsize * w] = arr.astype(dtype).view(np.uint8).reshape(h, -1)
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=int(big), step=rows.shape[1])
    msg.data = rows.tobytes()
    return msg


@settings(max_examples=60, deadline=None)
@given(
    arr=hnp.arrays(np.uint16, shapes),
    pad=st.integers(0, 5),
    big=st.booleans(),
)
def test_16uc1_is_mm_with_zero_invalid(arr: np.ndarray, pad: int, big: bool) -> None:
    mm = ros_messages.image_to_mm(_raw_image(arr, '16UC1', pad, big))
    assert mm.dtype == np.float32 and mm.shape == arr.shape
    np.testing.assert_array_equal(np.isnan(mm), arr == 0)
    np.testing.assert_array_equal(mm[arr != 0], arr[arr != 0].astype(np.float32))


@settings(max_examples=60, deadline=None)
@given(
    arr=hnp.arrays(np.float32, shapes, elements=st.floats(width=32, allow_subnormal=False)),
    pad=st.integers(0, 5),
    big=st.booleans(),
)
def test_32fc1_is_metres_with_nonfinite_invalid(arr: np.ndarray, pad: int, big: bool) -> None:
    mm = ros_messages.image_to_mm(_raw_image(arr, '32FC1', pad, big))
    with np.errstate(invalid='ignore', over='ignore'):
        valid = np.isfinite(arr) & (arr > 0)
        expect = arr * np.float32(1000.0)
    np.testing.assert_array_equal(np.isnan(mm), ~valid | ~np.isfinite(expect))
    ok = valid & np.isfinite(expect)
    np.testing.assert_array_equal(mm[ok], expect[ok])


@settings(max_examples=40, deadline=None)
@given(
    arr=hnp.arrays(
        np.float32,
        shapes,
        elements=st.one_of(st.just(math.nan), st.floats(1.0, 60000.0, width=32)),
    ),
)
def test_round_trip_through_both_encodings(arr: np.ndarray) -> None:
    back16 = ros_messages.image_to_mm(ros_messages.mm_to_image(arr, '16UC1'))
    np.testing.assert_array_equal(np.isnan(back16), np.isnan(arr))
    assert np.nanmax(np.abs(back16 - arr), initial=0.0) <= 0.5
    back32 = ros_messages.image_to_mm(ros_messages.mm_to_image(arr, '32FC1'))
    np.testing.assert_array_equal(np.isnan(back32), np.isnan(arr))
    np.testing.assert_allclose(back32, arr, rtol=1e-6)


@pytest.mark.parametrize(
    ('change', 'reason'),
    [
        ({'encoding': 'mono8'}, 'image_encoding'),
        ({'encoding': 'rgb8'}, 'image_encoding'),
        ({'encoding': ''}, 'image_encoding'),
        ({'step': 7}, 'image_size'),
        ({'height': 5}, 'image_size'),
        ({'data': b'\x01\x00' * 3}, 'image_size'),
        ({'height': 0, 'data': b''}, 'image_empty'),
        ({'width': 0, 'step': 0, 'data': b''}, 'image_empty'),
    ],
)
def test_unreadable_images_are_rejected_by_reason(change: dict, reason: str) -> None:
    msg = ros_messages.mm_to_image(np.full((4, 4), 500.0, np.float32))
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(InputRejectedError) as e:
        ros_messages.image_to_mm(msg)
    assert e.value.reason == reason


def test_prediction_and_trend_layouts_round_trip() -> None:
    d = np.linspace(10, 50, 7)
    msg = ros_messages.prediction_to_msg(d, d * 0.2, d * 0 + 0.5)
    assert [x.label for x in msg.layout.dim] == ['candidate', 'depth_mm,mean_g,std_g']
    assert [x.size for x in msg.layout.dim] == [7, 3]
    rows = ros_messages.prediction_from_msg(msg)
    np.testing.assert_array_equal(rows, np.stack([d, d * 0.2, d * 0 + 0.5], 1))
    t = ros_messages.trend_to_msg(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]))
    assert [x.label for x in t.layout.dim] == ['z,z_dot', 'dim']
    assert [x.size for x in t.layout.dim] == [2, 3]
    assert list(t.data) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    np.testing.assert_array_equal(ros_messages.trend_from_msg(t), [[1, 2, 3], [4, 5, 6]])
    with pytest.raises(ValueError, match='labels'):
        ros_messages.trend_from_msg(msg)


@given(st.floats(0.0, 1e5), st.floats(0.0, 4e9))
def test_wrench_grams_and_stamps(grams: float, t_s: float) -> None:
    assert ros_messages.wrench_to_g(ros_messages.g_to_wrench(grams)) == pytest.approx(
        grams, rel=1e-12
    )
    assert ros_messages.stamp_to_s(ros_messages.s_to_stamp(t_s)) == pytest.approx(t_s, abs=1e-6)


def test_newton_is_about_102_grams() -> None:
    w = ros_messages.g_to_wrench(0.0)
    w.wrench.force.z = 1.0
    assert ros_messages.wrench_to_g(w) == pytest.approx(101.97, abs=0.01)
