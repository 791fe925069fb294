"""Write a session, read it back: every message type, values and bytes, with three readers."""

from __future__ import annotations

import json
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from trendid_ros.bagio import CellTiming, TopicConfig, read_session, write_session
from trendid_ros.bagio.layout import STANDARD_GRAVITY, TYPESTORE
from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import Session

N, H, W = 12, 9, 7


def hand_session(seed: int = 0, n: int = N) -> Session:
    """Random session with edge pixels: NaN, sub-mm, 0.4 mm (clips to 1), > 65535 mm."""
    rng = np.random.default_rng(seed)
    images = rng.uniform(150.0, 900.0, (n, H, W)).astype(np.float32)
    images[rng.random((n, H, W)) < 0.1] = np.nan
    images[0, 0, :4] = [np.nan, 0.4, 70000.0, 123.5]
    return Session(
        name=f'hand_{seed}',
        images_mm=images,
        depths_mm=rng.uniform(10.0, 50.0, n),
        weights_g=rng.uniform(0.0, 40.0, n),
        times_s=1.7e9 + np.cumsum(rng.uniform(15.0, 60.0, n)),
        facts={'factory': 'f2', 'material': 'chili', 'date': '2026-03-02'},
        latent=rng.normal(size=(n, 3)),
        expected_g=rng.uniform(0.0, 40.0, n),
        calibration=CellCalibration(
            mm_per_px=float(rng.uniform(0.2, 2.0)),
            floor_mm=float(rng.uniform(300.0, 900.0)),
            footprint_length_mm=31.7,
            footprint_width_mm=0.1 + 1 / 3,
            footprint_angle_deg=-17.25,
            surface_patch_mm=4.5,
            surface_ref='median',
        ),
    )


def expected_16uc1(images: np.ndarray) -> np.ndarray:
    """What 16UC1 keeps: nearest mm clipped to [1, 65535], NaN stays NaN."""
    return np.where(np.isnan(images), np.nan, np.clip(np.rint(images), 1, 65535))


@pytest.mark.parametrize(
    'topics',
    [
        TopicConfig(),
        TopicConfig(image_encoding='32FC1'),
        TopicConfig(scale_msg_type='wrench'),
        TopicConfig(image='/cam/depth', executed_depth='/robot/depth', weight='/loadcell'),
    ],
    ids=['16UC1-float64', '32FC1', 'wrench', 'renamed'],
)
def test_session_round_trip(tmp_path: Path, topics: TopicConfig) -> None:
    s = hand_session()
    bag = write_session(s, tmp_path, topics=topics)
    r = read_session(bag, topics=topics)
    got = r.session
    assert r.report.paired == N and r.report.unpaired_images == 0
    assert not r.rejections and r.unpaired_stamps_s == []
    assert r.message_counts == {topics.image: N, topics.executed_depth: N, topics.weight: N}
    assert got.name == s.name and got.facts == s.facts
    assert got.calibration == s.calibration  # every float exactly (JSON keeps repr digits)
    np.testing.assert_array_equal(got.times_s, s.times_s)  # exact through integer ns
    np.testing.assert_array_equal(got.depths_mm, s.depths_mm)
    np.testing.assert_array_equal(got.latent, s.latent)
    np.testing.assert_array_equal(got.expected_g, s.expected_g)
    if topics.scale_msg_type == 'wrench':
        np.testing.assert_allclose(got.weights_g, s.weights_g, rtol=1e-12, atol=1e-12)
    else:
        np.testing.assert_array_equal(got.weights_g, s.weights_g)
    assert got.images_mm.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(got.images_mm), np.isnan(s.images_mm))
    if topics.image_encoding == '16UC1':
        np.testing.assert_array_equal(got.images_mm, expected_16uc1(s.images_mm))
        valid = np.isfinite(s.images_mm) & (s.images_mm >= 1) & (s.images_mm <= 65535)
        assert np.max(np.abs(got.images_mm - s.images_mm)[valid]) <= 0.5  # 1 mm quantisation
    else:
        np.testing.assert_allclose(got.images_mm, s.images_mm, rtol=2e-7)  # float32 m <-> mm


