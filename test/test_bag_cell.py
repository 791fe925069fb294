"""Bags as a real cell records them: other topic names, 32FC1, WrenchStamped, messy cycles."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from trendid_ros.bagio import TopicConfig, read_session
from trendid_ros.bagio.layout import TYPESTORE
from trendid_ros.core.pairing import Reject

T = TYPESTORE.types
G = 9.80665
TOPICS = TopicConfig(
    image='/camera/aligned_depth/image_rect',
    executed_depth='/scara/executed_depth_mm',
    weight='/loadcell/wrench',
    scale_msg_type='wrench',
)
T0 = 1_772_000_000  # s, a 2026 epoch second


def header(t_s: float, frame: str) -> Any:
    ns = round((t_s - T0) * 1e9)
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=T0 + ns // 10**9, nanosec=ns % 10**9),
        frame_id=frame,
    )


def depth_32fc1(t_s: float, metres: np.ndarray, *, big_endian: bool, pad: int) -> Any:
    """A 32FC1 image with `pad` bytes of row padding (step > 4 * width)."""
    h, w = metres.shape
    rows = metres.astype('>f4' if big_endian else '<f4').view(np.uint8).reshape(h, 4 * w)
    data = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1).ravel()
    return T['sensor_msgs/msg/Image'](
        header=header(t_s, 'camera_depth_optical_frame'),
        height=h,
        width=w,
        encoding='32FC1',
        is_bigendian=int(big_endian),
        step=4 * w + pad,
        data=data,
    )


def wrench(t_s: float, grams: float) -> Any:
    v = T['geometry_msgs/msg/Vector3']
    return T['geometry_msgs/msg/WrenchStamped'](
        header=header(t_s, 'loadcell'),
        wrench=T['geometry_msgs/msg/Wrench'](
            force=v(x=0.01, y=-0.02, z=grams / 1000 * G), torque=v(x=0.0, y=0.0, z=0.0)
        ),
    )


def write_bag(path: Path, events: list[tuple[str, float, Any]]) -> None:
    """Record (topic, log time s, message) events in a bag without custom_data."""
    types = {
        TOPICS.image: 'sensor_msgs/msg/Image',
        TOPICS.executed_depth: 'std_msgs/msg/Float64',
        TOPICS.weight: 'geometry_msgs/msg/WrenchStamped',
    }
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, m, typestore=TYPESTORE) for t, m in types.items()}
        for topic, t_s, msg in events:
            raw = TYPESTORE.serialize_cdr(msg, types[topic])
            w.write(conns[topic], T0 * 10**9 + round((t_s - T0) * 1e9), raw)


def test_messy_cell_session(tmp_path: Path) -> None:
    """Every cycle kind of a real cell, with the pairing outcome stated per cycle.

    cycle A (t0 + 0):   image, executed 21.0, weight 12.0            -> grasp
    extra   (t0 + 10):  image, never grasped                         -> unpaired
    cycle B (t0 + 11):  image, executed 30.0, next image C, weight 25.0 -> grasp, B image
    cycle C (t0 + 14):  (image above), executed 15.5, weight 8.0     -> grasp, C's image
            (t0 + 19):  the scale publishes the same weight again    -> duplicate
    cycle D (t0 + 30):  image, weight without executed depth         -> no_depth, unpaired
    cycle E (t0 + 40):  image, executed 44.0 twice, weight 20.0      -> grasp, 44.0 (latest)
    cycle F (t0 + 50):  image, end of bag                            -> unpaired
    """
    rng = np.random.default_rng(0)
    px = [rng.uniform(0.30, 0.40, (5, 4)) for _ in range(7)]
    px[0][0, 0], px[0][1, 1], px[0][2, 2], px[0][3, 3] = np.nan, np.inf, 0.0, -np.inf
    t0 = T0 + 100.0
    img = TOPICS.image
    ex = TOPICS.executed_depth
    wt = TOPICS.weight
    f64 = T['std_msgs/msg/Float64']
    events = [
        (img, t0 + 0.05, depth_32fc1(t0, px[0], big_endian=False, pad=0)),
        (ex, t0 + 1.5, f64(data=21.0)),
        (wt, t0 + 3.0, wrench(t0 + 3.0, 12.0)),
        (img, t0 + 10.05, depth_32fc1(t0 + 10, px[1], big_endian=True, pad=3)),
        (img, t0 + 11.05, depth_32fc1(t0 + 11, px[2], big_endian=False, pad=8)),
        (ex, t0 + 12.5, f64(data=30.0)),
        (img, t0 + 14.05, depth_32fc1(t0 + 14, px[3], big_endian=False, pad=0)),
        (wt, t0 + 14.5, wrench(t0 + 14.5, 25.0)),
        (ex, t0 + 15.5, f64(data=15.5)),
        (wt, t0 + 17.0, wrench(t0 + 17.0, 8.0)),
        (wt, t0 + 19.0, wrench(t0 + 19.0, 8.0)),
        (img, t0 + 30.05, depth_32fc1(t0 + 30, px[4], big_endian=False, pad=0)),
        (wt, t0 + 33.0, wrench(t0 + 33.0, 9.0)),
        (img, t0 + 40.05, depth_32fc1(t0 + 40, px[5], big_endian=False, pad=0)),
        (ex, t0 + 41.0, f64(data=43.0)),
        (ex, t0 + 41.5, f64(data=44.0)),
        (wt, t0 + 43.0, wrench(t0 + 43.0, 20.0)),
        (img, t0 + 50.05, depth_32fc1(t0 + 50, px[6], big_endian=False, pad=0)),
    ]
    path = tmp_path / 'cell_2026-03-10'
    write_bag(path, events)
    r = read_session(path, topics=TOPICS)
    s = r.session
    assert s.name == 'cell_2026-03-10' and s.facts == {} and s.latent is None
    assert s.calibration is None  # a bag without the key (older bags) still loads
    np.testing.assert_array_equal(s.times_s, [t0, t0 + 11, t0 + 14, t0 + 40])
    np.testing.assert_array_equal(s.depths_mm, [21.0, 30.0, 15.5, 44.0])
    np.testing.assert_allclose(s.weights_g, [12.0, 25.0, 8.0, 20.0], rtol=1e-12)
    for got, i in zip(s.images_mm, [0, 2, 3, 5], strict=True):
        want = np.where(np.isfinite(px[i]) & (px[i] > 0), px[i] * 1000, np.nan)
        np.testing.assert_allclose(got, want, rtol=1e-6)  # float32 metres -> mm
    assert np.isnan(s.images_mm[0][[0, 1, 2, 3], [0, 1, 2, 3]]).all()  # NaN, inf, 0, -inf
    assert r.report.paired == 4
    assert r.unpaired_stamps_s == [t0 + 10, t0 + 30, t0 + 50]
    assert r.report.unpaired_images == 3
    assert {k: v for k, v in r.report.rejected.items() if v} == {
        Reject.DUPLICATE: 1,
        Reject.NO_DEPTH: 1,
        Reject.EXECUTED_SUPERSEDED: 1,
    }
    assert [(topic, rej.reason) for topic, rej in r.rejections] == [
        (wt, Reject.DUPLICATE),
        (wt, Reject.NO_DEPTH),
        (ex, Reject.EXECUTED_SUPERSEDED),
    ]
    assert r.message_counts == {img: 7, ex: 5, wt: 6}
    assert '4 labelled grasps, 3 unpaired images' in r.summary()
    assert 'duplicate 1' in r.summary()


def test_image_stamps_going_backwards_are_rejected_and_reported(tmp_path: Path) -> None:
    t0 = T0 + 0.0
    metres = np.full((2, 2), 0.35)
    f64 = T['std_msgs/msg/Float64']
    events = [
        (TOPICS.image, t0 + 0.1, depth_32fc1(t0 + 5.0, metres, big_endian=False, pad=0)),
        (TOPICS.executed_depth, t0 + 1, f64(data=20.0)),
        (TOPICS.weight, t0 + 2, wrench(t0 + 2, 10.0)),
        (TOPICS.image, t0 + 3.1, depth_32fc1(t0 + 3.0, metres, big_endian=False, pad=0)),
        (TOPICS.executed_depth, t0 + 4, f64(data=20.0)),
        (TOPICS.weight, t0 + 5, wrench(t0 + 5, 10.0)),
    ]
    write_bag(tmp_path / 'b', events)
    r = read_session(tmp_path / 'b', topics=TOPICS)
    assert len(r.session) == 1
    assert r.unpaired_stamps_s == [t0 + 3.0]
    assert [rej.reason for _, rej in r.rejections] == [Reject.TIME_BACKWARDS, Reject.DUPLICATE]


def test_mono16_big_endian(tmp_path: Path) -> None:
    mm = np.array([[0, 300], [65535, 1]], dtype='>u2')
    msg = T['sensor_msgs/msg/Image'](
        header=header(T0 + 1.0, 'cam'),
        height=2,
        width=2,
        encoding='mono16',
        is_bigendian=1,
        step=4,
        data=mm.view(np.uint8).ravel(),
    )
    events = [
        (TOPICS.image, T0 + 1.1, msg),
        (TOPICS.executed_depth, T0 + 2.0, T['std_msgs/msg/Float64'](data=12.0)),
        (TOPICS.weight, T0 + 3.0, wrench(T0 + 3.0, 1.0)),
    ]
    write_bag(tmp_path / 'm', events)
    s = read_session(tmp_path / 'm', topics=TOPICS).session
    np.testing.assert_array_equal(s.images_mm[0], [[np.nan, 300.0], [65535.0, 1.0]])


@pytest.mark.parametrize('n_images', [0, 3])
def test_bag_with_no_grasps_reads_as_an_empty_session(tmp_path: Path, n_images: int) -> None:
    events = [
        (TOPICS.image, T0 + i + 0.1, depth_32fc1(T0 + i, np.ones((3, 2)), big_endian=False, pad=0))
        for i in range(n_images)
    ]
    write_bag(tmp_path / 'e', events)
    r = read_session(tmp_path / 'e', topics=TOPICS)
    assert len(r.session) == 0
    assert r.session.images_mm.shape == ((0, 3, 2) if n_images else (0, 0, 0))
    assert r.report.unpaired_images == n_images
