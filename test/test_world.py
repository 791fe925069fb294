"""The MuJoCo granular cell (core/world): world files, the cell's cycle, sessions, bags.

A tiny world (config/worlds/tiny.yaml: ~60 pieces in a 30 mm patch, 3 grasps a session) keeps
this file cheap; the world's own figures are `trendid world-check`'s (docs/WORLD.md).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from trendid_ros.bagio import read_session
from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.world import bench_world
from trendid_ros.cli.main import main
from trendid_ros.core.cell_protocol import GraspCell
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.core.world import (
    WORLD_LATENT_NAMES,
    WorldCell,
    WorldCellError,
    WorldFileError,
    iter_world_sessions,
    load_world,
    parse_world,
    run_world_session,
    world_session_plans,
)
from trendid_ros.core.world.check import CheckConfig, check_depths
from trendid_ros.core.world.model import draw_pieces

WORLDS = REPO / 'config' / 'worlds'
TINY = WORLDS / 'tiny.yaml'


@pytest.fixture(scope='module')
def tiny_cell() -> WorldCell:
    return WorldCell(load_world(TINY), 'f1', 'green_onion', 5)


def test_the_shipped_world_has_three_factories_and_two_materials() -> None:
    world = load_world(WORLDS / 'default.yaml')
    assert world.factories == ('f1', 'f2', 'f3')
    assert sorted(world.materials) == ['chili', 'green_onion']
    assert world.solver.solver == 'PGS' and world.solver.iterations == 10
    assert len(world.digest) == 64
    cal = world.calibration('f2')
    assert (cal.footprint_length_mm, cal.footprint_width_mm) == (22.0, 26.0)
    assert cal.floor_mm == world.camera.height_mm
    cal.check_region(world.camera.image_px, world.camera.image_px)


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('patch: {sise_mm: [1, 2]}', "w.yaml.patch: unknown key(s) ['sise_mm']"),
        ('solver: {iterations: ten}', 'w.yaml.solver.iterations: must be an integer'),
        ('camera: {mm_per_px: -1}', 'w.yaml.camera.mm_per_px: must be > 0'),
        (
            'materials: {a: {shape: cube, conditions: [{moisture: 0, rate_per_h: 0}]}}',
            "w.yaml.materials.a.shape: must be one of ('capsule', 'box', 'ellipsoid')",
        ),
        ('materials: {a: {}}', 'w.yaml.materials.a.conditions: need at least one condition'),
        ('[1, 2]', 'w.yaml: must be a mapping'),
        ('a: [', 'w.yaml: not YAML'),
    ],
)
def test_a_bad_world_file_names_the_file_and_field(text: str, message: str) -> None:
    with pytest.raises(WorldFileError) as e:
        parse_world(text, 'w.yaml')
    assert message in str(e.value)


def test_the_piece_count_fills_the_layer_at_the_packing_the_pour_reaches() -> None:
    world = load_world(WORLDS / 'default.yaml')
    spec = world.material('green_onion')
    assert spec.packing < spec.pour_packing  # soft contacts pack denser than stated
    cond = spec.conditions[0]
    n = len(draw_pieces(world, spec, cond, np.random.default_rng(0)))
    stated = replace(spec, pour_packing=0.0)  # 0: the count from the stated packing
    n_stated = len(draw_pieces(world, stated, cond, np.random.default_rng(0)))
    assert n == pytest.approx(n_stated * spec.pour_packing / spec.packing, abs=1)
    with pytest.raises(WorldFileError, match=r'materials\.a\.pour_packing: must be in \[0, 1\)'):
        parse_world(
            'materials: {a: {pour_packing: 1.5, conditions: [{moisture: 0, rate_per_h: 0}]}}',
            'w.yaml',
        )


def test_the_published_world_check_is_of_the_shipped_world_file() -> None:
    # docs/WORLD.md's figures come from this report: re-run world-check when the file changes
    report = json.loads((REPO / 'docs' / 'results' / 'world_check.json').read_text())
    world = load_world(WORLDS / 'default.yaml')
    assert report['world_digest'] == world.digest
    assert len(report['cells']) == len(world.factories) * len(world.materials)
    assert report['warnings'] == 0


def test_the_check_measures_across_the_world_files_depth_range() -> None:
    world = load_world(WORLDS / 'default.yaml')
    s = world.session
    depths = check_depths(world, CheckConfig())
    assert s.depth_min_mm < depths[0] and depths[-1] < s.depth_max_mm
    assert list(depths) == sorted(depths) and len(depths) == 4
    assert check_depths(world, CheckConfig(depths_mm=(5.0, 9.0))) == (5.0, 9.0)


def test_an_unreadable_world_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(WorldFileError, match='cannot read the world file'):
        load_world(tmp_path / 'none.yaml')
    with pytest.raises(WorldFileError, match=r'grippers\.f1: the open gripper'):
        parse_world(TINY.read_text().replace('stroke_mm: 4.0', 'stroke_mm: 9.0'), 'x.yaml')


def _drive(cell: GraspCell, depths: list[float]) -> list[float]:
    """The closed loop's use of a cell: either simulator (typed by the protocol)."""
    weights = []
    for depth in depths:
        image, _ = cell.observe()
        cell.calibration.check_region(*image.shape)
        weights.append(cell.grasp(depth))
    return weights


