"""The shift report page in a real headless browser (Debian's chromium): it loads, every
figure decodes, and the console stays clean.

The page's own script marks ``<body data-figures-loaded="K/N">`` on load (K of its N figure
images complete with a natural width > 0); chromium's ``--dump-dom`` gives the DOM after
load, and ``--enable-logging=stderr`` its console (a script error, a refused fetch or a
Content-Security-Policy violation is logged there as a CONSOLE line). A page with one figure
broken shows the check can fail.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import shift_data as sd

from trendid_ros.shift_report import TargetOptions, build_report

CHROMIUM_FLAGS = (
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
    '--hide-scrollbars',
    '--enable-logging=stderr',
    '--v=0',
)


def _chromium() -> str:
    path = shutil.which('chromium')
    assert path, 'chromium is missing: apt-get install -y chromium (.ci/run installs it)'
    return path


def _load(page: Path, profile: Path, *extra: str) -> tuple[str, list[str]]:
    """The DOM after load and the console lines chromium logged."""
    cmd = [_chromium(), *CHROMIUM_FLAGS, f'--user-data-dir={profile}', *extra]
    done = subprocess.run(
        [*cmd, '--dump-dom', page.resolve().as_uri()],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    console = [line for line in done.stderr.splitlines() if 'CONSOLE' in line]
    return done.stdout, console


@pytest.fixture(scope='module')
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('pages')
    shift = sd.simulate()
    sd.write_state_dir(shift, root / 'state')
    sd.write_bag(shift, root / 'bag')
    out = {}
    for name, source, options in (
        ('journal', root / 'state', TargetOptions(sd.TARGET_G, sd.TOL_G)),
        ('bag', root / 'bag', TargetOptions()),
    ):
        out[name] = root / f'{name}.html'
        out[name].write_text(build_report(source, options).html, encoding='utf-8')
    return out


@pytest.mark.parametrize('source', ['journal', 'bag'])
def test_the_page_and_every_figure_load_in_chromium(
    pages: dict[str, Path], source: str, tmp_path: Path
) -> None:
    dom, console = _load(pages[source], tmp_path / 'profile')
    assert console == [], console
    body = re.search(r'<body[^>]*>', dom)
    assert body is not None
    assert 'data-figures="6"' in body.group(0)
    assert 'data-figures-loaded="6/6"' in body.group(0), body.group(0)
    for key in ('weight', 'packs', 'success', 'cv', 'giveaway', 'trend'):
        assert f'id="fig-{key}"' in dom
    assert '87.5 % (70 of 80)' in dom
    assert '<table id="compliance">' in dom
    assert re.search(r'<tr data-lot="shift">.*?data-verdict="(complies|fails)"', dom)


def test_a_broken_figure_is_seen(pages: dict[str, Path], tmp_path: Path) -> None:
    html = pages['journal'].read_text(encoding='utf-8')
    start = html.index('data:image/svg+xml;base64,') + len('data:image/svg+xml;base64,')
    broken = tmp_path / 'broken.html'
    broken.write_text(html[:start] + 'bm90IGFuIFNWRw==' + html[html.index('"', start) :])
    dom, _ = _load(broken, tmp_path / 'profile')
    assert 'data-figures-loaded="5/6"' in dom
