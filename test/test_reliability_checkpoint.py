"""Hostile and damaged checkpoints: refused with a clear CheckpointError, no code ever runs.

The code-carrying pickles are live: each test first proves that an ordinary unpickler *does*
run the payload (it creates a marker file), then that ``GraspModel.load`` refuses the same
file and the marker of that attempt does not exist afterwards. Every other case starts from a
real trained checkpoint and damages one thing.
"""

from __future__ import annotations

import copy
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from node_harness import tiny_model

from trendid_ros.core.model.errors import CheckpointError
from trendid_ros.core.model.grasp_model import GraspModel

pytestmark = pytest.mark.filterwarnings('ignore:Detected pickle protocol')


class Payload:
    """Unpickling this runs ``exec`` of code that creates ``marker`` (a __reduce__ gadget)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str]]:
        return (exec, (f'open({str(self.marker)!r}, "w").write("code ran")',))


def _blob() -> dict[str, Any]:
    """The real trained checkpoint's dict (read weights-only)."""
    return torch.load(tiny_model(), map_location='cpu', weights_only=True)


def _refused(path: Path, *words: str) -> str:
    with pytest.raises(CheckpointError) as e:
        GraspModel.load(path)
    msg = str(e.value)
    assert str(path) in msg, f'error does not name the file: {msg}'
    for w in words:
        assert w in msg, f'error {msg!r} does not say {w!r}'
    return msg


def test_the_real_checkpoint_loads() -> None:
    """Control for everything below: the undamaged file is accepted."""
    model = GraspModel.load(tiny_model())
    assert model.trend_dim == 2


@pytest.mark.parametrize('where', ['top', 'nested_in_info', 'instead_of_a_tensor'])
def test_torch_file_carrying_code_is_refused_and_the_code_never_runs(
    tmp_path: Path, where: str
) -> None:
    control, marker = tmp_path / 'control_ran', tmp_path / 'load_ran'
    blob: dict[str, Any] = _blob()
    for target, path in ((control, tmp_path / 'control.pt'), (marker, tmp_path / 'evil.pt')):
        evil = copy.copy(blob)
        if where == 'top':
            evil['x'] = Payload(target)
        elif where == 'nested_in_info':
            evil['info'] = {**blob['info'], 'seconds': Payload(target)}
        else:
            evil['feature_std'] = Payload(target)
        torch.save(evil, path)
    torch.load(tmp_path / 'control.pt', weights_only=False)  # an unsafe loader runs it
    assert control.read_text() == 'code ran'
    _refused(tmp_path / 'evil.pt', 'weights-only')
    assert not marker.exists(), 'GraspModel.load executed code from a checkpoint'


@pytest.mark.parametrize('protocol', [2, pickle.HIGHEST_PROTOCOL])
def test_plain_pickle_carrying_code_is_refused_and_the_code_never_runs(
    tmp_path: Path, protocol: int
) -> None:
    control, marker = tmp_path / 'control_ran', tmp_path / 'load_ran'
    pickle.loads(pickle.dumps({'format': 'x', 'p': Payload(control)}, protocol))
    assert control.exists()
    path = tmp_path / 'evil.pkl'
    path.write_bytes(pickle.dumps({'format': 'trendid_ros.grasp_model', 'p': Payload(marker)}))
    _refused(path, 'weights-only')
    assert not marker.exists(), 'GraspModel.load executed code from a pickle'


def test_whole_pickled_module_is_refused(tmp_path: Path) -> None:
    """A pickled nn.Module is code by reference: refused, not unpickled."""
    model = GraspModel.load(tiny_model())
    path = tmp_path / 'module.pt'
    torch.save({'format': 'trendid_ros.grasp_model', 'version': 1, 'head': model.head}, path)
    _refused(path, 'weights-only')