def test_both_simulators_drive_through_the_cell_protocol(tiny_cell: WorldCell) -> None:
    sim = SimCell(SimConfig(), 'f1', 'chili', 0)
    assert len(_drive(sim, [20.0, 30.0])) == 2
    t0 = tiny_cell.t_s
    image, t1 = tiny_cell.observe()
    assert image.shape == (16, 16) and image.dtype == np.float32
    assert t1 == t0  # the first observation keeps the start time, as SimCell's
    floor = tiny_cell.world.camera.height_mm
    valid = image[np.isfinite(image)]
    assert valid.size > 0.8 * image.size
    assert np.all(valid < floor + 1) and np.all(valid > floor - 40)  # a 14 mm layer
    w = tiny_cell.grasp(8.0)
    assert w >= 0 and abs(w - tiny_cell.held_g) < 0.2  # scale noise 0.02 g
    with pytest.raises(WorldCellError):
        tiny_cell.grasp(8.0)  # one grasp per image
    image, t2 = tiny_cell.observe()
    assert t2 >= t1 + tiny_cell.world.session.cycle_s
    assert tiny_cell.latent().shape == (len(WORLD_LATENT_NAMES),)
    tiny_cell.grasp(5.0)


def test_same_state_and_depth_same_mass_and_deeper_holds_more(tiny_cell: WorldCell) -> None:
    tiny_cell.observe()
    heights = tiny_cell.height_mm(16, 16, 1.875)
    surface = tiny_cell.surface_ref_mm(heights)
    state = tiny_cell.snapshot()
    held = {}
    for depth in (2.0, 10.0, 10.0):
        tiny_cell.restore(state)
        out = tiny_cell.run_grasp(surface, depth)
        assert out.warnings == 0 and out.ejected <= 2  # a pinched piece may fly off
        held.setdefault(depth, []).append(out.held_g)
    tiny_cell.restore(state)
    assert held[10.0][0] == held[10.0][1]  # deterministic to the bit
    assert held[10.0][0] > held[2.0][0]
    tiny_cell.grasp(4.0)


def test_a_world_session_round_trips_through_simulate_world(tmp_path: Path) -> None:
    world = load_world(TINY)
    (plan,) = world_session_plans(world)
    want = run_world_session(world, plan)
    assert want.expected_g is None and want.latent is not None
    assert want.facts['simulator'] == 'mujoco_world' and want.facts['world'] == 'tiny'
    out = tmp_path / 'bags'
    args = ['simulate', '--world', str(TINY), '--out', str(out), '--cache', str(tmp_path / 'c')]
    assert main(args) == 0
    got = read_session(out / plan.name)
    assert got.report.paired == 3 and not got.rejections
    s = got.session
    assert s.facts == want.facts and s.calibration == want.calibration
    np.testing.assert_array_equal(s.images_mm, want.images_mm)  # the camera quantises to mm
    for name in ('depths_mm', 'weights_g', 'times_s', 'latent'):
        np.testing.assert_array_equal(getattr(s, name), getattr(want, name), err_msg=name)
    # the cached session is the same session: a second run reads it back
    assert main([*args[:4], str(tmp_path / 'again'), *args[5:]]) == 0
    again = read_session(tmp_path / 'again' / plan.name).session
    np.testing.assert_array_equal(again.weights_g, want.weights_g)


def test_pieces_thrown_out_are_laid_back(tiny_cell: WorldCell) -> None:
    for depth in (9.0, 6.0):
        tiny_cell.observe()
        tiny_cell.grasp(depth)
        assert tiny_cell.ejected() == 0  # the feeder's refill lays held and thrown pieces back
        assert tiny_cell.last is not None and tiny_cell.last.warnings == 0


def test_world_check_reports_its_figures_and_draws_a_grasp(tmp_path: Path) -> None:
    out, png = tmp_path / 'check.json', tmp_path / 'grasp.png'
    args = ['world-check', '--world', str(TINY), '--out', str(out), '--quick']
    assert main([*args, '--picture', str(png)]) == 0
    report = json.loads(out.read_text())
    (cell,) = report['cells']
    assert [d['depth_mm'] for d in cell['depths']] == [3.0, 10.0]
    assert all(len(d['held_g']) == 2 for d in cell['depths'])
    assert cell['bulk_density_g_cm3'] > 0 and cell['noise_floor_g'] >= 0
    assert cell['warnings'] == 0 and report['warnings'] == 0
    (heap,) = report['repose']
    assert heap['heap_height_mm'] > 0 and heap['ejected'] == 0
    assert png.read_bytes()[:4] == b'\x89PNG'


def test_the_bench_times_a_world_grasp_beside_a_closed_form_one() -> None:
    row = bench_world(BenchConfig(world_file=str(TINY), world_grasps=2, sim_grasps=3))
    assert row['grasps'] == 2 and row['pieces'] > 0
    assert row['grasp_cpu_s'] > 0 and row['sim_grasp_cpu_ms'] > 0
    assert row['dataset_min_2_cores'] > 0


def test_sessions_in_two_processes_are_the_sessions_run_here() -> None:
    world = load_world(TINY).with_session(sessions_per_material=2, grasps_per_session=2)
    here = list(iter_world_sessions(world, jobs=1))
    there = list(iter_world_sessions(world, jobs=2))
    assert [s.name for s in here] == [s.name for s in there] and len(here) == 2
    for a, b in zip(here, there, strict=True):
        np.testing.assert_array_equal(a.weights_g, b.weights_g)
        np.testing.assert_array_equal(a.images_mm, b.images_mm)
    with pytest.raises(WorldFileError, match=r'session\.grasps_per_session: must be >= 1'):
        world.with_session(grasps_per_session=0)