def test_payload_bytes_and_header_fields(tmp_path: Path) -> None:
    """Each raw CDR payload equals an independently built Jazzy message, logged in cycle order."""
    s = hand_session(1)
    timing = CellTiming()
    topics = TopicConfig(scale_msg_type='wrench')
    bag = write_session(s, tmp_path, topics=topics, timing=timing)
    types = TYPESTORE.types
    msgs = []
    with Reader(bag) as reader:
        for conn, t_ns, raw in reader.messages():
            msgs.append((conn.topic, t_ns, raw))
    assert [m[0] for m in msgs] == [topics.image, topics.executed_depth, topics.weight] * N
    for i in range(N):
        (_, t_img, raw_img), (_, t_exe, raw_exe), (_, t_w, raw_w) = msgs[3 * i : 3 * i + 3]
        t = round(Fraction(s.times_s[i]) * 10**9)  # exact ns of the float
        assert abs(t_img - t - timing.image_latency_s * 1e9) <= 1
        assert abs(t_exe - t - timing.executed_delay_s * 1e9) <= 1
        assert abs(t_w - t - timing.weight_delay_s * 1e9) <= 1
        img = TYPESTORE.deserialize_cdr(raw_img, 'sensor_msgs/msg/Image')
        assert abs(img.header.stamp.sec * 10**9 + img.header.stamp.nanosec - t) <= 1
        pixels = np.nan_to_num(expected_16uc1(s.images_mm[i]), nan=0).astype('<u2')
        stamp = types['builtin_interfaces/msg/Time'](
            sec=img.header.stamp.sec, nanosec=img.header.stamp.nanosec
        )
        want = types['sensor_msgs/msg/Image'](
            header=types['std_msgs/msg/Header'](stamp=stamp, frame_id='depth_camera'),
            height=H,
            width=W,
            encoding='16UC1',
            is_bigendian=0,
            step=2 * W,
            data=np.frombuffer(pixels.tobytes(), np.uint8),
        )
        assert bytes(raw_img) == bytes(TYPESTORE.serialize_cdr(want, 'sensor_msgs/msg/Image'))
        want_depth = types['std_msgs/msg/Float64'](data=float(s.depths_mm[i]))
        assert bytes(raw_exe) == bytes(TYPESTORE.serialize_cdr(want_depth, 'std_msgs/msg/Float64'))
        wrench = TYPESTORE.deserialize_cdr(raw_w, 'geometry_msgs/msg/WrenchStamped')
        assert wrench.header.frame_id == 'scale'
        assert wrench.wrench.force.z == pytest.approx(s.weights_g[i] * STANDARD_GRAVITY / 1000)
        assert bytes(TYPESTORE.serialize_cdr(wrench, 'geometry_msgs/msg/WrenchStamped')) == bytes(
            raw_w
        )


def test_custom_data_holds_facts_and_truth(tmp_path: Path) -> None:
    s = hand_session(2)
    bag = write_session(s, tmp_path)
    with Reader(bag) as reader:
        custom = reader.storage.metadata.custom
    assert custom is not None
    assert {k: custom[k] for k in s.facts} == s.facts
    assert custom['session'] == s.name
    assert np.array_equal(np.array(json.loads(custom['latent'])), s.latent)
    assert np.array_equal(np.array(json.loads(custom['expected_g'])), s.expected_g)
    assert s.calibration is not None
    assert json.loads(custom['calibration']) == s.calibration.to_dict()


def test_mcap_library_reads_the_bag(tmp_path: Path) -> None:
    """The `mcap` reference reader sees ros2 profile, Jazzy schemas, channels, QoS, counts."""
    bag = write_session(hand_session(3), tmp_path, topics=TopicConfig(scale_msg_type='wrench'))
    with (bag / f'{bag.name}.mcap').open('rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {
            'sensor_msgs/msg/Image',
            'std_msgs/msg/Float64',
            'geometry_msgs/msg/WrenchStamped',
        }
        assert all(s.encoding == 'ros2msg' for s in schemas.values())
        assert 'string encoding' in schemas['sensor_msgs/msg/Image'].data.decode()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {'/depth/image_raw', '/grasp/executed_depth', '/scale/weight'}
        assert all(c.message_encoding == 'cdr' for c in channels.values())
        assert 'best_effort' in channels['/depth/image_raw'].metadata['offered_qos_profiles']
        assert 'reliable' in channels['/scale/weight'].metadata['offered_qos_profiles']
        counts = summary.statistics.channel_message_counts
        assert {channels[t].id: N for t in channels} == counts
        seen = [ch.topic for _, ch, _ in reader.iter_messages(log_time_order=True)]
        assert len(seen) == 3 * N
        assert seen[:3] == ['/depth/image_raw', '/grasp/executed_depth', '/scale/weight']
        assert [m.name for m in reader.iter_metadata()] == ['rosbag2']


