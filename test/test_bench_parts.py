"""The bench's own logic: percentiles, call counts, targets, /proc memory, configs."""

from __future__ import annotations

import os
import resource
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.bench.cli_help import bench_cli_help
from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.data import resized, scaled_calibration, upscale_factor
from trendid_ros.bench.errors import BenchError
from trendid_ros.bench.memory import status_mb
from trendid_ros.bench.report import checks, table
from trendid_ros.bench.timing import Timing, interleaved, time_calls, torch_threads
from trendid_ros.cli.main import SUBCOMMANDS, main
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.core.volume import footprint_volumes

DEPTHS = np.linspace(10.0, 50.0, 9)


def test_percentiles_are_numpy_linear_ones() -> None:
    t = Timing(np.arange(1.0, 101.0))
    assert t.p50 == pytest.approx(50.5)
    assert t.p99 == pytest.approx(99.01)
    assert t.n == 100


def test_time_calls_warms_up_then_times_each_call_once() -> None:
    seen: list[int] = []
    t = time_calls(seen.append, reps=7, warmup=3)
    assert seen == [0, 1, 2, 0, 1, 2, 3, 4, 5, 6]
    assert t.n == 7 and np.all(t.ms >= 0)
    assert t.cpu_ms is not None and len(t.cpu_ms) == 7 and np.all(t.cpu_ms >= 0)


def test_interleaved_alternates_blocks_and_times_every_call_once() -> None:
    seen: list[tuple[str, int]] = []
    t = interleaved(
        {
            'a': (lambda i: seen.append(('a', i)), 4),
            'b': (lambda i: seen.append(('b', i)), 2),
        },
        rounds=2,
        warmup=1,
    )
    assert seen == [('a', 0), ('b', 0), ('a', 0), ('a', 1), ('b', 0), ('a', 2), ('a', 3), ('b', 1)]
    assert (t['a'].n, t['b'].n) == (4, 2)


def test_torch_threads_restores_the_count() -> None:
    import torch

    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def _report(**changes: float) -> dict:
    r = {
        'decision': {
            'p99_ms': 2.0,
            'naive_p99_ms': 100.0,
            'batched_ratio_p99': 1.1,
            'large_ratio_p99': 1.2,
        },
        'update': {'p99_ms': 5.0, 'finetune_p99_ms': 400.0},
        'train': {'seconds': 50.0},
        'replay': {
            'realtime_factor': 150.0,
            'labelled_grasps_sent': 45.0,
            'labelled_grasps_seen': 45.0,
        },
        'node': {'rss_mb': 300.0},
        'fleet': {'rss_ratio': 1.1, 'p99_ratio': 1.2},
        'cli': {'help_s': 0.3},
        'world': {'grasp_cpu_s': 1.0, 'dataset_min_2_cores': 15.0},
        'machine': {
            'cpu_model': 'cpu',
            'cores': 2.0,
            'usable_cores': 2.0,
            'torch_version': '2',
            'threads': 2.0,
            'load_average_start': 0.1,
            'load_average_end': 0.2,
        },
        'quick': False,
    }
    for path, value in changes.items():
        section, key = path.split('__')
        r[section][key] = value
    return r


def test_all_targets_met() -> None:
    assert all(c['passed'] for c in checks(_report()))


@pytest.mark.parametrize(
    ('change', 'name'),
    [
        ({'decision__p99_ms': 3.5}, 'decision p99'),
        ({'decision__batched_ratio_p99': 1.31}, 'decision p99 / batched p99'),
        ({'decision__large_ratio_p99': 1.51}, 'decision 640x480 p99 / 64x64 p99'),
        ({'decision__naive_p99_ms': 39.0}, 'decision naive p99 / p99'),  # 19.5x < 20x
        ({'update__p99_ms': 10.5, 'update__finetune_p99_ms': 1000.0}, 'update p99'),
        ({'update__finetune_p99_ms': 245.0}, 'update fine-tune p99 / p99'),  # 49x
        ({'train__seconds': 61.0}, 'train seconds'),
        ({'replay__realtime_factor': 99.0}, 'replay real-time factor'),
        ({'replay__labelled_grasps_seen': 44.0}, 'replay labelled grasps seen'),
        ({'node__rss_mb': 501.0}, 'node RSS'),
        ({'train__seconds': float('nan')}, 'train seconds'),  # not measured: a miss
        ({'fleet__rss_ratio': 1.6}, 'fleet RSS N cells / 1 cell'),
        ({'fleet__p99_ratio': 2.1}, 'fleet cell p99 among N / alone'),
        ({'cli__help_s': 0.51}, 'trendid --help (slowest command)'),
        ({'world__grasp_cpu_s': 1.51}, 'world grasp CPU (MuJoCo, re-settle incl.)'),
        ({'world__dataset_min_2_cores': 20.5}, 'world 20 x 45 data set on 2 cores (est.)'),
    ],
)
def test_a_missed_target_is_the_only_miss(change: dict, name: str) -> None:
    report = _report(**change)
    missed = [c['name'] for c in checks(report) if not c['passed']]
    assert missed == [name]
    report['checks'] = checks(report)
    line = next(ln for ln in table(report).splitlines() if ln.startswith(name))
    assert line.rstrip().endswith('MISS')


