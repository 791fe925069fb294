"""Bag I/O: write and read rosbag2 MCAP cell sessions (ROS 2 Jazzy message definitions).

A session's bag holds ``/depth/image_raw`` (``sensor_msgs/msg/Image``),
``/grasp/executed_depth`` and ``/scale/weight`` (``std_msgs/msg/Float64``, or
``geometry_msgs/msg/WrenchStamped``) in cycle order, with the session facts in the metadata
``custom_data``. Uses ``rosbags``; never starts ROS.
"""

from __future__ import annotations

from trendid_ros.bagio.errors import (
    BagDamagedError,
    BagError,
    BagExistsError,
    BagFormatError,
    BagMessageError,
    BagNotFoundError,
    BagTopicError,
)
from trendid_ros.bagio.layout import CellTiming, TopicConfig
from trendid_ros.bagio.reader import ReadResult, read_session
from trendid_ros.bagio.writer import write_session

__all__ = [
    'BagDamagedError',
    'BagError',
    'BagExistsError',
    'BagFormatError',
    'BagMessageError',
    'BagNotFoundError',
    'BagTopicError',
    'CellTiming',
    'ReadResult',
    'TopicConfig',
    'read_session',
    'write_session',
]