def test_anyreader_decodes_independently(tmp_path: Path) -> None:
    """rosbags' AnyReader, with the definitions stored in the bag, decodes every message."""
    s = hand_session(4)
    bag = write_session(s, tmp_path)
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            '/depth/image_raw': 'sensor_msgs/msg/Image',
            '/grasp/executed_depth': 'std_msgs/msg/Float64',
            '/scale/weight': 'std_msgs/msg/Float64',
        }
        by_topic: dict[str, list[object]] = {}
        for conn, _, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    weights = [m.data for m in by_topic['/scale/weight']]  # type: ignore[attr-defined]
    depths = [m.data for m in by_topic['/grasp/executed_depth']]  # type: ignore[attr-defined]
    assert weights == list(s.weights_g) and depths == list(s.depths_mm)
    img = by_topic['/depth/image_raw'][0]
    pixels = np.frombuffer(bytes(img.data), '<u2').reshape(H, W)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(pixels, np.nan_to_num(expected_16uc1(s.images_mm[0]), nan=0))


def test_stock_jazzy_type_support_reads_the_payloads(tmp_path: Path) -> None:
    """rclpy's own (C) deserializers and the installed Jazzy type hashes agree with the bag."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float64

    s = hand_session(5)
    bag = write_session(s, tmp_path)
    share = Path(sys.prefix) / 'share'
    with Reader(bag) as reader:
        for conn in reader.connections:
            pkg, _, name = conn.msgtype.split('/')
            hashes = json.loads((share / pkg / 'msg' / f'{name}.json').read_text())['type_hashes']
            assert conn.digest == hashes[0]['hash_string'], conn.msgtype
        raws = [(c.topic, raw) for c, _, raw in reader.messages()]
    img = deserialize_message(raws[0][1], Image)
    assert (img.encoding, img.height, img.width, img.step) == ('16UC1', H, W, 2 * W)
    pixels = np.frombuffer(bytes(img.data), '<u2').reshape(H, W)
    np.testing.assert_array_equal(pixels, np.nan_to_num(expected_16uc1(s.images_mm[0]), nan=0))
    assert deserialize_message(raws[1][1], Float64).data == s.depths_mm[0]
    assert deserialize_message(raws[2][1], Float64).data == s.weights_g[0]


def test_same_session_same_bytes(tmp_path: Path) -> None:
    """The writer is deterministic: metadata.yaml and the .mcap are byte-identical."""
    a = write_session(hand_session(6), tmp_path / 'a')
    b = write_session(hand_session(6), tmp_path / 'b')
    for name in ('metadata.yaml', f'{a.name}.mcap'):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    c = write_session(hand_session(7), tmp_path / 'c')
    assert (a / f'{a.name}.mcap').read_bytes() != (c / f'{c.name}.mcap').read_bytes()


def test_metadata_is_what_rosbag2_jazzy_writes(tmp_path: Path) -> None:
    """ros_distro jazzy, offered QoS per topic, RIHS01 hashes of the installed messages."""
    from ruamel.yaml import YAML

    topics = TopicConfig(scale_msg_type='wrench')
    bag = write_session(hand_session(), tmp_path, topics=topics)
    meta = YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy' and info['version'] == 9
    offered = {'/depth/image_raw': ('best_effort', 5)}
    share = Path(sys.prefix) / 'share'  # rosidl's type descriptions of the installed messages
    for entry in info['topics_with_message_count']:
        topic = entry['topic_metadata']
        pkg, kind, name = topic['type'].split('/')
        desc = json.loads((share / pkg / kind / f'{name}.json').read_text())
        hashes = {h['type_name']: h['hash_string'] for h in desc['type_hashes']}
        assert topic['type_description_hash'] == hashes[topic['type']].strip()
        assert topic['type_description_hash'].startswith('RIHS01_')
        assert topic['serialization_format'] == 'cdr'
        (qos,) = topic['offered_qos_profiles']
        reliability, depth = offered.get(topic['name'], ('reliable', 10))
        assert (qos['reliability'], qos['depth'], qos['history']) == (
            reliability,
            depth,
            'keep_last',
        )
        assert qos['durability'] == 'volatile'
        assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}  # infinite
    # The MCAP file's own copy (what rosbag2 reads when given the bare file) says the same,
    # and each channel carries its QoS and type hash as rosbag2_storage_mcap writes them.
    hashes = {
        e['topic_metadata']['name']: e['topic_metadata']['type_description_hash']
        for e in info['topics_with_message_count']
    }
    with open(bag / f'{bag.name}.mcap', 'rb') as f:
        reader = make_reader(f)
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        channels = reader.get_summary().channels.values()  # type: ignore[union-attr]
    (record,) = records
    assert YAML(typ='safe').load(record.metadata['serialized_metadata'])['ros_distro'] == 'jazzy'
    assert {c.topic: c.metadata['topic_type_hash'] for c in channels} == hashes
    for c in channels:
        (qos,) = YAML(typ='safe').load(c.metadata['offered_qos_profiles'])
        assert qos['reliability'] == offered.get(c.topic, ('reliable', 10))[0]
    assert read_session(bag, topics=topics).report.paired == N  # rosbags reads them back