def test_rss_of_this_process_matches_getrusage_peak() -> None:
    rss, peak = status_mb(os.getpid()), status_mb(os.getpid(), 'VmHWM')
    # ru_maxrss is the peak resident set in kB on Linux: the same figure as VmHWM
    assert peak == pytest.approx(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, rel=0.05
    )
    assert 1 < rss <= peak


def test_rss_of_a_missing_process_is_a_clear_error() -> None:
    with pytest.raises(BenchError, match='cannot read'):
        status_mb(2**22 + 12345)


def test_quick_config_is_smaller_and_bad_sizes_are_refused() -> None:
    full, quick = BenchConfig(), BenchConfig().quick()
    assert quick.decision_reps < full.decision_reps and quick.train_quick
    assert full.train_sessions_per_material * 2 * 45 == 900  # the paper-sized data
    with pytest.raises(ValueError, match='>= 1'):
        BenchConfig(decision_reps=0)
    with pytest.raises(ValueError, match='finetune_sessions'):
        BenchConfig(test_sessions_per_material=1, finetune_sessions=3)


def test_missing_bag_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'nope'
    argv = ['bench', '--quick', '--out', str(tmp_path / 'b.json'), '--bag', str(missing)]
    assert main(argv) == 2  # the script's exit code (test_foundation_cli runs the script)
    assert f'--bag {missing}: no such bag' in capsys.readouterr().err
    assert not (tmp_path / 'b.json').exists()


def test_large_frames_show_the_same_region_at_the_finer_scale() -> None:
    # A sim frame in 640 x 480 (bench.data.resized) at mm_per_px / 7.5: the model's centre
    # crop is the same region and the footprint holds the same material. Tolerances: the
    # nearest-neighbour upscale moves the footprint's edge by < 1 source pixel (of 24-36 per
    # side: ~3 %, measured 0.3-1.5 %) and the surface patch's edge likewise.
    cfg = SimConfig()
    cell = SimCell(cfg, 'f2', 'chili', seed=4)
    cal = cfg.calibration('f2')
    f = upscale_factor((64, 64), (480, 640))
    assert f == 7.5
    big_cal = scaled_calibration(cal, f)
    assert big_cal.mm_per_px * 480 == pytest.approx(cal.mm_per_px * 64)
    for _ in range(5):
        image, _t = cell.observe()
        big = resized(image, (480, 640))
        assert big.shape == (480, 640) and big.dtype == np.float32
        assert np.isnan(big).mean() == pytest.approx(np.isnan(image).mean(), abs=0.01)
        small_v = footprint_volumes(image, cal, DEPTHS)
        big_v = footprint_volumes(big, big_cal, DEPTHS)
        assert big_v.surface_mm == pytest.approx(small_v.surface_mm, abs=1.0)
        np.testing.assert_allclose(big_v.volume_mm3, small_v.volume_mm3, rtol=0.05)
        cell.grasp(30.0)


def test_cli_help_times_every_command_once_per_rep() -> None:
    r = bench_cli_help(BenchConfig(help_reps=1), SUBCOMMANDS)
    assert set(r['commands']) == {'trendid', *SUBCOMMANDS}
    assert r['help_s'] == max(c['wall_s'] for c in r['commands'].values())
    assert r['commands'][r['slowest']]['wall_s'] == r['help_s']
    assert all(c['wall_s'] > 0 and c['cpu_s'] >= 0 for c in r['commands'].values())