def _damaged(change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    blob = _blob()
    change(blob)
    return blob


def _set(*keys: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(blob: dict[str, Any]) -> None:
        target = blob
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value

    return change


def _drop(*keys: str) -> Callable[[dict[str, Any]], None]:
    def change(blob: dict[str, Any]) -> None:
        target = blob
        for k in keys[:-1]:
            target = target[k]
        del target[keys[-1]]

    return change


DAMAGE = {
    'head weight transposed': (_set('head', 'mlp.0.weight', value=torch.zeros(19, 64)), 'head'),
    'head weight missing': (_drop('head', 'mlp.2.weight'), 'head'),
    'unexpected head weight': (_set('head', 'mlp.9.weight', value=torch.zeros(3)), 'head'),
    'extractor conv reshaped': (
        _set('extractor', 'body.0.weight', value=torch.zeros(3, 3)),
        'extractor',
    ),
    'feature_std wrong length': (_set('feature_std', value=torch.ones(5)), 'feature_std'),
    'feature_std zero': (_set('feature_std', value=torch.zeros(17)), 'feature_std'),
    'feature_mean a list': (_set('feature_mean', value=[0.0] * 17), 'feature_mean'),
    'prior_cov wrong shape': (_set('prior_cov', value=torch.eye(3)), 'prior_cov'),
    'prior_mean NaN': (_set('prior_mean', value=torch.full((4,), float('nan'))), 'prior_mean'),
    'head weight Inf': (
        _set('head', 'mlp.4.bias', value=torch.full((18,), float('inf'))),
        'non-finite',
    ),
    'config trend_dim does not fit': (_set('config', 'trend_dim', value=3), 'does not fit'),
    'config unknown field': (_set('config', 'magic', value=1), 'magic'),
    'config wrong type': (_set('config', 'hidden', value='64'), 'hidden'),
    'sessions not a list': (_set('sessions', value={'a': 1}), 'sessions'),
    'calibrations missing': (_drop('calibrations'), 'calibrations'),
    'calibration unknown field': (
        _set('calibrations', value=[{'mm_per_px': 1.0, 'focal_px': 3.0}]),
        'calibrations[0]: unknown calibration field',
    ),
    'calibration out of range': (
        _set('calibrations', value=[{'floor_mm': -1.0}]),
        'floor_mm must be > 0',
    ),
    'session calibration index out of range': (
        _set('sessions', 0, 'calibration', value=99),
        'sessions[0].calibration must be -1 or an index',
    ),
    'format version 3': (_set('version', value=3), 'version 3'),
    'format version as text': (_set('version', value='1'), 'version'),
    'another format': (_set('format', value='some_other_model'), 'not a trendid_ros'),
    'no format key': (_drop('format'), 'not a trendid_ros'),
}


@pytest.mark.parametrize('case', list(DAMAGE))
def test_damaged_contents_are_refused_naming_the_problem(tmp_path: Path, case: str) -> None:
    change, word = DAMAGE[case]
    path = tmp_path / 'damaged.pt'
    torch.save(_damaged(change), path)
    _refused(path, word)


def test_a_bare_state_dict_is_not_a_model(tmp_path: Path) -> None:
    path = tmp_path / 'state_dict.pt'
    torch.save(_blob()['head'], path)
    _refused(path, 'not a trendid_ros')


def test_truncated_file_is_refused_at_every_tenth_and_the_last_byte(tmp_path: Path) -> None:
    data = Path(tiny_model()).read_bytes()
    cuts = sorted({0, 1, 100, len(data) - 1, *(len(data) * k // 10 for k in range(1, 10))})
    for cut in cuts:
        path = tmp_path / f'cut_{cut}.pt'
        path.write_bytes(data[:cut])
        _refused(path)
    assert len(cuts) >= 12


def test_random_bytes_and_a_zip_of_garbage_are_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    for n in (1, 17, 4096, 200_000):
        path = tmp_path / f'random_{n}.pt'
        path.write_bytes(rng.bytes(n))
        _refused(path)
    path = tmp_path / 'garbage.zip'
    with zipfile.ZipFile(path, 'w') as z:
        z.writestr('archive/data.pkl', rng.bytes(300))
        z.writestr('archive/version', '3\n')
    _refused(path)


def _member_data_ranges(path: Path) -> list[tuple[int, int]]:
    """Byte ranges of each zip member's stored data (after its local header)."""
    raw = path.read_bytes()
    out = []
    with zipfile.ZipFile(path) as z:
        for info in z.infolist():
            o = info.header_offset
            name_len = int.from_bytes(raw[o + 26 : o + 28], 'little')
            extra_len = int.from_bytes(raw[o + 28 : o + 30], 'little')
            begin = o + 30 + name_len + extra_len
            if info.compress_size:
                out.append((begin, begin + info.compress_size))
    return out


def test_a_flipped_bit_in_any_weight_or_record_is_refused(tmp_path: Path) -> None:
    """torch.load ignores the zip CRCs; the loader checks them, so no corruption loads."""
    src = Path(tiny_model())
    data = src.read_bytes()
    ranges = _member_data_ranges(src)
    rng = np.random.default_rng(3)
    for i in range(40):
        lo, hi = ranges[rng.integers(len(ranges))]
        pos = int(rng.integers(lo, hi))
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        path = tmp_path / f'flip_{i}.pt'
        path.write_bytes(bytes(bad))
        _refused(path, 'damaged')


def test_a_flipped_byte_anywhere_never_gives_another_error_or_bad_numbers(
    tmp_path: Path,
) -> None:
    data = Path(tiny_model()).read_bytes()
    rng = np.random.default_rng(4)
    refused = 0
    for i, pos in enumerate(rng.choice(len(data), size=40, replace=False)):
        bad = bytearray(data)
        bad[pos] ^= 0xFF
        path = tmp_path / f'flip_{i}.pt'
        path.write_bytes(bytes(bad))
        try:
            model = GraspModel.load(path)
        except CheckpointError as e:
            assert str(path) in str(e)
            refused += 1
            continue
        # The flip hit a byte no reader uses (a local header's padding, a comment).
        for t in (*model.head.state_dict().values(), model.feature_std):
            assert torch.isfinite(t).all()
    assert refused >= 30


def test_missing_file_and_directory_are_refused(tmp_path: Path) -> None:
    _refused(tmp_path / 'nope.pt', 'no such file')
    _refused(tmp_path, 'no such file')
