"""trendid_interfaces: rosidl's build and rosbags' types from the same .msg files agree."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from trendid_interfaces.msg import (
    GraspPrediction,
    LotChange,
    LotRecord,
    LotStart,
    PackStatus,
    TrendState,
)

from trendid_ros.bagio.layout import (
    GRASP_PREDICTION_TYPE,
    INTERFACES_PACKAGE,
    LOT_CHANGE_TYPE,
    LOT_RECORD_TYPE,
    LOT_START_TYPE,
    PACK_STATUS_TYPE,
    TREND_STATE_TYPE,
    TYPESTORE,
    interface_msg_dir,
)

T = TYPESTORE.types
STAMP = {'sec': 1_767_000_123, 'nanosec': 456_789_012}
FRAME = 'depth_camera'
RNG = np.random.default_rng(7)
DEPTHS = np.linspace(0.010, 0.050, 9)  # m
FIELDS: dict[str, dict[str, Any]] = {
    GRASP_PREDICTION_TYPE: {
        'depths_m': DEPTHS,
        'mean_kg': RNG.uniform(0.005, 0.040, 9),
        'std_kg': RNG.uniform(0.001, 0.004, 9),
        'p_in_tolerance': RNG.uniform(0.0, 1.0, 9),
        'target_kg': 0.020,
        'tolerance_kg': 0.002,
        'chosen_depth_m': float(DEPTHS[4]),
        'chosen_index': 4,
    },
    TREND_STATE_TYPE: {
        'z': RNG.normal(size=3),
        'z_dot': RNG.normal(size=3),
        'covariance': np.eye(6).ravel() * 0.3,
        'grasps_in_window': 10,
        'grasps_in_lot': 37,
    },
    LOT_CHANGE_TYPE: {
        'reason': LotChange.REASON_DETECTED,
        'score': 12.5,
        'grasps_in_lot': 37,
        'onset': 3,
        'ended_lot': '/cell1/grasp_weight_predictor:1767225600.250000',
        'component': 'population',
        'lot_changes': 4,
    },
    LOT_RECORD_TYPE: {
        'format_version': LotRecord.FORMAT_VERSION,
        'lot_id': 'cell2:1767000100.250000',
        'material': 'rice',
        'batch': 'R-2026-12-16-A',
        'cell': 'cell2',
        'model_fingerprint': 'ab' * 32,
        't_start_s': 1_767_000_100.25,
        't_end_s': 1_767_000_123.456789012,
        'grasps': 23,
        'start_state': RNG.normal(size=4),
        'final_state': RNG.normal(size=4),
        'final_covariance': np.eye(4).ravel() * 0.2,
    },
    LOT_START_TYPE: {'material': 'green_onion', 'batch': 'GO-2026-12-16-A'},
    PACK_STATUS_TYPE: {
        'event': PackStatus.EVENT_DONE,
        'pack_id': 2**40 + 3,
        'grasp': 2,
        'max_topups': 2,
        'weight': 0.00613,
        'aim': 0.0,
        'reason': PackStatus.REASON_MAX_TOPUPS,
        'nominal': 0.006,
        'tolerable_negative_error': 0.0006,
    },
}
RCLPY = {
    GRASP_PREDICTION_TYPE: GraspPrediction,
    TREND_STATE_TYPE: TrendState,
    LOT_CHANGE_TYPE: LotChange,
    LOT_RECORD_TYPE: LotRecord,
    LOT_START_TYPE: LotStart,
    PACK_STATUS_TYPE: PackStatus,
}


def rosbags_msg(msgtype: str, fields: dict[str, Any] | None = None) -> Any:
    header = T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](**STAMP), frame_id=FRAME
    )
    return T[msgtype](header=header, **(FIELDS[msgtype] if fields is None else fields))


def padding_superset(msgtype: str) -> set[int]:
    """Offsets that may be CDR alignment padding: the zero bytes of a probe message of the
    same shape whose every value has no zero byte (so only padding, lengths and NULs remain)."""
    probe = {
        k: (
            np.full(v.shape, -1.1)
            if isinstance(v, np.ndarray)
            else -1.1
            if isinstance(v, float)
            else 0xFFFFFFFF
            if isinstance(v, int)
            else 'x' * len(v)
        )
        for k, v in FIELDS[msgtype].items()
    }
    raw = bytes(TYPESTORE.serialize_cdr(rosbags_msg(msgtype, probe), msgtype))
    return {i for i, b in enumerate(raw) if b == 0}


def rclpy_msg(msgtype: str) -> Any:
    msg = RCLPY[msgtype]()
    msg.header.stamp.sec, msg.header.stamp.nanosec = STAMP['sec'], STAMP['nanosec']
    msg.header.frame_id = FRAME
    for name, value in FIELDS[msgtype].items():
        setattr(msg, name, value.tolist() if isinstance(value, np.ndarray) else value)
    return msg


def assert_same(rb: Any, rc: Any, msgtype: str) -> None:
    """A rosbags message and an rclpy one hold the same header and fields, exactly."""
    assert (rb.header.stamp.sec, rb.header.stamp.nanosec) == (
        rc.header.stamp.sec,
        rc.header.stamp.nanosec,
    )
    assert rb.header.frame_id == rc.header.frame_id
    for name in FIELDS[msgtype]:
        a, b = getattr(rb, name), getattr(rc, name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, np.asarray(b)), name
        else:
            assert a == b, name


def test_rosbags_reads_the_package_sources() -> None:
    here = Path(__file__).resolve().parents[1] / 'msg_schemas' / INTERFACES_PACKAGE / 'msg'
    assert interface_msg_dir() == here
    assert sorted(p.stem for p in here.glob('*.msg')) == sorted(t.split('/')[-1] for t in RCLPY)
    assert T[LOT_CHANGE_TYPE].REASON_ANNOUNCED == LotChange.REASON_ANNOUNCED == 'announced'


@pytest.mark.parametrize('msgtype', list(RCLPY))
def test_cdr_bytes_equal_both_ways(msgtype: str) -> None:
    """rclpy (rosidl's generated typesupport, Fast CDR) and rosbags write the same CDR bytes.

    Fast CDR leaves alignment padding uninitialised (stock sensor_msgs/Image shows it too), so
    the bytes are compared at every offset but padding; padding is zero in rosbags' output.
    """
    raw_rclpy = serialize_message(rclpy_msg(msgtype))
    raw_rosbags = bytes(TYPESTORE.serialize_cdr(rosbags_msg(msgtype), msgtype))
    assert len(raw_rclpy) == len(raw_rosbags)
    differ = {i for i, (a, b) in enumerate(zip(raw_rclpy, raw_rosbags, strict=True)) if a != b}
    assert differ <= padding_superset(msgtype), sorted(differ)
    assert all(raw_rosbags[i] == 0 for i in differ)
    # Each side decodes the other's bytes to the same message.
    decoded = TYPESTORE.deserialize_cdr(raw_rclpy, msgtype)
    assert_same(decoded, rclpy_msg(msgtype), msgtype)
    assert bytes(TYPESTORE.serialize_cdr(decoded, msgtype)) == raw_rosbags
    assert deserialize_message(raw_rosbags, RCLPY[msgtype]) == rclpy_msg(msgtype)
    assert deserialize_message(raw_rclpy, RCLPY[msgtype]) == rclpy_msg(msgtype)


@pytest.mark.parametrize('msgtype', list(RCLPY))
def test_type_hashes_equal_rosidl(msgtype: str) -> None:
    """rosbags' RIHS01 hash (what a bag records) equals rosidl's for the installed package."""
    name = msgtype.split('/')[-1]
    desc = Path(sys.prefix) / 'share' / INTERFACES_PACKAGE / 'msg' / f'{name}.json'
    hashes = json.loads(desc.read_text())['type_hashes']
    want = next(h['hash_string'] for h in hashes if h['type_name'] == msgtype)
    assert TYPESTORE.hash_rihs01(msgtype) == want


def test_bag_round_trip(tmp_path: Path) -> None:
    """Each type in an MCAP bag reads back equal, and rclpy decodes the stored bytes."""
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for i, msgtype in enumerate(RCLPY):
            conn = w.add_connection(f'/t{i}', msgtype, typestore=TYPESTORE)
            w.write(conn, 10**9 + i, TYPESTORE.serialize_cdr(rosbags_msg(msgtype), msgtype))
    with Reader(bag) as reader:
        got = [(c.msgtype, bytes(raw)) for c, _, raw in reader.messages()]
        hashes = {c.msgtype: c.digest for c in reader.connections}
    assert [g[0] for g in got] == list(RCLPY)
    for msgtype, raw in got:
        assert_same(TYPESTORE.deserialize_cdr(raw, msgtype), rclpy_msg(msgtype), msgtype)
        assert deserialize_message(raw, RCLPY[msgtype]) == rclpy_msg(msgtype)
        assert hashes[msgtype] == TYPESTORE.hash_rihs01(msgtype)


def test_fresh_interpreter_imports_and_serialises() -> None:
    """A new `.venv/bin/python` (the wheels' bootstrap re-exec, no inherited library path)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ('LD_LIBRARY_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'AMENT_PREFIX_PATH')
    }
    code = (
        'from rclpy.serialization import serialize_message\n'
        'from trendid_interfaces.msg import GraspPrediction\n'
        'm = GraspPrediction(depths_m=[0.02], mean_kg=[0.01], std_kg=[0.001],\n'
        '                    p_in_tolerance=[0.5], chosen_depth_m=0.02, chosen_index=0)\n'
        'print(serialize_message(m).hex())\n'
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, timeout=120, env=env
    )
    assert result.returncode == 0, result.stderr
    got = TYPESTORE.deserialize_cdr(bytes.fromhex(result.stdout.strip()), GRASP_PREDICTION_TYPE)
    assert got.depths_m.tolist() == [0.02] and got.p_in_tolerance.tolist() == [0.5]
    assert (got.chosen_depth_m, got.chosen_index) == (0.02, 0)
