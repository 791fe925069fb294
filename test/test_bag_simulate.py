"""`trendid simulate` writes one bag per simulated session; the shipped bags are its output."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import REPO, run, script
from trendid_ros.bagio import read_session
from trendid_ros.cli.main import main
from trendid_ros.core.sim import SimConfig, generate_dataset

SMALL = ['--sessions', '1', '--grasps', '6', '--materials', 'chili', '--factories', '2']
SMALL += ['--image-size', '48']
SHIPPED = 'trendid simulate --out bags --sessions 2 --seed 0'


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob('*')) if p.is_file()
    }


def test_simulate_writes_the_simulated_sessions(tmp_path: Path) -> None:
    out = tmp_path / 'a'
    result = run([script('trendid'), 'simulate', '--out', str(out), '--seed', '3', *SMALL])
    assert result.returncode == 0, result.stderr
    assert f'to {out}' in result.stdout
    assert 'simulate: 100%' in result.stderr  # the progress bar
    cfg = SimConfig(
        seed=3,
        sessions_per_material=1,
        grasps_per_session=6,
        materials=('chili',),
        n_factories=2,
        image_px=48,
    )
    sessions = generate_dataset(cfg)
    assert sorted(p.name for p in out.iterdir()) == sorted(s.name for s in sessions)
    for want in sessions:
        r = read_session(out / want.name)
        got = r.session
        assert r.report.paired == 6 and not r.rejections
        assert got.facts == want.facts
        assert got.calibration == want.calibration == cfg.calibration(want.facts['factory'])
        np.testing.assert_array_equal(got.images_mm, want.images_mm)  # the sim quantises to mm
        for name in ('depths_mm', 'weights_g', 'times_s', 'latent', 'expected_g'):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    outs = {name: tmp_path / name for name in 'abc'}
    result = run([script('trendid'), 'simulate', '--out', str(outs['a']), '--seed', '3', *SMALL])
    assert result.returncode == 0, result.stderr
    # b in this process (another interpreter, hash seed and import order than a's), c too
    assert main(['simulate', '--out', str(outs['b']), '--seed', '3', *SMALL]) == 0
    assert main(['simulate', '--out', str(outs['c']), '--seed', '4', *SMALL]) == 0
    a, b, c = (_files(outs[k]) for k in 'abc')
    assert a == b
    assert [v for k, v in sorted(a.items()) if k.endswith('.mcap')] != [
        v for k, v in sorted(c.items()) if k.endswith('.mcap')
    ]


def test_simulate_refuses_to_overwrite_and_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # main() is what the script exits with (the script itself runs in the tests above)
    args = ['simulate', '--out', str(tmp_path), *SMALL]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 1
    assert 'bags exist already' in capsys.readouterr().err
    assert main(['simulate', '--out', str(tmp_path / 'x'), '--image-size', '4']) == 2
    assert 'image_px must be >= 8' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()


FLOAT = re.compile(r'-?\d+\.\d+(?:e[-+]?\d+)?')


def test_shipped_bags_are_what_the_readme_command_writes(tmp_path: Path) -> None:
    """bags/ holds what the README's command writes, to within the CPU's rounding.

    Bytes differ between CPUs (numpy's SIMD kernels round the last bit of exp and friends
    differently), so the bags are compared decoded: the same files; metadata (YAML parsed,
    since its line folding follows the digits) equal but for floats; floats within rtol
    1e-12; images (quantised to mm, NaN where invalid) off by at most 1 mm in at most 0.01%
    of the pixels. Byte-for-byte determinism on one machine is
    test_same_seed_same_bytes_other_seed_other_bytes.
    """
    readme = (REPO / 'bags' / 'README.md').read_text()
    assert SHIPPED in readme
    out = tmp_path / 'bags'
    args = SHIPPED.split()[2:]
    args[args.index('bags')] = str(out)
    result = run([script('trendid'), 'simulate', *args])
    assert result.returncode == 0, result.stderr
    shipped = {k: v for k, v in _files(REPO / 'bags').items() if k != 'README.md'}
    fresh = _files(out)
    assert sorted(shipped) == sorted(fresh)
    stale = f'bags/ is stale; delete the session folders and run: {SHIPPED}'
    for name in [k for k in fresh if k.endswith('metadata.yaml')]:
        want, got = (FLOAT.sub('#', json.dumps(yaml.safe_load(d[name]))) for d in (shipped, fresh))
        assert want == got, f'{name}: {stale}'
    assert sum(map(len, shipped.values())) < 4_000_000
    for name in sorted({k.split('/')[0] for k in shipped}):
        assert re.search(rf'`{name}/`', readme), name
        r = read_session(REPO / 'bags' / name)
        assert r.report.paired == 45 and r.report.unpaired_images == 0 and not r.rejections
        want, got = r.session, read_session(out / name).session
        assert got.facts == want.facts, f'{name}: {stale}'
        invalid = np.isnan(want.images_mm)  # the invalid pixels (0 in the bag)
        np.testing.assert_array_equal(np.isnan(got.images_mm), invalid, err_msg=stale)
        off = np.abs(got.images_mm - want.images_mm)[~invalid]
        assert off.max() <= 1 and np.count_nonzero(off) <= 1e-4 * off.size, f'{name}: {stale}'
        for field in ('depths_mm', 'weights_g', 'times_s', 'latent', 'expected_g'):
            np.testing.assert_allclose(
                getattr(got, field),
                getattr(want, field),
                rtol=1e-12,
                atol=1e-12,
                err_msg=f'{name} {field}: {stale}',
            )
