# mypy: disable-error-code="no-untyped-call"
"""Depth frames from a stock camera driver to ``grasp_weight_node``: how many the node gets.

One row (:class:`Row`): a real ``grasp_weight_node`` process and a camera process
(``bench/stock_camera.py``, plain rclpy) with the row's settings (:data:`CAMERA_SETTINGS`);
``received / sent`` from the node's ``/diagnostics``. SUBNET rows run only inside a private
network namespace holding nothing but ``lo`` (:func:`private_network`), so that no packet can
leave this machine. Target: :data:`TARGET_FRACTION` for :data:`DOCUMENTED_CAMERA` into the
node's default QoS. Rows and figures: docs/BENCHMARKS.md ("Images from a stock camera
driver"). ``python -m trendid_ros.bench.delivery --model M [--seconds 20] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from trendid_ros import rosenv
from trendid_ros.core.machine import load_average
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.params import NodeParams

MODULE = 'trendid_ros.bench.delivery'
CAMERA = Path(__file__).resolve().with_name('stock_camera.py')
"""The stock camera stand-in, run as a file (so no project module is imported)."""

LARGE_DATA_4MB = 'LARGE_DATA?sockets_size=4MB'
CAMERA_SETTINGS: dict[str, dict[str, str]] = {
    'stock': {},
    'large_images_profile': {rosenv.PROFILE_VARS[0]: str(rosenv.LARGE_IMAGES_PROFILE)},
    'localhost_profile': {rosenv.PROFILE_VARS[0]: str(rosenv.FASTDDS_PROFILE)},
    'large_data': {rosenv.BUILTIN_TRANSPORTS: 'LARGE_DATA'},
    'large_data_4mb': {rosenv.BUILTIN_TRANSPORTS: LARGE_DATA_4MB},
}
"""The camera process's Fast DDS settings: none (Fast DDS defaults: UDPv4 and shared memory
with a 512 kB segment); the shipped large-images profile; the shipped loopback profile; Fast
DDS's large-data built-in transports, plain or with 4 MB socket buffers (and so an 8 MB
shared-memory segment)."""

DOCUMENTED_CAMERA = ('large_images_profile',)
"""The camera setting INTERFACE.md gives first (the target's rows; its others are reported)."""

NODE_DDS: dict[str, dict[str, str]] = {
    'environment': {},
    'large_data': {rosenv.BUILTIN_TRANSPORTS: 'LARGE_DATA'},
    'large_data_4mb': {rosenv.BUILTIN_TRANSPORTS: LARGE_DATA_4MB},
}
"""The node's Fast DDS: what ``rosenv`` gives its environment (``LOCALHOST``: the shipped
loopback profile; ``SUBNET``: stock transports), or the large-data built-in transports."""

TARGET_FRACTION = 0.99
RATES_HZ = (10.0, 30.0)
DISCOVERY = ('SUBNET', 'LOCALHOST')
DIAGNOSTICS_PERIOD_S = 0.2
MATCH_TIMEOUT_S = 20.0
"""How long the camera waits for the node's subscription to match, s."""
WAIT_S = 120.0
"""Longest wait for the node to come up or report, s (a bound against hangs)."""
DDS_VARS = (
    *rosenv.PROFILE_VARS,
    rosenv.BUILTIN_TRANSPORTS,
    rosenv.PROFILE_CHOICE,
    'ROS_AUTOMATIC_DISCOVERY_RANGE',
    'ROS_LOCALHOST_ONLY',
    'ROS_STATIC_PEERS',
    'ROS_DOMAIN_ID',
    rosenv.CLAIMED,
)


@dataclass(frozen=True)
class Row:
    """One measurement: the discovery range, who publishes how, who subscribes how, how fast."""

    discovery: str
    """``ROS_AUTOMATIC_DISCOVERY_RANGE`` of the camera and the node."""
    camera: str
    """Key of :data:`CAMERA_SETTINGS`."""
    camera_qos: str
    """``sensor`` (best effort, keep last 5) or ``reliable`` (keep last 10)."""
    node_reliability: str
    """The node's ``image_reliability``."""
    node_dds: str
    """Key of :data:`NODE_DDS`."""
    rate_hz: float
    """Frames per second."""


_SECTIONS: tuple[tuple[str, str, str, str, str, tuple[float, ...]], ...] = (
    ('SUBNET', 'stock', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('SUBNET', 'stock', 'reliable', 'best_effort', 'environment', RATES_HZ),
    ('SUBNET', 'stock', 'reliable', 'reliable', 'environment', RATES_HZ),
    ('SUBNET', 'large_images_profile', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('SUBNET', 'large_images_profile', 'reliable', 'reliable', 'environment', RATES_HZ),
    ('SUBNET', 'localhost_profile', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('SUBNET', 'large_data', 'sensor', 'best_effort', 'environment', (10.0,)),
    ('SUBNET', 'large_data', 'sensor', 'best_effort', 'large_data', (10.0,)),
    ('SUBNET', 'large_data_4mb', 'sensor', 'best_effort', 'large_data_4mb', RATES_HZ),
    ('LOCALHOST', 'stock', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('LOCALHOST', 'stock', 'reliable', 'reliable', 'environment', RATES_HZ),
    ('LOCALHOST', 'large_images_profile', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('LOCALHOST', 'localhost_profile', 'sensor', 'best_effort', 'environment', RATES_HZ),
    ('LOCALHOST', 'large_data', 'sensor', 'best_effort', 'environment', (10.0,)),
)
ROWS = tuple(Row(d, c, q, r, n, hz) for d, c, q, r, n, rates in _SECTIONS for hz in rates)
"""The benchmark's rows (a best-effort camera never matches a reliable subscription, so that
pair is not measured)."""


def private_network() -> bool:
    """True when this process's network namespace has no interface but ``lo``."""
    lines = Path('/proc/net/dev').read_text().splitlines()[2:]
    return {ln.split(':')[0].strip() for ln in lines} == {'lo'}


def _env(base: Mapping[str, str], discovery: str, domain: int) -> dict[str, str]:
    """``base`` without any DDS setting, then the discovery range and the domain id."""
    if discovery != 'LOCALHOST' and not private_network():
        raise RuntimeError(f'discovery {discovery} runs only in a private network namespace')
    env = {k: v for k, v in base.items() if k not in DDS_VARS}
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE=discovery, ROS_DOMAIN_ID=str(domain))
    return env


def camera_env(row: Row, domain: int, base: Mapping[str, str]) -> dict[str, str]:
    """The camera's environment: the range, the domain, the row's camera settings, no more."""
    return _env(base, row.discovery, domain) | CAMERA_SETTINGS[row.camera]


def node_env(row: Row, domain: int, base: Mapping[str, str]) -> dict[str, str]:
    """The node's environment: the range, the domain, the row's node DDS, no more.

    The node applies ``rosenv.use_fastdds_profile`` to it itself, as it does in a plant.
    """
    return _env(base, row.discovery, domain) | NODE_DDS[row.node_dds] | {'PYTHONUNBUFFERED': '1'}


class _NodeCounts:
    """The node's ``/diagnostics``: frames received so far, and when reported."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reports: list[tuple[float, int, int, str]] = []

    def on_diagnostics(self, msg: Any) -> None:
        """Keep (stamp s, frames received, decisions, lifecycle state) of the node's report."""
        from trendid_ros.nodes.diagnostics import values_of

        values = values_of(msg, topics.NODE_NAME)
        if values is None:
            return
        decisions = int(values['decisions'])
        rejected = sum(int(v) for k, v in values.items() if k.startswith('rejected.image'))
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self._lock:
            self._reports.append(
                (stamp, decisions + rejected, decisions, values['lifecycle_state'])
            )

    def since(self, t: float) -> list[tuple[float, int, int, str]]:
        """The reports stamped after ``t`` (wall clock, s)."""
        with self._lock:
            return [r for r in self._reports if r[0] > t]


def _wait(pred: Callable[[], bool], what: str, node: process.RosProcess) -> None:
    deadline = time.monotonic() + WAIT_S
    while not pred():
        if node.poll() is not None:
            raise RuntimeError(f'the node exited ({node.poll()}):\n{node.log_text()[-2000:]}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'no {what} within {WAIT_S:g} s:\n{node.log_text()[-2000:]}')
        time.sleep(0.02)


def _settled(counts: _NodeCounts, t: float, node: process.RosProcess) -> tuple[int, int]:
    """(frames, decisions) of the first two consecutive reports after ``t`` that agree."""
    agreed: list[tuple[int, int]] = []

    def two_agree() -> bool:
        after = counts.since(t)
        for a, b in itertools.pairwise(after):
            if a[1:3] == b[1:3]:
                agreed.append((b[1], b[2]))
                return True
        return False

    _wait(two_agree, 'two agreeing /diagnostics reports', node)
    return agreed[0]


@contextmanager
def _node(
    model: Path, row: Row, domain: int, log_dir: Path
) -> Iterator[tuple[process.RosProcess, _NodeCounts]]:
    """The node process of ``row`` and this process's count of its diagnostics."""
    params: dict[str, process.ParamValue] = {
        'model_path': str(model),
        'image_reliability': row.node_reliability,
        'diagnostics_period_s': DIAGNOSTICS_PERIOD_S,
    }
    log = log_dir / f'node_{row.discovery}_{row.node_reliability}_{row.node_dds}.log'
    counts = _NodeCounts()
    # The listener needs the node's transports to match a large-data node. (Fast DDS reads
    # a default profile file once per process, so the profile variables are left alone; the
    # SUBNET rows, the large-data ones among them, run in a process that never had them.)
    dds = NODE_DDS[row.node_dds]
    saved = {k: os.environ.get(k) for k in dds}
    os.environ.update(dds)
    try:
        with _listening(counts):
            env = node_env(row, domain, os.environ)
            with process.RosProcess.module(process.NODE_MODULE, params, log, env=env) as node:
                _wait(
                    lambda: any(r[3] == 'active' for r in counts.since(0.0)), 'active node', node
                )
                yield node, counts
    finally:
        for k, v in saved.items():
            os.environ.pop(k, None)
            if v is not None:
                os.environ[k] = v


@contextmanager
def _listening(counts: _NodeCounts) -> Iterator[None]:
    """A ``/diagnostics`` subscription in this process, feeding ``counts``."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from trendid_ros.nodes.spinner import background_spinner

    with background_spinner() as spinner:
        listener = rclpy.create_node('trendid_delivery_listener', context=spinner.context)
        listener.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, counts.on_diagnostics, topics.DIAGNOSTICS_QOS
        )
        spinner.add(listener)
        spinner.start()
        yield


def _measure_row(
    row: Row, seconds: float, node: process.RosProcess, counts: _NodeCounts, domain: int
) -> dict[str, Any]:
    frames = max(1, round(seconds * row.rate_hz))
    before = _settled(counts, time.time(), node)
    load_before = load_average()
    cmd = [sys.executable, str(CAMERA), '--qos', row.camera_qos, '--frames', str(frames)]
    cmd += ['--rate', str(row.rate_hz), '--match-timeout', str(MATCH_TIMEOUT_S)]
    cam = subprocess.run(
        cmd,
        env=camera_env(row, domain, os.environ),
        cwd=node.log_path.parent,  # no DEFAULT_FASTRTPS_PROFILES.xml of anyone's
        capture_output=True,
        text=True,
        check=False,
        timeout=seconds + MATCH_TIMEOUT_S + 120,
    )
    done = time.time()
    lines = [ln for ln in cam.stdout.splitlines() if ln.startswith('{')]
    if cam.returncode not in (0, 3) or not lines:
        raise RuntimeError(f'camera {row} failed ({cam.returncode}): {cam.stderr[-2000:]}')
    sent = int(json.loads(lines[-1])['sent'])
    after = _settled(counts, done, node)
    received = after[0] - before[0]
    return {
        **asdict(row),
        'matched': cam.returncode == 0,
        'sent': sent,
        'received': received,
        'decisions': after[1] - before[1],
        'fraction': received / sent if sent else 0.0,
        'load_before': load_before,
        'load_after': load_average(),
    }


def measure(
    model: Path,
    selected: Sequence[Row],
    seconds: float = 20.0,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """One result per row of ``selected`` (:func:`_measure_row`'s keys).

    One node per run of rows with the same reliability and node DDS; all rows of one
    discovery range. For ``SUBNET`` this process's own rclpy (the diagnostics listener) joins
    it too, so call it in a process of its own.
    """
    ranges = {row.discovery for row in selected}
    if len(ranges) > 1:
        raise ValueError(f'rows of several discovery ranges {sorted(ranges)}: one per process')
    if not rosenv.is_isolated():
        rosenv.isolate()  # a claimed domain id (and LOCALHOST) for this process's listener
    domain = int(os.environ['ROS_DOMAIN_ID'])
    if ranges == {'SUBNET'}:
        subnet = _env(os.environ, 'SUBNET', domain)  # raises outside a private network
        os.environ.clear()
        os.environ.update(subnet)
    out: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix='trendid_delivery_') as tmp:
        groups: dict[tuple[str, str], list[Row]] = {}
        for row in selected:
            groups.setdefault((row.node_reliability, row.node_dds), []).append(row)
        for group in groups.values():
            with _node(model, group[0], domain, Path(tmp)) as (node, counts):
                for row in group:
                    result = _measure_row(row, seconds, node, counts, domain)
                    log(_line(result))
                    out.append(result)
    return out


def _line(r: Mapping[str, Any]) -> str:
    return (
        f'{r["discovery"]:9} camera {r["camera"]:20} {r["camera_qos"]:8} -> node '
        f'{r["node_reliability"]:11} {r["node_dds"]:14} {r["rate_hz"]:4.0f} Hz: '
        f'{r["received"]:4}/{r["sent"]:4}{"" if r["matched"] else " (no match)"} '
        f'load {r["load_before"]:.1f} -> {r["load_after"]:.1f}'
    )


def targets(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The documented camera setting into the node's default QoS: the lowest fraction."""
    default = NodeParams().image_reliability
    rows = [
        r for r in results if r['camera'] in DOCUMENTED_CAMERA and r['node_reliability'] == default
    ]
    worst = min((float(r['fraction']) for r in rows), default=float('nan'))
    return {
        'documented camera setting: frames received / sent': {
            'value': worst,
            'goal': TARGET_FRACTION,
            'op': '>=',
            'met': bool(worst >= TARGET_FRACTION),
            'rows': len(rows),
        }
    }


def report(results: Sequence[Mapping[str, Any]], seconds: float) -> dict[str, Any]:
    """Rows, targets, and the README's two figures.

    ``with_profile``: a camera with the shipped large-images profile, ``without_profile``: a
    stock camera; best effort, 10 Hz, into the node's default QoS, ``LOCALHOST``.
    """

    def pick(camera: str) -> Mapping[str, Any] | None:
        for r in results:
            key = (r['discovery'], r['camera'], r['camera_qos'], r['node_reliability'])
            if key == ('LOCALHOST', camera, 'sensor', 'best_effort') and r['rate_hz'] == 10.0:
                return r
        return None

    out: dict[str, Any] = {'seconds': seconds, 'rows': list(results), 'targets': targets(results)}
    for key, camera in (('with_profile', 'large_images_profile'), ('without_profile', 'stock')):
        if (r := pick(camera)) is not None:
            out[key] = dict(r)
    return out


UNSHARE = ['unshare', '--user', '--map-root-user', '--net']
"""A private network namespace (only ``lo``) for the SUBNET rows: nothing leaves the host."""
_NETNS_SETUP = (
    'ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo'
)


def _subnet_rows(args: argparse.Namespace, rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Run the SUBNET rows in a child in a private network namespace (:data:`UNSHARE`)."""
    with tempfile.TemporaryDirectory(prefix='trendid_delivery_subnet_') as tmp:
        out = Path(tmp) / 'rows.json'
        cmd = [sys.executable, '-m', MODULE]
        cmd += ['--model', str(args.model), '--seconds', str(args.seconds), '--rows-out', str(out)]
        cmd += ['--only', *(str(ROWS.index(r)) for r in rows)]
        shell = f'{_NETNS_SETUP} && exec "$@"'
        run = subprocess.run([*UNSHARE, 'sh', '-c', shell, 'sh', *cmd], check=False)
        if run.returncode != 0:
            raise RuntimeError(
                f'the SUBNET rows need a private network namespace ({" ".join(UNSHARE)}): '
                f'exit {run.returncode}'
            )
        rows_out: list[dict[str, Any]] = json.loads(out.read_text())
        return rows_out


def main(argv: list[str] | None = None) -> int:
    """Measure :data:`ROWS` (module docstring); print the report as JSON, or write ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--model', type=Path, required=True, help='the node checkpoint')
    parser.add_argument('--seconds', type=float, default=20.0, help='sending time per row')
    parser.add_argument('--discovery', nargs='+', choices=DISCOVERY, default=list(DISCOVERY))
    parser.add_argument('--out', type=Path, help='write the report as JSON')
    parser.add_argument('--only', nargs='+', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--rows-out', type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.only is not None:  # the child of _subnet_rows, or a selection by index
        results = measure(args.model, [ROWS[i] for i in args.only], args.seconds, log)
        if args.rows_out is not None:
            args.rows_out.write_text(json.dumps(results))
            return 0
    else:
        start = os.getloadavg()
        results = []
        for discovery in args.discovery:
            rows = [r for r in ROWS if r.discovery == discovery]
            if discovery == 'LOCALHOST' or private_network():
                results += measure(args.model, rows, args.seconds, log)
            else:
                results += _subnet_rows(args, rows)
    out = report(results, args.seconds)
    if args.only is None:
        from trendid_ros.bench.machine import machine_facts

        facts = {k: v for k, v in machine_facts().items() if k != 'load_average_start'}
        out['machine'] = facts | {
            'loadavg_start': list(start),
            'loadavg_end': list(os.getloadavg()),
        }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
