"""DDS isolation for every process this project starts, and the DDS a node follows.

DDS traffic of the project's own runs (tests, demo, bench, replay) must stay on this machine,
and parallel runs must not see each other: :func:`isolate` sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` claimed exclusively
through a lock file under the system temp directory (held until the claiming process exits).

The shipped Fast DDS profile (:data:`FASTDDS_PROFILE`: UDP on 127.0.0.1 only, big
shared-memory segments) is loopback-only, so a process uses it only where its environment
keeps DDS on the host (:func:`localhost_profile_wanted`): ``LOCALHOST`` discovery without
static peers, or ``TRENDID_DDS_PROFILE=localhost``. With ``SUBNET`` (Jazzy's default) a node
runs Fast DDS's stock transports, as every ROS node does, so that other machines reach it; a
profile of the user's own always wins. ROS-free.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import IO

DOMAIN_IDS = range(1, 102)
"""Domain ids 1..101 (0 is the ROS default, left to people's shells)."""

CLAIMED = 'TRENDID_ROS_CLAIMED_DOMAIN'
"""Set by :func:`isolate` to the domain id it set: a child seeing it equal to its
``ROS_DOMAIN_ID`` knows a live ancestor claimed that id (a shell's own id is not trusted)."""

PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
"""Where Fast DDS 2.x (Jazzy) and 3.x look for a default XML profile file."""

FASTDDS_PROFILE = Path(__file__).resolve().parent / 'dds' / 'fastdds_localhost.xml'
"""The shipped profile (package data; also installed as share/trendid_ros/config/)."""

LARGE_IMAGES_PROFILE = FASTDDS_PROFILE.with_name('fastdds_large_images.xml')
"""The shipped profile for image publishers on any network (a camera driver: INTERFACE.md);
no process of this project uses it by itself."""

_LOCK_DIR = Path(tempfile.gettempdir()) / 'trendid_ros_domains'
_held: dict[int, IO[str]] = {}


def claim_domain_id() -> int:
    """Claim a ROS domain id no other cooperating process on this machine holds.

    The claim lasts as long as this process (its lock file stays open). Raises RuntimeError
    when all 101 ids are taken.
    """
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(DOMAIN_IDS)
    random.shuffle(ids)
    for domain in ids:
        if domain in _held:
            continue
        f = open(_LOCK_DIR / f'{domain}.lock', 'w')  # noqa: SIM115 - held for the process life
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        f.write(str(os.getpid()))
        f.flush()
        _held[domain] = f
        return domain
    raise RuntimeError(
        f'all ROS domain ids {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} are '
        f'claimed by other processes (lock files in {_LOCK_DIR})'
    )


def release_domain_id(domain: int) -> None:
    """Give back a domain id this process claimed (`claim_domain_id`); others may claim it."""
    f = _held.pop(domain, None)
    if f is not None:
        f.close()


PROFILE_CHOICE = 'TRENDID_DDS_PROFILE'
"""``localhost``: the shipped profile whatever the discovery range; ``stock``: never; unset,
empty or ``auto``: follow the ROS environment (:func:`localhost_profile_wanted`)."""

PROFILE_CHOICES = ('auto', 'localhost', 'stock')

BUILTIN_TRANSPORTS = 'FASTDDS_BUILTIN_TRANSPORTS'
"""Fast DDS's own choice of built-in transports (e.g. ``LARGE_DATA``): the user's choice."""


def discovery_range(env: Mapping[str, str] | None = None) -> str:
    """The automatic discovery range rcl uses with ``env`` (default os.environ).

    ``ROS_LOCALHOST_ONLY=1`` (deprecated in Jazzy, still honoured by rcl) wins: ``LOCALHOST``;
    else ``ROS_AUTOMATIC_DISCOVERY_RANGE`` upper-cased, ``SUBNET`` when unset, empty or
    ``SYSTEM_DEFAULT`` (Jazzy's default).
    """
    e = os.environ if env is None else env
    if e.get('ROS_LOCALHOST_ONLY', '').strip() == '1':
        return 'LOCALHOST'
    value = e.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    return 'SUBNET' if value in ('', 'SYSTEM_DEFAULT') else value


def localhost_profile_wanted(env: Mapping[str, str] | None = None) -> bool:
    """Whether a process with ``env`` (default os.environ) gets :data:`FASTDDS_PROFILE`.

    The first rule that applies: a variable of :data:`PROFILE_VARS` set (even empty: stock
    Fast DDS) is the user's, kept as is: no; :data:`PROFILE_CHOICE` ``localhost``: yes,
    ``stock``: no; :data:`BUILTIN_TRANSPORTS` set: no (the user chose Fast DDS's transports);
    otherwise yes only with :func:`discovery_range` ``LOCALHOST`` and no ``ROS_STATIC_PEERS``
    (peers on other hosts need non-loopback transports). Raises ValueError for an unknown
    :data:`PROFILE_CHOICE`.
    """
    e = os.environ if env is None else env
    if any(var in e for var in PROFILE_VARS):
        return False
    choice = e.get(PROFILE_CHOICE, '').strip().lower() or 'auto'
    if choice not in PROFILE_CHOICES:
        raise ValueError(
            f'{PROFILE_CHOICE}={e[PROFILE_CHOICE]!r}: expected one of {", ".join(PROFILE_CHOICES)}'
        )
    if choice != 'auto':
        return choice == 'localhost'
    if BUILTIN_TRANSPORTS in e:
        return False
    return discovery_range(e) == 'LOCALHOST' and not e.get('ROS_STATIC_PEERS', '').strip()


def use_fastdds_profile(env: MutableMapping[str, str] | None = None) -> bool:
    """Point Fast DDS at :data:`FASTDDS_PROFILE` in ``env`` (default os.environ) where wanted.

    Sets both :data:`PROFILE_VARS` (and returns True) when :func:`localhost_profile_wanted`
    says so; leaves ``env`` alone otherwise. Must run before rclpy starts in the process it is
    for (the node executables call it first).
    """
    target = os.environ if env is None else env
    wanted = localhost_profile_wanted(target)
    if wanted:
        for var in PROFILE_VARS:
            target[var] = str(FASTDDS_PROFILE)
    return wanted


def isolate(env: dict[str, str] | None = None, domain_id: int | None = None) -> dict[str, str]:
    """Set loopback-only discovery, a claimed domain id and the Fast DDS profile in ``env``.

    ``env`` defaults to os.environ; the profile as :func:`use_fastdds_profile` gives it under
    ``LOCALHOST`` (a profile of the user's own, or ``TRENDID_DDS_PROFILE=stock``, is kept).
    Returns the environment dictionary it changed, to pass to child processes.
    """
    target = os.environ if env is None else env
    target['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    target.pop('ROS_STATIC_PEERS', None)
    use_fastdds_profile(target)
    target['ROS_DOMAIN_ID'] = str(claim_domain_id() if domain_id is None else domain_id)
    target[CLAIMED] = target['ROS_DOMAIN_ID']
    return dict(target)


def is_isolated(env: dict[str, str] | None = None) -> bool:
    """True if ``env`` (default os.environ) carries a domain id claimed by :func:`isolate`."""
    e = os.environ if env is None else env
    return (
        e.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
        and 'ROS_DOMAIN_ID' in e
        and e.get(CLAIMED) == e['ROS_DOMAIN_ID']
    )
