"""rosbags' rosbag2 writer, with the metadata rosbag2 on Jazzy writes.

rosbags writes ``ros_distro: rosbags`` into metadata.yaml and into the MCAP file's
``rosbag2`` metadata record, and only ``offered_qos_profiles`` into each MCAP channel's
metadata; rosbag2 (Jazzy, rosbag2_storage_mcap) writes the distribution it runs on and adds
``topic_type_hash`` (the RIHS01 hash) to each channel. Everything else (version 9,
``offered_qos_profiles`` and ``type_description_hash`` per topic in metadata.yaml, hashes from
the Jazzy typestore) is rosbags' own. Written against rosbags 0.11 (requirements.lock); the
round-trip tests read both copies back with the mcap library.
"""

from __future__ import annotations

import re
from io import BytesIO
from pathlib import Path
from types import MappingProxyType
from typing import Any

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string

ROS_DISTRO = 'jazzy'
"""The distribution the bags are written for (the message definitions and type hashes)."""

_KEY = re.compile(r'^(\s*)ros_distro: rosbags$', re.MULTILINE)


def _distro(text: str) -> str:
    out, n = _KEY.subn(rf'\1ros_distro: {ROS_DISTRO}', text)
    if n != 1:
        raise RuntimeError(f'rosbags wrote {n} ros_distro keys, expected 1 (rosbags changed?)')
    return out


class _JazzyMcapWriter(McapWriter):
    """rosbags' MCAP storage; channels carry ``topic_type_hash`` next to the QoS profiles."""

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """Add the channel of ``connection`` (rosbags' code plus the type hash entry)."""
        assert isinstance(connection.ext, ConnectionExtRosbag2)
        metadata = BytesIO()
        for key, value in (
            ('offered_qos_profiles', offered_qos_profiles),
            ('topic_type_hash', connection.digest),
        ):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(
            Channel(
                connection.id,
                connection.msgtype,
                connection.topic,
                connection.ext.serialization_format,
                metadata.getvalue(),
            )
        )
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)


class JazzyWriter(Writer):
    """A :class:`rosbags.rosbag2.Writer` (MCAP, version 9) with rosbag2 Jazzy's metadata."""

    STORAGE_PLUGINS = MappingProxyType(
        {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _JazzyMcapWriter}
    )

    def __init__(self, path: Path | str) -> None:
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)

    def open(self) -> None:
        """Open the bag; the storage's closing metadata record gets the distribution."""
        super().open()
        storage: Any = self.storage
        close = storage.close

        def close_with_distro(version: int, metadata: str) -> None:
            close(version, _distro(metadata))

        storage.close = close_with_distro

    def close(self) -> None:
        """Close the bag and write metadata.yaml with the distribution."""
        super().close()
        tmp = self.metapath.with_suffix('.yaml.tmp')
        tmp.write_text(_distro(self.metapath.read_text('utf8')), 'utf8')
        tmp.replace(self.metapath)
