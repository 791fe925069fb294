"""The README's `trendid` lines, run once per test session, in order, in one directory.

test_readme checks that each line exits 0, as a user pasting them in order sees it. The tests of
`trendid evaluate --quick`, `evaluate-lots --quick` and `bench --quick` check the output of the
README's own line for their command (run with the lines before it, in order), and run the
command themselves only when the README has no such line: each quick run happens once per
session instead of twice. Under pytest-xdist these tests carry the group :data:`GROUP`, so that
they meet in one worker (``--dist loadgroup``) and share its session.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

from helpers import BIN, REPO

GROUP = 'readme_quick_runs'
"""xdist group of every test that reads a :class:`QuickRuns`."""
TIMEOUT_S = 600.0
"""Bound on one command (only a failing one comes near it)."""


EMPTY_TRAY_FLOOR_MM = 400.0
"""The floor distance of :func:`write_empty_tray`'s camera (the simulated factories')."""


def write_empty_tray(path: Path, frames: int = 12) -> None:
    """A bag of an empty tray's depth frames on the cell camera's topic, as the README's
    ``ros2 bag record -o empty_tray /camera/depth/image_rect_raw`` records it."""
    import numpy as np
    from cell_bags import CellBag, write_cell_bag

    from trendid_ros.core.session import Session
    from trendid_ros.core.sim import SimConfig
    from trendid_ros.core.sim.camera import depth_image

    cfg = SimConfig(camera_height_mm=EMPTY_TRAY_FLOOR_MM)
    rng = np.random.default_rng(3)
    images = np.stack([depth_image(np.zeros((64, 64)), cfg, rng) for _ in range(frames)])
    t = 1.7e9 + 0.2 * np.arange(frames)
    empty = Session('empty_tray', images, np.full(frames, 20.0), np.full(frames, 0.5), t)
    write_cell_bag(path, empty, CellBag(camera_hz=0))


def readme_commands(text: str | None = None) -> list[list[str]]:
    """Every command of the README's ``bash`` blocks, split as a shell does."""
    text = (REPO / 'README.md').read_text() if text is None else text
    commands = []
    for block in re.findall(r'```bash\n(.*?)```', text, flags=re.S):
        for line in block.replace('\\\n', ' ').splitlines():
            if line.strip():
                commands.append(shlex.split(line))
    return commands


@dataclass(frozen=True)
class Ran:
    """One command and what it did."""

    command: list[str]
    result: subprocess.CompletedProcess[str]
    out: Path | None
    """Its ``--out`` file or folder (absolute), None if it has none."""


def _without_out(command: list[str]) -> tuple[list[str], str | None]:
    if '--out' not in command:
        return command, None
    i = command.index('--out')
    return command[:i] + command[i + 2 :], command[i + 1]


class QuickRuns:
    """The README's ``trendid`` lines (module docstring), run lazily, each at most once."""

    def __init__(self, root: Path, commands: list[list[str]]) -> None:
        """Run in ``root`` the ``trendid`` commands.

        ``root`` holds what the README's lines name: the shipped bags and models (linked in as
        ``bags`` and ``models``), and ``empty_tray``, the bag of an empty tray the README
        records for ``trendid calibrate-floor`` (:func:`write_empty_tray`).
        """
        self.root = root
        (root / 'bags').symlink_to(REPO / 'bags')
        (root / 'models').symlink_to(REPO / 'models')
        write_empty_tray(root / 'empty_tray')
        self.lines = [c for c in commands if c[0] == 'trendid']
        """The README's ``trendid`` lines, in order."""
        self._ran: list[Ran] = []
        self._own: dict[tuple[str, ...], Ran] = {}
        self._lock = threading.Lock()

    def _run(self, command: list[str]) -> Ran:
        env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')
        result = subprocess.run(
            command, cwd=self.root, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
        )
        _, out = _without_out(command)
        return Ran(command, result, None if out is None else self.root / out)

    def readme(self, through: int | None = None) -> list[Ran]:
        """The README's lines up to index ``through`` (default: all), run in order once."""
        last = len(self.lines) - 1 if through is None else through
        with self._lock:
            while len(self._ran) <= last:
                self._ran.append(self._run(self.lines[len(self._ran)]))
            return self._ran[: last + 1]

    def quick(self, *args: str) -> Ran:
        """``trendid ARGS --out FILE``: the README's line of that command, or a run of its own."""
        for i, line in enumerate(self.lines):
            rest, out = _without_out(line[1:])
            if rest == list(args) and out is not None:
                return self.readme(i)[i]
        with self._lock:
            if args not in self._own:
                out = self.root / 'own' / f'{args[0]}.json'
                out.parent.mkdir(exist_ok=True)
                self._own[args] = self._run(['trendid', *args, '--out', str(out)])
            return self._own[args]
