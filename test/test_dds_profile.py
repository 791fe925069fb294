"""The shipped Fast DDS profile: found in the package, used where the ROS environment keeps DDS
on the host (``LOCALHOST``) and never over the user's own, and then the participant's DDS ports
listen on 127.0.0.1 only (stock Fast DDS binds 0.0.0.0). With ``SUBNET`` the node runs stock
transports, as every ROS node does."""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest

from trendid_ros import rosenv

pytestmark = pytest.mark.ros


def test_profile_ships_with_the_package_and_is_used() -> None:
    assert rosenv.FASTDDS_PROFILE.is_file()
    assert rosenv.FASTDDS_PROFILE.is_relative_to(Path(rosenv.__file__).parent)
    root = ElementTree.parse(rosenv.FASTDDS_PROFILE).getroot()
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    allowed = [a.text for a in root.iterfind('.//f:interfaceWhiteList/f:address', ns)]
    assert allowed == ['127.0.0.1']
    assert root.findtext('.//f:useBuiltinTransports', namespaces=ns) == 'false'
    for var in rosenv.PROFILE_VARS:  # conftest's isolate() set it for every test process
        assert os.environ[var] == str(rosenv.FASTDDS_PROFILE)


def test_the_profile_follows_the_discovery_range() -> None:
    def wanted(**env: str) -> bool:
        return rosenv.localhost_profile_wanted(env)

    assert wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    assert wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='localhost')
    assert wanted(ROS_LOCALHOST_ONLY='1', ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')  # rcl's rule
    assert not wanted()  # unset: Jazzy's default, SUBNET
    for scope in ('SUBNET', 'SYSTEM_DEFAULT', 'OFF', ''):
        assert not wanted(ROS_AUTOMATIC_DISCOVERY_RANGE=scope), scope
    assert not wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_STATIC_PEERS='10.0.0.2')
    assert wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='0')  # the range
    assert not wanted(
        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', FASTDDS_BUILTIN_TRANSPORTS='LARGE_DATA'
    )
    # Asked for explicitly, either way:
    assert wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', TRENDID_DDS_PROFILE='localhost')
    assert not wanted(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', TRENDID_DDS_PROFILE='stock')
    with pytest.raises(ValueError, match='TRENDID_DDS_PROFILE'):
        wanted(TRENDID_DDS_PROFILE='loopback')
    subnet = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    assert not rosenv.use_fastdds_profile(subnet)
    assert subnet == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


def test_a_profile_of_the_users_own_is_kept() -> None:
    for choice in ('localhost', 'stock', 'auto'):
        for scope in ('LOCALHOST', 'SUBNET'):
            own = {
                'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/cell/fastdds.xml',
                'TRENDID_DDS_PROFILE': choice,
                'ROS_AUTOMATIC_DISCOVERY_RANGE': scope,
            }
            assert not rosenv.use_fastdds_profile(own)
            assert own['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/etc/cell/fastdds.xml'
            assert 'FASTDDS_DEFAULT_PROFILES_FILE' not in own
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/cell/fastdds.xml'}
    rosenv.isolate(env)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/etc/cell/fastdds.xml'
    assert 'FASTDDS_DEFAULT_PROFILES_FILE' not in env
    stock = {'FASTDDS_DEFAULT_PROFILES_FILE': ''}  # set empty: stock Fast DDS, no profile
    rosenv.isolate(stock)
    assert stock['FASTDDS_DEFAULT_PROFILES_FILE'] == '' and rosenv.PROFILE_VARS[0] not in stock
    fresh: dict[str, str] = {}
    rosenv.isolate(fresh)
    assert fresh['FASTDDS_DEFAULT_PROFILES_FILE'] == str(rosenv.FASTDDS_PROFILE)


PROBE = """
import json, os, sys
import rclpy
from trendid_ros import rosenv
from trendid_ros.nodes import grasp_weight_node

def init(args=None, **kwargs):
    # Where rclpy would start DDS: the environment the node's DDS would run with.
    print(json.dumps({var: os.environ.get(var) for var in rosenv.PROFILE_VARS}), flush=True)
    raise grasp_weight_node.NodeStartError('probe: stopped before DDS')

rclpy.init = init
for env in json.loads(sys.argv[1]):  # each case: the environment the node is started with
    os.environ.clear()
    os.environ.update(env)
    assert grasp_weight_node.main([]) == 1
"""

OWN = '/etc/cell/fastdds.xml'
CASES: list[tuple[str | None, dict[str, str], str | None]] = [
    ('SUBNET', {}, None),
    (None, {}, None),  # unset: Jazzy's default, SUBNET
    ('LOCALHOST', {}, str(rosenv.FASTDDS_PROFILE)),
    ('SUBNET', {'TRENDID_DDS_PROFILE': 'localhost'}, str(rosenv.FASTDDS_PROFILE)),
    ('LOCALHOST', {'FASTRTPS_DEFAULT_PROFILES_FILE': OWN}, OWN),
    ('SUBNET', {'FASTRTPS_DEFAULT_PROFILES_FILE': OWN}, OWN),
    (
        'LOCALHOST',
        {'FASTRTPS_DEFAULT_PROFILES_FILE': OWN, 'TRENDID_DDS_PROFILE': 'localhost'},
        OWN,
    ),
]
"""(ROS_AUTOMATIC_DISCOVERY_RANGE, more of the environment, FASTRTPS_DEFAULT_PROFILES_FILE the
node then runs with; FASTDDS_DEFAULT_PROFILES_FILE is the shipped profile's alongside it, else
unset)."""


def test_the_node_runs_the_dds_its_environment_asks_for() -> None:
    """``grasp_weight_node``'s own start in a child, stopped where rclpy would start DDS (so that
    nothing is sent with ``SUBNET``): the Fast DDS profile it would run with, per environment."""
    base = {k: v for k, v in os.environ.items() if k not in rosenv.PROFILE_VARS}
    for var in (rosenv.PROFILE_CHOICE, 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOCALHOST_ONLY'):
        base.pop(var, None)
    envs = []
    for scope, extra, _ in CASES:
        scoped = {} if scope is None else {'ROS_AUTOMATIC_DISCOVERY_RANGE': scope}
        envs.append(base | scoped | extra)
    child = subprocess.run(
        [sys.executable, '-c', PROBE, json.dumps(envs)],
        env=base,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, child.stderr
    assert child.stderr.count('probe: stopped before DDS') == len(CASES), child.stderr
    got = [json.loads(line) for line in child.stdout.splitlines() if line.startswith('{')]
    assert len(got) == len(CASES)
    for (scope, extra, expected), profile in zip(CASES, got, strict=True):
        shipped = expected == str(rosenv.FASTDDS_PROFILE)
        want = {
            rosenv.PROFILE_VARS[0]: expected,
            rosenv.PROFILE_VARS[1]: expected if shipped else None,
        }
        assert profile == want, (scope, extra)


def _udp_sockets() -> list[tuple[str, int]]:
    """(address, port) of this process's bound UDP sockets (Linux /proc)."""
    inodes = set()
    for fd in Path('/proc/self/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    out = []
    for line in Path('/proc/net/udp').read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ip, port = fields[1].split(':')
            out.append((socket.inet_ntoa(struct.pack('<I', int(ip, 16))), int(port, 16)))
    return out


def test_dds_ports_listen_on_loopback_only() -> None:
    import rclpy
    from std_msgs.msg import Float64

    domain = int(os.environ['ROS_DOMAIN_ID'])
    first = 7400 + 250 * domain  # RTPS well-known ports of this domain: PB + DG * domain ...
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('profile_probe', context=context)
        node.create_publisher(Float64, 'probe', 10)
        ephemeral = [
            int(p) for p in Path('/proc/sys/net/ipv4/ip_local_port_range').read_text().split()
        ]
        # ... + offsets; not the OS's ephemeral ports (send sockets), which domain 101 reaches.
        ports = [
            s
            for s in _udp_sockets()
            if first <= s[1] < first + 250 and not ephemeral[0] <= s[1] <= ephemeral[1]
        ]
    finally:
        rclpy.shutdown(context=context)
    assert ports, 'no DDS port of this domain open'
    assert {address for address, _ in ports} == {'127.0.0.1'}, ports
