"""DDS isolation for every process this project starts (tests, demo, bench, replay).

DDS traffic must stay on this machine, and parallel runs must not see each other:
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` claimed exclusively through
a lock file under the system temp directory (held until the claiming process exits), and the
shipped Fast DDS profile (:data:`FASTDDS_PROFILE`: UDP on 127.0.0.1 only, big shared-memory
segments) unless the user chose a profile of their own. ROS-free.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from collections.abc import MutableMapping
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


def use_fastdds_profile(env: MutableMapping[str, str] | None = None) -> bool:
    """Point Fast DDS at :data:`FASTDDS_PROFILE` in ``env`` (default os.environ).

    Leaves ``env`` alone (and returns False) when the user set either of
    :data:`PROFILE_VARS`: to a profile of their own, or empty for stock Fast DDS. Must run
    before rclpy starts in the process it is for.
    """
    target = os.environ if env is None else env
    if any(var in target for var in PROFILE_VARS):
        return False
    for var in PROFILE_VARS:
        target[var] = str(FASTDDS_PROFILE)
    return True


def isolate(env: dict[str, str] | None = None, domain_id: int | None = None) -> dict[str, str]:
    """Set loopback-only discovery, a claimed domain id and the Fast DDS profile in ``env``.

    ``env`` defaults to os.environ. Returns the environment dictionary it changed, to pass to
    child processes.
    """
    target = os.environ if env is None else env
    use_fastdds_profile(target)
    target['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    target.pop('ROS_STATIC_PEERS', None)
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
