"""Shared test helpers: run the project's own console scripts as users do (and watch their
children); read launch files."""

from __future__ import annotations

import ast
import contextlib
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def script(name: str) -> str:
    """Path of a console script installed in the test interpreter's environment."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f'console script {name} not installed in {BIN}')
    return str(path)


def run(args: list[str], timeout: float = 300, **kw: object) -> subprocess.CompletedProcess[str]:
    """Run a command with the test's (DDS-isolated) environment, capturing text output."""
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        args, capture_output=True, text=True, timeout=timeout, env=dict(os.environ), **kw
    )


def calls(tree: ast.AST, name: str) -> list[ast.Call]:
    """Every call of the plain name ``name`` in a parsed file (e.g. a launch file's Node)."""
    return [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == name
    ]


def children_of(pid: int) -> list[int]:
    """Pids of the live children of ``pid`` (from /proc)."""
    out = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / 'stat').read_text()
            except OSError:
                continue
            if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def cmdline(pid: int) -> str:
    """The command line of ``pid`` ('' once it is gone)."""
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
    except OSError:
        return ''


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie does not)."""
    try:
        return 'zombie' not in Path(f'/proc/{pid}/status').read_text().lower()
    except OSError:
        return False


def note_children(pid: int, children: dict[int, str]) -> None:
    """Add the children of ``pid`` now (pid: command line) to ``children``.

    Read again each time: until its exec, a child shows its parent's command.
    """
    for child in children_of(pid):
        children[child] = cmdline(child) or children.get(child, '')


def run_watching(cmd: list[str]) -> tuple[int, str, str, dict[int, str]]:
    """Run ``cmd`` to its end; (exit code, stdout, stderr, every child seen meanwhile)."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children: dict[int, str] = {}
    out_parts: list[str] = []
    err_parts: list[str] = []
    readers = [
        threading.Thread(target=lambda f=f, o=o: o.extend(f), daemon=True)
        for f, o in ((p.stdout, out_parts), (p.stderr, err_parts))
    ]
    for r in readers:
        r.start()
    while p.poll() is None:
        note_children(p.pid, children)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(0.1)
    for r in readers:
        r.join()
    return p.returncode, ''.join(out_parts), ''.join(err_parts), children


def as_from_a_shell() -> None:
    """``preexec_fn`` for a child a user would start from a shell: SIGINT delivered, default.

    A test worker's own signal state (a disposition or a thread's blocked mask that another
    test's library left) is inherited across exec; a shell gives the default.
    """
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
