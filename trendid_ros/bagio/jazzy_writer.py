"""rosbags' rosbag2 writer, with the metadata rosbag2 on Jazzy writes: ``ros_distro: jazzy``.

rosbags writes ``ros_distro: rosbags`` into metadata.yaml and into the MCAP file's
``rosbag2`` metadata record; rosbag2 writes the distribution it runs on. Everything else
(version 9, ``offered_qos_profiles`` per topic, RIHS01 ``type_description_hash`` from the
Jazzy typestore) is rosbags' own.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer

ROS_DISTRO = 'jazzy'
"""The distribution the bags are written for (the message definitions and type hashes)."""

_KEY = re.compile(r'^(\s*)ros_distro: rosbags$', re.MULTILINE)


def _distro(text: str) -> str:
    out, n = _KEY.subn(rf'\1ros_distro: {ROS_DISTRO}', text)
    if n != 1:
        raise RuntimeError(f'rosbags wrote {n} ros_distro keys, expected 1 (rosbags changed?)')
    return out


class JazzyWriter(Writer):
    """A :class:`rosbags.rosbag2.Writer` (MCAP, version 9) that records ``ros_distro: jazzy``."""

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
