"""The layout of a cell session bag: topics, message types, timing, QoS, metadata keys."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

if TYPE_CHECKING:
    from rosbags.interfaces.typing import Typesdict

INTERFACES_PACKAGE = 'trendid_interfaces'
"""The project's own interface package (``msg_schemas/trendid_interfaces``)."""


def interface_msg_dir() -> Path:
    """The ``msg/`` folder of trendid_interfaces: the source tree's, else the installed one.

    Installed (colcon or ``make``), the Python package is ``PREFIX/lib/pythonX.Y/site-packages/
    trendid_interfaces`` and the ``.msg`` files are ``PREFIX/share/trendid_interfaces/msg``; found
    without importing it, so bag I/O starts no ROS.
    """
    source = Path(__file__).resolve().parents[2] / 'msg_schemas' / INTERFACES_PACKAGE / 'msg'
    if source.is_dir():
        return source
    spec = importlib.util.find_spec(INTERFACES_PACKAGE)
    for folder in (spec.submodule_search_locations or []) if spec is not None else []:
        installed = Path(folder).resolve().parents[3] / 'share' / INTERFACES_PACKAGE / 'msg'
        if installed.is_dir():
            return installed
    raise RuntimeError(
        f'{INTERFACES_PACKAGE} not found: neither {source} nor an installed package '
        '(colcon build msg_schemas/trendid_interfaces and source install/setup.bash, or '
        'bash msg_schemas/build_into_venv.sh VENV)'
    )


def _typestore_with_interfaces() -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    types: Typesdict = {}
    for path in sorted(interface_msg_dir().glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(), f'{INTERFACES_PACKAGE}/msg/{path.stem}'))
    store.register(types)
    return store


TYPESTORE = _typestore_with_interfaces()
"""Message definitions of ROS 2 Jazzy plus trendid_interfaces' own, read from the same
``.msg`` files that rosidl builds (so the CDR bytes and RIHS01 type hashes are the same)."""

IMAGE_TYPE = 'sensor_msgs/msg/Image'
FLOAT64_TYPE = 'std_msgs/msg/Float64'
WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'
ROI_TYPE = 'sensor_msgs/msg/RegionOfInterest'
GRASP_PREDICTION_TYPE = 'trendid_interfaces/msg/GraspPrediction'
TREND_STATE_TYPE = 'trendid_interfaces/msg/TrendState'
LOT_CHANGE_TYPE = 'trendid_interfaces/msg/LotChange'
LOT_RECORD_TYPE = 'trendid_interfaces/msg/LotRecord'
LOT_START_TYPE = 'trendid_interfaces/msg/LotStart'
PACK_STATUS_TYPE = 'trendid_interfaces/msg/PackStatus'
MULTIARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'

STANDARD_GRAVITY = 9.80665
"""g in m/s^2: grams = 1000 * force_z_N / g."""

ScaleMsgType = Literal['float64', 'wrench']
ImageEncoding = Literal['16UC1', '32FC1']

RESERVED_KEYS = ('session', 'latent', 'expected_g', 'calibration')
"""``custom_data`` keys the writer owns; every other key is a session fact (``calibration``:
the cell calibration, JSON of `CellCalibration.to_dict`)."""


@dataclass(frozen=True)
class TopicConfig:
    """Topic names and message forms of a cell session bag (writer and reader)."""

    image: str = '/depth/image_raw'
    """Depth images, ``sensor_msgs/msg/Image``."""
    executed_depth: str = '/grasp/executed_depth'
    """Executed insertion depth, mm, ``std_msgs/msg/Float64``."""
    weight: str = '/scale/weight'
    """Grasped weight: ``std_msgs/msg/Float64`` grams, or ``WrenchStamped`` (see below); one
    message per grasp, or a load cell's continuous reading (scale mode ``stream``)."""
    scale_msg_type: ScaleMsgType = 'float64'
    """``float64`` (grams) or ``wrench`` (``geometry_msgs/msg/WrenchStamped``, force.z in N)."""
    image_encoding: ImageEncoding = '16UC1'
    """Encoding the writer uses: ``16UC1`` mm (0 invalid) or ``32FC1`` m (NaN invalid); the
    reader accepts either (and ``mono16``) whatever this says."""
    image_frame_id: str = 'depth_camera'
    """``header.frame_id`` of written images."""
    scale_frame_id: str = 'scale'
    """``header.frame_id`` of written ``WrenchStamped`` weights."""
    roi: str = '/depth/roi'
    """Optional: ``sensor_msgs/msg/RegionOfInterest`` of the images, as the node takes it on
    ``depth/roi`` (the reader crops each image to the newest one before it)."""

    @property
    def weight_type(self) -> str:
        """ROS type name of the weight topic's messages (of ``scale_msg_type``)."""
        return FLOAT64_TYPE if self.scale_msg_type == 'float64' else WRENCH_TYPE

    def cycle_topics(self) -> dict[str, tuple[str, str]]:
        """The cycle's inputs: topic -> (kind: image, executed, weight or roi; type name)."""
        return {
            self.image: ('image', IMAGE_TYPE),
            self.executed_depth: ('executed', FLOAT64_TYPE),
            self.weight: ('weight', self.weight_type),
            self.roi: ('roi', ROI_TYPE),
        }


@dataclass(frozen=True)
class CellTiming:
    """When the writer logs each message of a cycle, relative to the grasp time t (the stamp).

    Cycle order: image at t + image_latency_s < executed depth at t + executed_delay_s <
    weight at t + weight_delay_s < the next grasp's t.
    """

    image_latency_s: float = 0.035
    """Camera-to-recorder latency: the image is logged this long after its header stamp."""
    executed_delay_s: float = 1.6
    """The robot reports the executed depth this long after the image (approach and grasp)."""
    weight_delay_s: float = 3.2
    """The scale reports the weight this long after the image (place and settle)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.image_latency_s < self.executed_delay_s < self.weight_delay_s:
            raise ValueError(
                'CellTiming needs 0 <= image_latency_s < executed_delay_s < weight_delay_s, '
                f'got {self.image_latency_s}, {self.executed_delay_s}, {self.weight_delay_s}'
            )


_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE, as rosbag2 records it


def _qos(reliability: QosReliability, depth: int) -> Qos:
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        reliability,
        QosDurability.VOLATILE,
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,
    )


IMAGE_QOS = _qos(QosReliability.BEST_EFFORT, 5)
"""Offered by a depth camera driver: sensor data (best effort, keep last 5)."""
EVENT_QOS = _qos(QosReliability.RELIABLE, 10)
"""Offered by the robot and the scale: reliable, keep last 10 (INTERFACE.md)."""
