"""Child ROS processes (the node, sim_cell) as the demo, replay and tests start them.

A child runs ``python -m <module> --ros-args -p name:=value ...`` with the parent's DDS
isolation (:func:`trendid_ros.rosenv.isolate` with the parent's domain id), its output in a
log file, a session of its own (a Ctrl-C in the terminal goes to the parent, which stops its
children in order), and on Linux a parent-death signal so that it never outlives its parent
(the signal follows the thread that started it: start children from the main thread).
``stop`` sends SIGINT (the node's clean shutdown), then SIGTERM, then SIGKILL, each after a
grace time.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

from trendid_ros import rosenv

NODE_MODULE = 'trendid_ros.nodes.grasp_weight_node'
SIM_CELL_MODULE = 'trendid_ros.nodes.sim_cell'
FLEET_HOST_MODULE = 'trendid_ros.nodes.fleet_host'

ParamValue = str | int | float | bool

EXIT_LOG_CHARS = 2000
"""How much of a child's log :meth:`RosProcess.exit_reason` quotes, characters."""


def ros_args(
    params: Mapping[str, ParamValue], remaps: Mapping[str, str] | None = None
) -> list[str]:
    """``--ros-args -p name:=value ... -r from:=to ...`` (strings quoted so YAML keeps them)."""
    out = ['--ros-args']
    for name, value in params.items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, float):
            text = repr(value)
        elif isinstance(value, int):
            text = str(value)
        else:
            text = "'" + str(value).replace("'", "''") + "'"
        out += ['-p', f'{name}:={text}']
    for src, dst in (remaps or {}).items():
        out += ['-r', f'{src}:={dst}']
    return out


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: ours, with our DDS isolation (claimed first if none yet)."""
    env = dict(os.environ)
    env.update(extra or {})
    if not rosenv.is_isolated():
        rosenv.isolate()  # this process first, so that it can talk to its children
    domain = os.environ['ROS_DOMAIN_ID']
    env['PYTHONUNBUFFERED'] = '1'
    return rosenv.isolate(env, domain_id=int(domain))


_PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None).prctl if sys.platform.startswith('linux') else None


def _die_with_parent() -> None:
    """In the forked child: have Linux send SIGTERM when the parent dies.

    ``prctl`` is resolved before the fork, so the child only makes the one call.
    """
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class RosProcess:
    """One child process; a context manager that stops it on exit."""

    def __init__(
        self,
        command: Sequence[str],
        log_path: Path,
        env: Mapping[str, str] | None = None,
    ) -> None:
        """Start ``command`` with output to ``log_path`` (env: :func:`child_env` by default)."""
        self.command = list(command)
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, 'wb')  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(
            self.command,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=dict(env) if env is not None else child_env(),
            preexec_fn=_die_with_parent,
            start_new_session=True,  # a Ctrl-C in the terminal reaches the parent only
        )

    @classmethod
    def module(
        cls,
        module: str,
        params: Mapping[str, ParamValue],
        log_path: Path,
        remaps: Mapping[str, str] | None = None,
        env: Mapping[str, str] | None = None,
    ) -> RosProcess:
        """``python -m module --ros-args ...`` with this interpreter."""
        return cls([sys.executable, '-m', module, *ros_args(params, remaps)], log_path, env)

    @property
    def pid(self) -> int:
        """Process id."""
        return self.popen.pid

    def poll(self) -> int | None:
        """Exit code, None while running."""
        return self.popen.poll()

    def wait(self, timeout_s: float) -> int | None:
        """Exit code after at most ``timeout_s`` (None if still running)."""
        try:
            return self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def exit_reason(self) -> str | None:
        """None while it runs; else its exit code and the end of its log (what it said)."""
        code = self.popen.poll()
        if code is None:
            return None
        tail = self.log_text().strip()[-EXIT_LOG_CHARS:]
        module = self.command[2] if self.command[1:2] == ['-m'] else ''
        name = module.rsplit('.', 1)[-1] if module else Path(self.command[0]).name
        return f'{name} exited with code {code}; its log ({self.log_path}) ends:\n{tail}'

    def log_text(self) -> str:
        """Everything the child wrote so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def stop(self, grace_s: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``grace_s``); the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.popen.poll() is not None:
                break
            self.popen.send_signal(sig)
            deadline = time.monotonic() + grace_s
            while self.popen.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        code = self.popen.wait()
        self._log.close()
        return code

    def __enter__(self) -> RosProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
