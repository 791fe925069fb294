"""The docs are in the repository, linked, and name what the code declares and holds.

docs/INTERFACE.md names every parameter, topic and diagnostics key; docs/ARCHITECTURE.md
lists every module of the tree and allows every import the packages make; every link, module
path and dotted module name in the hand-written docs resolves.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time

from helpers import REPO
from trendid_ros.nodes import diagnostics, topics
from trendid_ros.nodes.diagnostics import NodeStats, status_array
from trendid_ros.nodes.params import FIELDS

INTERFACE = (REPO / 'docs' / 'INTERFACE.md').read_text()
ARCHITECTURE = (REPO / 'docs' / 'ARCHITECTURE.md').read_text()


def test_readme_links_the_contract_in_the_repository() -> None:
    assert '](docs/INTERFACE.md)' in (REPO / 'README.md').read_text()


def test_nothing_points_outside_the_repository() -> None:
    tracked = subprocess.run(
        ['git', 'ls-files'], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    outside = '../' + 'shared'  # not spelled out, so this file does not match itself
    offenders = []
    for name in tracked:
        path = REPO / name
        if path.suffix in ('.py', '.md', '.yaml', '.xml', '.cfg', '.toml', '') and path.is_file():
            try:
                if outside in path.read_text():
                    offenders.append(name)
            except UnicodeDecodeError:
                continue
    assert offenders == []


def test_contract_names_every_parameter_topic_and_diagnostics_key() -> None:
    for name in FIELDS:
        assert f'| `{name}` |' in INTERFACE, name
    for name in (
        topics.IMAGE,
        topics.ROI,
        topics.WEIGHT,
        topics.EXECUTED_DEPTH,
        topics.INSERTION_DEPTH,
        topics.PREDICTION,
        topics.GRASP_PREDICTION,
        topics.TREND,
        topics.DIAGNOSTICS,
        topics.RESET_TREND,
    ):
        assert f'`{name}`' in INTERFACE, name
    arr = status_array('n', '/n', NodeStats(), {}, {}, Time())
    for kv in arr.status[0].values:
        assert f'`{kv.key}`' in INTERFACE, kv.key
    for reason in diagnostics.FAULTS:
        assert f'`{reason}`' in INTERFACE, reason


DOCS = (
    'README.md',
    *sorted(str(p.relative_to(REPO)) for p in (REPO / 'docs').glob('*.md')),
    'msg_schemas/README.md',
    'models/README.md',
    'bags/README.md',
)
"""The hand-written documents (docs/results/ holds generated reports, not checked here)."""
PACKAGE = REPO / 'trendid_ros'
PACKAGES = tuple(sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name[0] != '_'))
"""Every folder of the package (the layers, and ``dds`` for the profile), from the tree."""


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r'[^\w\- ]', '', heading.strip().lower()).replace(' ', '-')


def _anchors(path: Path) -> set[str]:
    text = re.sub(r'```.*?```', '', path.read_text(), flags=re.S)
    return {_slug(h) for h in re.findall(r'^#+ (.+)$', text, flags=re.M)}


def test_readme_links_results_and_architecture() -> None:
    readme = (REPO / 'README.md').read_text()
    for target in ('docs/RESULTS.md', 'docs/ARCHITECTURE.md', 'docs/RELIABILITY.md'):
        assert f']({target}' in readme, target


@pytest.mark.parametrize('doc', DOCS)
def test_every_link_resolves_to_a_file_and_heading(doc: str) -> None:
    source = REPO / doc
    links = re.findall(r'\]\(([^)\s]+)\)', source.read_text())
    assert doc not in ('README.md', 'docs/RESULTS.md') or links, doc
    for link in links:
        if re.match(r'[a-z]+://', link):
            continue
        target, _, anchor = link.partition('#')
        path = (source.parent / target).resolve() if target else source
        assert path.exists(), (doc, link)
        if anchor:
            assert anchor in _anchors(path), (doc, link, sorted(_anchors(path)))


def _named_paths(text: str) -> set[str]:
    """Paths under trendid_ros/ that a text names in backticks, e.g. `nodes/engine.py`."""
    found = re.findall(
        rf'`(?:trendid_ros/)?((?:{"|".join(PACKAGES)})/[\w/]*(?:\.py|\.xml|/))`', text
    )
    return set(found)


@pytest.mark.parametrize('doc', DOCS)
def test_every_module_path_named_exists(doc: str) -> None:
    missing = sorted(
        p for p in _named_paths((REPO / doc).read_text()) if not (PACKAGE / p).exists()
    )
    assert missing == [], (doc, missing)


def _resolves(dotted: str) -> bool:
    """`trendid_ros.bagio.read_session`, `nodes.bag_replayer.run_replay`: a module, then names."""
    parts = dotted.removeprefix('trendid_ros.').split('.')
    path = PACKAGE
    for i, part in enumerate(parts):
        if (path / part).is_dir():
            path = path / part
            continue
        if (path / f'{part}.py').is_file():
            module, rest = path / f'{part}.py', parts[i + 1 : i + 2]
        elif path != PACKAGE:  # a name the package's face exports
            module, rest = path / '__init__.py', [part]
        else:
            return False
        return all(re.search(rf'\b{name}\b', module.read_text()) for name in rest)
    return True


@pytest.mark.parametrize('doc', DOCS)
def test_every_dotted_module_name_resolves(doc: str) -> None:
    text = (REPO / doc).read_text()
    names = re.findall(r'(?<![\w.])(trendid_ros(?:\.\w+)+)', text)
    names += re.findall(rf'(?<![\w./])((?:{"|".join(PACKAGES)})(?:\.[a-z_]\w*){{2,}})', text)
    assert [n for n in names if not _resolves(n.rstrip('.'))] == [], doc


def _table(text: str, header: str) -> list[list[str]]:
    """The rows of the markdown table that starts with this header line, as cells."""
    lines = text[text.index(header) :].splitlines()[2:]
    rows = []
    for line in lines:
        if not line.startswith('|'):
            break
        rows.append([c.strip() for c in line.strip('|').split(' | ')])
    return rows


def test_architecture_module_map_lists_every_module() -> None:
    rows = _table(ARCHITECTURE, '| module | holds |')
    listed = [re.fullmatch(r'`([\w/.]+)`', row[0]) for row in rows]
    named = [m.group(1) for m in listed if m]
    assert len(named) == len(set(named)), 'a module listed twice'
    tree = {
        str(p.relative_to(PACKAGE))
        for p in (*PACKAGE.rglob('*.py'), *PACKAGE.rglob('*.xml'))
        if p.stat().st_size > 0
    }
    assert sorted(set(named) - tree) == [], 'listed, not in the tree'
    assert sorted(tree - set(named)) == [], 'in the tree, not in docs/ARCHITECTURE.md'


def _imports(package: str) -> set[str]:
    """The project packages a package's modules import (the package itself left out)."""
    found = set()
    for path in (PACKAGE / package).rglob('*.py'):
        text = path.read_text()
        found |= set(re.findall(r'^\s*(?:from|import) trendid_ros\.(\w+)', text, flags=re.M))
        found |= set(re.findall(r'^\s*from trendid_ros import (rosenv)\b', text, flags=re.M))
    return found - {package}


def test_architecture_layers_allow_every_import_made() -> None:
    rows = _table(ARCHITECTURE, '| layer | package | may import | what it holds |')
    layers = {}
    for row in rows:
        package = re.fullmatch(r'`trendid_ros/(\w+)/`', row[1])
        assert package, row
        layers[package.group(1)] = row[2]
    assert set(layers) == {p for p in PACKAGES if p != 'dds'}
    for package, allowed in layers.items():
        named = set(re.findall(r'`(\w+)`', allowed))
        assert _imports(package) <= named, (package, _imports(package) - named)
