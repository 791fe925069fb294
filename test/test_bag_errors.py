"""Broken bags and bad inputs give BagError subclasses whose message names the file and problem."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from trendid_ros.bagio import (
    BagDamagedError,
    BagExistsError,
    BagFormatError,
    BagMessageError,
    BagNotFoundError,
    BagTopicError,
    CellTiming,
    TopicConfig,
    read_session,
    write_session,
)
from trendid_ros.bagio.bag_messages import image_mm
from trendid_ros.bagio.layout import TYPESTORE
from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import Session


def small_session(n: int = 5, gap_s: float = 20.0) -> Session:
    rng = np.random.default_rng(0)
    return Session(
        name='small',
        images_mm=rng.uniform(300, 400, (n, 6, 6)).astype(np.float32),
        depths_mm=rng.uniform(10, 50, n),
        weights_g=rng.uniform(1, 20, n),
        times_s=100.0 + gap_s * np.arange(n),
    )


def test_missing_bag(tmp_path: Path) -> None:
    path = tmp_path / 'nope'
    with pytest.raises(BagNotFoundError, match=f'{path}: no such bag'):
        read_session(path)


def test_directory_without_metadata(tmp_path: Path) -> None:
    with pytest.raises(BagDamagedError, match=rf'{tmp_path}: not a rosbag2 bag \(no metadata'):
        read_session(tmp_path)


@pytest.mark.parametrize('keep', [0.5, 0.98, 0.0])
def test_truncated_mcap(tmp_path: Path, keep: float) -> None:
    bag = write_session(small_session(), tmp_path)
    mcap = bag / f'{bag.name}.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagDamagedError, match=f'{bag}: cannot open bag: .*mcap recover'):
        read_session(bag)


@pytest.mark.parametrize(
    ('first', 'last', 'error', 'problem'),
    [
        (0.1, 0.6, BagDamagedError, 'damaged bag: read 0 of the 30 messages its index declares'),
        (0.5, 0.52, BagDamagedError, 'damaged bag: read 24 of the 30 messages'),
        (0.4, 0.45, BagMessageError, 'is not a valid sensor_msgs/msg/Image'),
        (0.28, 0.3, BagDamagedError, 'damaged bag, reading stopped'),  # a size read as huge
        (0.05, 0.9, BagDamagedError, 'cannot open bag'),  # a record size read as huge
    ],
)
def test_zeroed_block_is_detected(
    tmp_path: Path, first: float, last: float, error: type[Exception], problem: str
) -> None:
    """Zeroed blocks (rosbags silently skips chunk records it cannot parse) are all caught."""
    bag = write_session(small_session(n=30), tmp_path)
    mcap = bag / f'{bag.name}.mcap'
    data = bytearray(mcap.read_bytes())
    start, stop = int(first * len(data)), int(last * len(data))
    data[start:stop] = bytes(stop - start)
    mcap.write_bytes(bytes(data))
    with pytest.raises(error, match=f'{bag}: .*{problem}'):
        read_session(bag)


def test_missing_mcap_file(tmp_path: Path) -> None:
    bag = write_session(small_session(), tmp_path)
    (bag / f'{bag.name}.mcap').unlink()
    with pytest.raises(BagDamagedError, match=f'{bag}: cannot open bag: .*missing'):
        read_session(bag)


def test_missing_topic(tmp_path: Path) -> None:
    bag = write_session(small_session(), tmp_path)
    with pytest.raises(BagTopicError, match=f'{bag}: topic /robot/depth is missing'):
        read_session(bag, topics=TopicConfig(executed_depth='/robot/depth'))


def test_wrong_weight_type(tmp_path: Path) -> None:
    bag = write_session(small_session(), tmp_path)
    with pytest.raises(
        BagTopicError,
        match='/scale/weight carries std_msgs/msg/Float64, expected geometry_msgs/msg/Wrench',
    ):
        read_session(bag, topics=TopicConfig(scale_msg_type='wrench'))


def test_bag_without_one_topic(tmp_path: Path) -> None:
    """A bag recorded without the scale: the error lists the topics that are there."""
    path = tmp_path / 'noscale'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection('/depth/image_raw', 'sensor_msgs/msg/Image', typestore=TYPESTORE)
        w.add_connection('/grasp/executed_depth', 'std_msgs/msg/Float64', typestore=TYPESTORE)
    with pytest.raises(
        BagTopicError, match=r"topic /scale/weight is missing .*'/depth/image_raw'"
    ):
        read_session(path)


def test_unsupported_image_encoding(tmp_path: Path) -> None:
    path = tmp_path / 'rgb'
    t = TYPESTORE.types
    msg = t['sensor_msgs/msg/Image'](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id='cam'
        ),
        height=2,
        width=2,
        encoding='rgb8',
        is_bigendian=0,
        step=6,
        data=np.zeros(12, np.uint8),
    )
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/depth/image_raw', 'sensor_msgs/msg/Image', typestore=TYPESTORE)
        w.add_connection('/grasp/executed_depth', 'std_msgs/msg/Float64', typestore=TYPESTORE)
        w.add_connection('/scale/weight', 'std_msgs/msg/Float64', typestore=TYPESTORE)
        w.write(c, 10**9, TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/Image'))
    with pytest.raises(BagMessageError, match=f"{path}: image 1 on /depth/image_raw: .*'rgb8'"):
        read_session(path)


def test_short_image_data_is_refused() -> None:
    t = TYPESTORE.types
    msg = t['sensor_msgs/msg/Image'](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id='cam'
        ),
        height=4,
        width=4,
        encoding='16UC1',
        is_bigendian=0,
        step=8,
        data=np.zeros(20, np.uint8),
    )
    with pytest.raises(BagMessageError, match='image 4x4 16UC1 has step 8 and 20 bytes'):
        image_mm(msg)


def test_writer_never_overwrites(tmp_path: Path) -> None:
    bag = write_session(small_session(), tmp_path)
    with pytest.raises(BagExistsError, match=f'{bag}: exists already'):
        write_session(small_session(), tmp_path)


def test_writer_refuses_grasps_closer_than_the_cycle(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r'session small: grasp 1 comes 2\.000 s after grasp 0'):
        write_session(small_session(gap_s=2.0), tmp_path)
    assert not (tmp_path / 'small').exists()
    write_session(small_session(gap_s=2.0), tmp_path, timing=CellTiming(0.01, 0.5, 1.0))


def test_reserved_fact_keys_are_refused(tmp_path: Path) -> None:
    s = small_session()
    s.facts['latent'] = 'x'
    with pytest.raises(ValueError, match=r"reserved keys \['latent'\]"):
        write_session(s, tmp_path)


@pytest.mark.parametrize(
    ('value', 'message'),
    [
        ('{"mm_per_px": 1.0', 'is not JSON'),
        ('[1.0, 2.0]', 'must be a JSON object, got list'),
        ('{"mm_per_px": -1.0}', 'mm_per_px must be > 0'),
        (
            '{"mm_per_px": 1.0, "focal_px": 500.0}',
            r"unknown calibration field\(s\) \['focal_px'\]",
        ),
        ('{"surface_ref": "mode"}', 'surface_ref must be one of'),
    ],
    ids=['truncated', 'list', 'negative', 'unknown', 'bad_ref'],
)
def test_malformed_calibration_names_the_bag_and_key(
    tmp_path: Path, value: str, message: str
) -> None:
    s = small_session()
    s.calibration = CellCalibration(floor_mm=420.0)
    bag = write_session(s, tmp_path)
    assert read_session(bag).session.calibration == s.calibration
    meta = bag / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    doc['rosbag2_bagfile_information']['custom_data']['calibration'] = value
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagMessageError, match=message) as info:
        read_session(bag)
    assert f"{bag}: custom_data 'calibration'" in str(info.value)


def test_bare_mcap_file_reads_without_facts(tmp_path: Path) -> None:
    """A lone .mcap (no metadata.yaml) still reads; the name comes from the file."""
    bag = write_session(small_session(), tmp_path / 'bags')
    lone = tmp_path / 'lone.mcap'
    shutil.copy(bag / f'{bag.name}.mcap', lone)
    r = read_session(lone)
    assert r.report.paired == 5 and r.session.name == 'lone'


def test_negative_times_are_refused(tmp_path: Path) -> None:
    s = small_session()
    s.times_s -= 1000.0
    with pytest.raises(ValueError, match=r'session small: grasp times must be >= 0 s'):
        write_session(s, tmp_path)


def test_non_cdr_serialisation_is_named_not_taken_for_damage(tmp_path: Path) -> None:
    bag = tmp_path / 'json_bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msgtype in (
            ('/depth/image_raw', 'sensor_msgs/msg/Image'),
            ('/grasp/executed_depth', 'std_msgs/msg/Float64'),
            ('/scale/weight', 'std_msgs/msg/Float64'),
        ):
            conn = writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, serialization_format='json'
            )
            writer.write(conn, 1, b'{"data": 1.0}')
    with pytest.raises(
        BagFormatError, match=f'{bag}: .*/scale/weight \\(json\\).*only CDR'
    ) as info:
        read_session(bag)
    assert 'truncated' not in str(info.value)


def test_ros1_bag_is_named(tmp_path: Path) -> None:
    bag = tmp_path / 'cell.bag'
    bag.write_bytes(b'#ROSBAG V2.0\n' + bytes(64))
    with pytest.raises(BagFormatError, match=f'{bag}: a ROS 1 bag; convert it') as info:
        read_session(bag)
    assert 'truncated' not in str(info.value)
