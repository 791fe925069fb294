"""A cell peer on Eclipse Cyclone DDS (no ROS): drives grasp_weight_node over plain DDS.

Usage: ``cyclone_peer.py IMAGE.npy`` with ``CYCLONEDDS_URI`` (loopback) and ``ROS_DOMAIN_ID``
set. It matches the node's 9 endpoints (ROS 2 topics ``rt/...``, the reset service's
``rq/...Request`` / ``rr/...Reply``), publishes the 16UC1 depth image until a prediction
comes back, reports the chosen depth as executed and a weight (the node updates its Trend),
calls ``reset_trend`` and prints one JSON line of what it saw.

The IDL types below are the ROS 2 messages' wire format (XCDR1, final structs) under the
names rosidl gives them on DDS (``pkg::msg::dds_::Name_``).
"""

# No `from __future__ import annotations`: cyclonedds resolves the field types at run time.
import json
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

NODE = 'grasp_weight_predictor'
MATCH_TIMEOUT_S = 40.0
ANSWER_TIMEOUT_S = 30.0
WEIGHT_G = 7.5


@dataclass
@final
class Time(IdlStruct, typename='builtin_interfaces::msg::dds_::Time_'):
    sec: int32
    nanosec: uint32


@dataclass
@final
class Header(IdlStruct, typename='std_msgs::msg::dds_::Header_'):
    stamp: Time
    frame_id: str


@dataclass
@final
class Image(IdlStruct, typename='sensor_msgs::msg::dds_::Image_'):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
@final
class Float64(IdlStruct, typename='std_msgs::msg::dds_::Float64_'):
    data: float64


@dataclass
@final
class MultiArrayDimension(IdlStruct, typename='std_msgs::msg::dds_::MultiArrayDimension_'):
    label: str
    size: uint32
    stride: uint32


@dataclass
@final
class MultiArrayLayout(IdlStruct, typename='std_msgs::msg::dds_::MultiArrayLayout_'):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
@final
class Float64MultiArray(IdlStruct, typename='std_msgs::msg::dds_::Float64MultiArray_'):
    layout: MultiArrayLayout
    data: sequence[float64]


@dataclass
@final
class KeyValue(IdlStruct, typename='diagnostic_msgs::msg::dds_::KeyValue_'):
    key: str
    value: str


@dataclass
@final
class DiagnosticStatus(IdlStruct, typename='diagnostic_msgs::msg::dds_::DiagnosticStatus_'):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
@final
class DiagnosticArray(IdlStruct, typename='diagnostic_msgs::msg::dds_::DiagnosticArray_'):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
@final
class TriggerRequest(IdlStruct, typename='std_srvs::srv::dds_::Trigger_Request_'):
    structure_needs_at_least_one_member: uint8 = 0


@dataclass
@final
class TriggerResponse(IdlStruct, typename='std_srvs::srv::dds_::Trigger_Response_'):
    success: bool = False
    message: str = field(default='')


def _qos(reliable: bool, depth: int = 10, transient: bool = False) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1))
        if reliable
        else Policy.Reliability.BestEffort,
        Policy.History.KeepLast(depth),
        Policy.Durability.TransientLocal if transient else Policy.Durability.Volatile,
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def _wait(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return False


def main() -> int:
    image_mm = np.load(sys.argv[1])
    dp = DomainParticipant(int(os.environ['ROS_DOMAIN_ID']))
    writers = {
        'image': DataWriter(dp, Topic(dp, 'rt/depth/image_raw', Image), _qos(False, 1)),
        'executed': DataWriter(dp, Topic(dp, 'rt/grasp/executed_depth', Float64), _qos(True)),
        'weight': DataWriter(dp, Topic(dp, 'rt/scale/weight', Float64), _qos(True)),
        'request': DataWriter(
            dp, Topic(dp, f'rq/{NODE}/reset_trendRequest', TriggerRequest), _qos(True)
        ),
    }
    readers = {
        'prediction': DataReader(
            dp, Topic(dp, 'rt/grasp/weight_prediction', Float64MultiArray), _qos(True)
        ),
        'depth': DataReader(dp, Topic(dp, 'rt/grasp/insertion_depth', Float64), _qos(True)),
        'trend': DataReader(
            dp, Topic(dp, 'rt/trend/state', Float64MultiArray), _qos(True, 1, transient=True)
        ),
        'diagnostics': DataReader(dp, Topic(dp, 'rt/diagnostics', DiagnosticArray), _qos(True)),
        'reply': DataReader(
            dp, Topic(dp, f'rr/{NODE}/reset_trendReply', TriggerResponse), _qos(True)
        ),
    }

    def matched() -> dict[str, int]:
        out = {n: len(w.get_matched_subscriptions()) for n, w in writers.items()}
        out.update({n: len(r.get_matched_publications()) for n, r in readers.items()})
        return out

    start = time.monotonic()
    all_matched = _wait(lambda: all(matched().values()), MATCH_TIMEOUT_S)
    result: dict[str, object] = {
        'matched': matched(),
        'match_seconds': round(time.monotonic() - start, 3),
    }
    if not all_matched:
        print(json.dumps(result), flush=True)
        return 0

    raw = np.nan_to_num(np.rint(image_mm), nan=0.0).clip(0, 65535).astype('<u2')
    h, w = raw.shape
    predictions: list[list[float]] = []
    depths: list[float] = []
    sent = 0
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while not (predictions and depths) and time.monotonic() < deadline:
        sent += 1
        header = Header(Time(sec=1000 + sent, nanosec=0), 'depth_camera')
        writers['image'].write(
            Image(header, h, w, '16UC1', 0, 2 * w, list(raw.tobytes()))  # type: ignore[arg-type]
        )
        t_next = time.monotonic() + 1.0
        while time.monotonic() < t_next and not (predictions and depths):
            predictions += [list(s.data) for s in readers['prediction'].take(N=10)]
            depths += [s.data for s in readers['depth'].take(N=10)]
            time.sleep(0.01)
    result.update(images_sent=sent, predictions=predictions[:1], depths=depths[:1])
    if not depths:
        print(json.dumps(result), flush=True)
        return 0

    # The robot executes the chosen depth, the scale weighs: the node updates the Trend.
    readers['trend'].take(N=100)  # the start state (transient local), if it came
    writers['executed'].write(Float64(depths[0]))
    time.sleep(0.2)
    writers['weight'].write(Float64(WEIGHT_G))
    updates: list[int] = []  # the node's diagnostics count its Trend updates

    def updated() -> bool:
        for sample in readers['diagnostics'].take(N=100):
            for status in sample.status:
                updates.extend(int(kv.value) for kv in status.values if kv.key == 'trend_updates')
        return bool(updates) and updates[-1] >= 1

    _wait(updated, ANSWER_TIMEOUT_S)
    trends = [list(t.data) for t in readers['trend'].take(N=10)]
    result.update(trend_updates=updates[-1] if updates else None, trend_after_weight=trends[-1:])

    writers['request'].write(TriggerRequest())
    replies: list[dict[str, object]] = []
    _wait(
        lambda: (
            replies.extend(
                {'success': bool(r.success), 'message': r.message} for r in readers['reply'].take()
            )
            or replies
        ),
        ANSWER_TIMEOUT_S,
    )
    result['reset_replies'] = replies
    print(json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
