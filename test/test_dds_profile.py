"""The shipped Fast DDS profile: found in the package, used unless the user set one, and
the participant's DDS ports listen on 127.0.0.1 only (stock Fast DDS binds 0.0.0.0)."""

from __future__ import annotations

import os
import socket
import struct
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


def test_a_profile_of_the_users_own_is_kept() -> None:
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
