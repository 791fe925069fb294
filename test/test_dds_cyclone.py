"""Interoperability: a peer on Eclipse Cyclone DDS (no ROS) drives the node over loopback.

The node runs on Fast DDS with the shipped profile (trendid_ros/rosenv.py); the peer uses
Cyclone's own transport restricted to 127.0.0.1 (no multicast, unicast discovery to
127.0.0.1) on the test's ROS_DOMAIN_ID. Image in, prediction and insertion depth out,
executed depth and weight in, Trend state out, and a ``reset_trend`` service call: every
step over plain DDS with the ROS 2 wire types.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trendid_ros import rosenv
from trendid_ros.bagio import read_session
from trendid_ros.nodes import process
from trendid_ros.nodes.cell_calibration import as_params

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PEER = Path(__file__).parent / 'peers' / 'cyclone_peer.py'

CYCLONE_LOOPBACK = (
    '<CycloneDDS><Domain Id="any"><General>'
    '<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
    '<AllowMulticast>false</AllowMulticast></General>'
    '<Discovery><ParticipantIndex>auto</ParticipantIndex>'
    '<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>'
    '<Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    '</Domain></CycloneDDS>'
)
"""Cyclone DDS on loopback only: the 127.0.0.1 interface, unicast discovery to this host."""


def test_cyclone_dds_peer_drives_the_node(tmp_path: Path) -> None:
    assert rosenv.is_isolated()
    assert os.environ[rosenv.PROFILE_VARS[0]] == str(rosenv.FASTDDS_PROFILE)
    session = read_session(REPO / 'bags' / 'f1_chili_2026-03-06').session
    np.save(tmp_path / 'image.npy', session.images_mm[0])
    assert session.calibration is not None  # the shipped model sees volumes
    params: dict[str, process.ParamValue] = {
        'model_path': str(REPO / 'models' / 'default.pt'),
        'state_dir': str(tmp_path / 'state'),
        **as_params(session.calibration),
    }
    with process.RosProcess.module(process.NODE_MODULE, params, tmp_path / 'node.log') as node:
        env = dict(os.environ, CYCLONEDDS_URI=CYCLONE_LOOPBACK)
        out = subprocess.run(
            [sys.executable, str(PEER), str(tmp_path / 'image.npy')],
            env=env,
            capture_output=True,
            text=True,
            timeout=150,
            check=False,
        )
        log = node.log_text()
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.splitlines()[-1])
    seen = {
        k: result.get(k)
        for k in ('matched', 'match_seconds', 'images_sent', 'depths', 'trend_updates')
    }
    print('cyclone peer:', json.dumps(seen))
    matched = result['matched']
    assert all(n >= 1 for n in matched.values()), f'unmatched endpoints: {matched}\n{log[-2000:]}'

    assert result['predictions'], f'no prediction for {result["images_sent"]} images\n{log}'
    rows = np.asarray(result['predictions'][0], dtype=np.float64).reshape(-1, 3)
    depth_mm, mean_g, std_g = rows.T
    assert len(rows) >= 2 and np.all(np.diff(depth_mm) > 0)
    assert np.all(np.isfinite(mean_g)) and np.all(std_g > 0)
    chosen = result['depths'][0]
    assert depth_mm[0] - 1e-9 <= chosen <= depth_mm[-1] + 1e-9

    assert result['trend_updates'] == 1, f'no Trend update from the weight\n{log[-2000:]}'
    (trend,) = result['trend_after_weight']  # z and z-dot of the updated state
    assert len(trend) >= 2 and len(trend) % 2 == 0 and np.all(np.isfinite(trend))

    assert result['reset_replies'] and result['reset_replies'][0]['success'] is True
