"""Write a session as one rosbag2 bag (MCAP storage, metadata version 9, Jazzy types and hashes).

Per grasp i with time t_i (the image stamp), in cycle order (:class:`CellTiming`)::

    image           logged at t_i + image_latency_s, header.stamp = t_i
    executed depth  logged at t_i + executed_delay_s
    weight          logged at t_i + weight_delay_s   (< t_{i+1} is required)

``custom_data`` holds every session fact under its own key, plus ``session`` (the name),
``calibration`` (the cell calibration, a JSON object of `CellCalibration.to_dict`, when the
session has one) and, for simulated sessions, ``latent`` ((N, L) list) and ``expected_g``
((N,) list) as JSON.
The bytes depend only on the session and the configs (rosbags stamps no wall-clock time).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rosbags.rosbag2.errors import WriterError

from trendid_ros.bagio.bag_messages import (
    float64_msg,
    image_msg,
    seconds_to_ns,
    weight_msg,
)
from trendid_ros.bagio.errors import BagError, BagExistsError
from trendid_ros.bagio.jazzy_writer import JazzyWriter
from trendid_ros.bagio.layout import (
    EVENT_QOS,
    FLOAT64_TYPE,
    IMAGE_QOS,
    IMAGE_TYPE,
    RESERVED_KEYS,
    TYPESTORE,
    CellTiming,
    TopicConfig,
)
from trendid_ros.core.session import Session


def custom_data(session: Session) -> dict[str, str]:
    """The bag's ``custom_data``: facts, name, calibration and the simulator's truth as JSON."""
    clash = sorted(set(session.facts) & set(RESERVED_KEYS))
    if clash:
        raise ValueError(f'session {session.name}: facts may not use reserved keys {clash}')
    data = dict(sorted(session.facts.items()))
    data['session'] = session.name
    if session.calibration is not None:
        data['calibration'] = json.dumps(session.calibration.to_dict(), sort_keys=True)
    if session.latent is not None:
        data['latent'] = json.dumps(session.latent.tolist())
    if session.expected_g is not None:
        data['expected_g'] = json.dumps(session.expected_g.tolist())
    return data


def _check_cycle_order(session: Session, timing: CellTiming) -> None:
    if len(session) and not session.times_s[0] >= 0:
        raise ValueError(
            f'session {session.name}: grasp times must be >= 0 s (ROS time), '
            f'got {session.times_s[0]}'
        )
    gaps = session.times_s[1:] - session.times_s[:-1]
    for i, gap in enumerate(gaps):
        if gap <= timing.weight_delay_s:
            raise ValueError(
                f'session {session.name}: grasp {i + 1} comes {gap:.3f} s after grasp {i}, '
                f'before its weight (weight_delay_s = {timing.weight_delay_s} s)'
            )


def write_session(
    session: Session,
    out_dir: Path | str,
    *,
    topics: TopicConfig = TopicConfig(),  # noqa: B008 (frozen, immutable default)
    timing: CellTiming = CellTiming(),  # noqa: B008
) -> Path:
    """Write ``out_dir/<session.name>/`` (metadata.yaml + one .mcap); returns the bag path."""
    _check_cycle_order(session, timing)
    path = Path(out_dir) / session.name
    if path.exists():
        raise BagExistsError(f'{path}: exists already, not overwriting')
    path.parent.mkdir(parents=True, exist_ok=True)
    weight_type = topics.weight_type
    writer = JazzyWriter(path)
    try:
        with writer:
            for key, value in custom_data(session).items():
                writer.set_custom_data(key, value)
            conns: dict[str, Any] = {
                'image': writer.add_connection(
                    topics.image, IMAGE_TYPE, typestore=TYPESTORE, offered_qos_profiles=[IMAGE_QOS]
                ),
                'executed': writer.add_connection(
                    topics.executed_depth,
                    FLOAT64_TYPE,
                    typestore=TYPESTORE,
                    offered_qos_profiles=[EVENT_QOS],
                ),
                'weight': writer.add_connection(
                    topics.weight,
                    weight_type,
                    typestore=TYPESTORE,
                    offered_qos_profiles=[EVENT_QOS],
                ),
            }
            for i in range(len(session)):
                t = seconds_to_ns(float(session.times_s[i]))
                image = image_msg(
                    session.images_mm[i], t, topics.image_encoding, topics.image_frame_id
                )
                t_exec = t + seconds_to_ns(timing.executed_delay_s)
                t_weight = t + seconds_to_ns(timing.weight_delay_s)
                scale = weight_msg(
                    float(session.weights_g[i]),
                    t_weight,
                    topics.scale_msg_type,
                    topics.scale_frame_id,
                )
                for conn, t_log, msg, msgtype in (
                    (conns['image'], t + seconds_to_ns(timing.image_latency_s), image, IMAGE_TYPE),
                    (conns['executed'], t_exec, float64_msg(session.depths_mm[i]), FLOAT64_TYPE),
                    (conns['weight'], t_weight, scale, weight_type),
                ):
                    writer.write(conn, t_log, TYPESTORE.serialize_cdr(msg, msgtype))
    except WriterError as err:
        raise BagError(f'{path}: cannot write bag: {err}') from err
    return path
