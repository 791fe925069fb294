"""`WorldCell`: the MuJoCo granular cell, driven grasp by grasp like `SimCell`.

Cycle (the same as `core/sim/cell.py`): ``observe()`` waits the inter-grasp gap (the
moisture drifts, the pieces' friction and density follow), ray-casts the patch and returns its
depth image and time; ``grasp(depth_mm)`` lowers the factory's clamshell from the surface
reference (mean height of the image's centre patch, as the calibration says) to the insertion
depth, closes, lifts, holds, and returns the scale's reading of the mass between the jaws. The
held pieces are then laid back as a level layer over the patch and the pile re-settles (the
feeder's refill), so the patch never runs out.

Time gaps, pauses and the start time follow `SimCell` exactly. Independent random streams
(pour, relayer, camera, scale, moisture, time, placement) derive from ``seed``, so times and
the moisture's trajectory do not depend on the depths chosen. Same saved state + same depth
(+ same placement) = same held mass: MuJoCo is deterministic on one thread.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import FloatArray, ImageArray
from trendid_ros.core.sim.camera import depth_image
from trendid_ros.core.sim.cell import date_epoch_s  # the same shift start as SimCell
from trendid_ros.core.world.config import (
    ConditionConfig,
    DriftConfig,
    WorldConfig,
    WorldFileError,
)
from trendid_ros.core.world.model import (
    MM,
    PIECE_GROUP,
    Pieces,
    draw_pieces,
    model_xml,
)

FLOOR_CLEARANCE_MM = 0.3
"""The lips never go lower than this above the floor, mm."""
OVERCLOSE_MM = 2.0
"""The fingers' servo target lies this far past closed: they squeeze at the force limit."""


class WorldCellError(RuntimeError):
    """The cell was driven out of its cycle (grasp without a fresh observation)."""


class MoistureDrift:
    """Moisture along a trend with a wiggling velocity (`DriftConfig`'s formula)."""

    def __init__(
        self, cfg: DriftConfig, condition: ConditionConfig, rng: np.random.Generator
    ) -> None:
        self.cfg = cfg
        self._rng = rng
        lo, hi = cfg.moisture_range
        self.moisture = float(
            np.clip(condition.moisture + cfg.start_jitter * rng.standard_normal(), lo, hi)
        )
        """Moisture now."""
        self.rate_per_h = condition.rate_per_h * (
            1.0 + cfg.rate_jitter * float(rng.standard_normal())
        )
        """The session's mean moisture velocity, per hour."""
        self._sigma = cfg.wiggle_rel * abs(self.rate_per_h) + cfg.wiggle_floor_per_h
        self._wiggle = self._sigma * float(rng.standard_normal())

    def advance(self, dt_s: float) -> None:
        """Move dt_s seconds on (exact OU update of the wiggle, then the trend step)."""
        a = math.exp(-dt_s / self.cfg.wiggle_tau_s)
        v = self.rate_per_h + self._wiggle
        self._wiggle = a * self._wiggle + self._sigma * math.sqrt(1 - a * a) * float(
            self._rng.standard_normal()
        )
        lo, hi = self.cfg.moisture_range
        self.moisture = float(np.clip(self.moisture + v * dt_s / 3600.0, lo, hi))


@dataclass
class GraspOutcome:
    """What one grasp did, beyond the weight."""

    held_g: float
    """Mass between the jaws after the hold, g (the truth the scale reads)."""
    held: list[int]
    """Indices of the held pieces."""
    surface_mm: float
    """Surface reference the depth was measured from, mm above the floor."""
    tip_mm: float
    """Lowest lip height reached, mm above the floor."""
    ejected: int
    """Pieces outside the patch (or below the floor) after the grasp."""
    warnings: int
    """MuJoCo warnings raised during the grasp (instability, contact buffer, ...)."""
    max_speed_m_s: float
    """Largest piece speed during the grasp, m/s."""
    max_penetration_mm: float
    """Deepest contact penetration during the grasp, mm."""


Recorder = Callable[[str, 'WorldCell'], None]
"""Called at each grasp phase (``inserted``, ``closed``, ``lifted``) with the cell."""


class WorldCell:
    """One MuJoCo environment (factory, material, date), driven grasp by grasp."""

    def __init__(
        self,
        world: WorldConfig,
        factory: str,
        material: str,
        seed: int,
        condition: int | None = None,
        date: str | None = None,
    ) -> None:
        """Build the model and pour the patch.

        ``condition`` indexes the material's conditions (None: drawn from the seed).
        """
        self.world = world
        self.factory = factory
        self.material = material
        self.seed = seed
        self.date = date or world.session.start_date
        self.spec = world.material(material)
        self.gripper = world.gripper(factory)
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
        (
            rng_pour,
            self._rng_layer,
            self._rng_cam,
            self._rng_scale,
            rng_lat,
            self._rng_t,
            self._rng_place,
        ) = streams
        n_cond = len(self.spec.conditions)
        self.condition = int(rng_lat.integers(n_cond)) if condition is None else condition
        if not 0 <= self.condition < n_cond:
            raise WorldFileError(
                f'{world.where}: material {material} has conditions 0..{n_cond - 1}, '
                f'got {condition}'
            )
        cond = self.spec.conditions[self.condition]
        self._drift = MoistureDrift(world.drift, cond, rng_lat)
        self.pieces: Pieces = draw_pieces(world, self.spec, cond, rng_pour)
        self.model = mujoco.MjModel.from_xml_string(
            model_xml(world, self.spec, self.gripper, self.pieces)
        )
        self.data = mujoco.MjData(self.model)
        m = self.model
        n = len(self.pieces)
        self._bodies = np.array([m.body(f'piece{i}').id for i in range(n)])
        self._geoms = np.array([m.body_geomadr[b] for b in self._bodies])
        self._qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._bodies])
        self._vadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._bodies])
        rot = (self._vadr[:, None] + np.arange(3, 6)).ravel()
        arm = world.solver.rotational_armature * m.body_inertia[self._bodies].max(axis=1)
        m.dof_armature[rot] = np.repeat(arm, 3)
        self._scratch = mujoco.MjData(m)
        self._mass0 = m.body_mass[self._bodies].copy()
        self._inertia0 = m.body_inertia[self._bodies].copy()
        self._joint = {
            name: (m.joint(name).qposadr[0], m.joint(name).dofadr[0], m.actuator(name).id)
            for name in ('carriage', 'carriage_x', 'carriage_y', 'finger_left', 'finger_right')
        }
        self._apply_moisture()
        self.t_s = date_epoch_s(self.date) + float(self._rng_t.uniform(0.0, 3600.0))
        """Time of the latest observation, UNIX seconds."""
        self._started = False
        self._heights: FloatArray | None = None
        self.last: GraspOutcome | None = None
        """The latest grasp's outcome (None before the first)."""
        self._pour(rng_pour)

    # --- the cycle -------------------------------------------------------------------------

    @property
    def calibration(self) -> CellCalibration:
        """The factory's cell calibration (bags state it)."""
        return self.world.calibration(self.factory)

    def latent(self) -> FloatArray:
        """(3,) true physics now: moisture, friction, piece density kg/m^3."""
        m = self._drift.moisture
        return np.array([m, self.spec.friction_at(m), self.spec.density_at(m)])

    def observe(self) -> tuple[ImageArray, float]:
        """The patch's depth image (mm from the camera, NaN invalid) and its time (s)."""
        s = self.world.session
        if self._started:
            gap = s.cycle_s + float(self._rng_t.exponential(s.gap_mean_s))
            if self._rng_t.random() < s.pause_prob:
                gap += float(self._rng_t.uniform(*s.pause_s))
            self._drift.advance(gap)
            self._apply_moisture()
            self.t_s += gap
        self._started = True
        c = self.world.camera
        self._heights = self.height_mm(c.image_px, c.image_px, c.mm_per_px)
        return depth_image(self._heights, c, self._rng_cam), self.t_s

    def grasp(self, depth_mm: float) -> float:
        """Grasp the observed patch with insertion depth_mm; the scale's reading in grams."""
        if self._heights is None:
            raise WorldCellError('grasp() needs a fresh observe() first (one grasp per image)')
        if not math.isfinite(depth_mm) or depth_mm < 0:
            raise ValueError(f'insertion depth must be finite and >= 0 mm, got {depth_mm}')
        surface = self.surface_ref_mm(self._heights)
        offset = self._rng_place.normal(0.0, 0.5, size=2)
        out = self.run_grasp(surface, depth_mm, (float(offset[0]), float(offset[1])))
        self.last = out
        sc = self.world.scale
        w = out.held_g + sc.noise_g * float(self._rng_scale.standard_normal())
        if sc.quantum_g > 0:
            w = round(w / sc.quantum_g) * sc.quantum_g
        self.relayer(out.held)
        self._heights = None
        return max(0.0, w)

    @property
    def held_g(self) -> float:
        """True mass held by the latest grasp, g (what a load cell stream steps by)."""
        return self.last.held_g if self.last is not None else 0.0

    # --- geometry ----------------------------------------------------------------------------

    def height_mm(self, rows: int, cols: int, mm_per_px: float) -> FloatArray:
        """(rows, cols) surface height above the floor seen by the camera, mm (NaN: no hit).

        One ray per pixel from the camera (``height_mm`` above the patch centre) through the
        pixel's point on the floor (pixel size mm_per_px there); the gripper and the walls are
        hidden from the rays by geom group.
        """
        top = self.world.camera.height_mm * MM
        xs = (np.arange(cols) + 0.5 - cols / 2.0) * mm_per_px * MM
        ys = (np.arange(rows) + 0.5 - rows / 2.0) * mm_per_px * MM
        gx, gy = np.meshgrid(xs, ys)
        vec = np.stack([gx, gy, np.full_like(gx, -top)], axis=-1).reshape(-1, 3)
        vec /= np.linalg.norm(vec, axis=1, keepdims=True)
        n = rows * cols
        group = np.zeros(6, np.uint8)
        group[PIECE_GROUP] = 1
        geomid = np.zeros(n, np.int32)
        dist = np.zeros(n)
        mujoco.mj_multiRay(
            self.model,
            self.data,
            np.array([0.0, 0.0, top]),
            vec.ravel(),
            group,
            True,
            -1,
            geomid,
            dist,
            None,
            n,
            2.0 * top,
        )
        h = (top + dist * vec[:, 2]) / MM
        h[dist < 0] = np.nan
        out: FloatArray = h.reshape(rows, cols)
        return out

    def surface_ref_mm(self, heights: FloatArray) -> float:
        """Mean height over the centre patch (calibration.surface_patch_mm), mm."""
        c = self.world.camera
        half = max(1, round(c.surface_patch_mm / c.mm_per_px / 2.0))
        r0, c0 = heights.shape[0] // 2, heights.shape[1] // 2
        patch = heights[r0 - half : r0 + half, c0 - half : c0 + half]
        return float(np.nanmean(patch)) if np.isfinite(patch).any() else 0.0

    def piece_pos_mm(self) -> FloatArray:
        """(n, 3) piece centres, mm."""
        out: FloatArray = self.data.xpos[self._bodies] / MM
        return out

    def piece_mass_g(self) -> FloatArray:
        """(n,) piece masses now, g."""
        out: FloatArray = self.model.body_mass[self._bodies] * 1e3
        return out

    def pile_top_mm(self) -> float:
        """Highest point of any piece's bounding sphere, mm."""
        z = self.data.xpos[self._bodies, 2] + self.pieces.bounding_radius_m()
        return float(z.max() / MM)

    def gripper_pos_mm(self) -> tuple[float, float, float, float, float]:
        """(x, y, lip bottom z, left finger, right finger opening) of the gripper, mm."""
        q = self.data.qpos
        j = self._joint
        return (
            float(q[j['carriage_x'][0]] / MM),
            float(q[j['carriage_y'][0]] / MM),
            float(q[j['carriage'][0]] / MM),
            float(q[j['finger_left'][0]] / MM),
            float(q[j['finger_right'][0]] / MM),
        )

    # --- physics -------------------------------------------------------------------------

    def _apply_moisture(self) -> None:
        m = self._drift.moisture
        self.model.geom_friction[self._geoms, 0] = self.spec.friction_at(m)
        k = self.spec.density_at(m) / self.spec.density_kg_m3
        self.model.body_mass[self._bodies] = self._mass0 * k
        self.model.body_inertia[self._bodies] = self._inertia0 * k
        # The solver's constants (invweight0) must follow the masses, or contacts explode.
        mujoco.mj_setConst(self.model, self._scratch)

    def _set(self, name: str, pos_m: float, ctrl_m: float | None = None) -> None:
        qadr, vadr, act = self._joint[name]
        self.data.qpos[qadr] = pos_m
        self.data.qvel[vadr] = 0.0
        self.data.ctrl[act] = pos_m if ctrl_m is None else ctrl_m

    def _ctrl(self, name: str, value_m: float) -> None:
        self.data.ctrl[self._joint[name][2]] = value_m

    def _park(self) -> None:
        """Gripper open, high above the walls, centred."""
        g = self.gripper
        self._set('carriage', (self.world.patch.wall_mm + 20.0) * MM)
        self._set('carriage_x', 0.0)
        self._set('carriage_y', 0.0)
        self._set('finger_left', -g.stroke_mm * MM)
        self._set('finger_right', g.stroke_mm * MM)

    def _steps(self, seconds: float) -> int:
        return max(1, round(seconds / self.world.solver.timestep_s))

    def _run(self, steps: int) -> None:
        for _ in range(steps):
            mujoco.mj_step(self.model, self.data)

    def _lay(
        self,
        ids: list[int] | np.ndarray,
        z0_mm: float,
        rng: np.random.Generator,
        area_mm: tuple[float, float] | None = None,
    ) -> None:
        """Place pieces on a jittered lattice over the patch (or a centred ``area_mm``)."""
        ids = np.asarray(ids, dtype=np.int64)
        if not len(ids):
            return
        # A jittered lattice, every piece in a random orientation (as a feeder drops them;
        # pieces laid flat and parallel make degenerate contacts that spin up).
        r_max = float(self.pieces.bounding_radius_m()[ids].max() / MM)
        short = float(self.pieces.size_m[ids, :2].min(axis=1).max() / MM)
        pitch = 2.0 * short + 2.4 + 0.25 * (r_max - short)
        px, py = area_mm or self.world.patch.size_mm
        nx = max(1, int(px // pitch))
        ny = max(1, int(py // pitch))
        per_layer = nx * ny
        order = rng.permutation(len(ids))
        q = self.data.qpos
        for k, i in enumerate(ids[order]):
            layer, cell = divmod(k, per_layer)
            a, b = divmod(cell, nx)
            x = -px / 2 + (b + 0.5) * px / nx + rng.uniform(-0.5, 0.5)
            y = -py / 2 + (a + 0.5) * py / ny + rng.uniform(-0.5, 0.5)
            z = z0_mm + r_max + layer * (pitch + 0.3)
            quat = rng.standard_normal(4)
            quat /= np.linalg.norm(quat)
            a0 = self._qadr[i]
            q[a0 : a0 + 3] = np.array([x, y, z]) * MM
            q[a0 + 3 : a0 + 7] = quat
            self.data.qvel[self._vadr[i] : self._vadr[i] + 6] = 0.0

    def _pour(self, rng: np.random.Generator) -> None:
        """The feeder's pour: every piece laid in layers from the floor up, then settled."""
        self._park()
        self._lay(np.arange(len(self.pieces)), 0.0, rng)
        mujoco.mj_forward(self.model, self.data)
        self._run(self._steps(self.world.patch.pour_s))

    def pour_heap(self, column_mm: float, rng: np.random.Generator, layers: int = 3) -> None:
        """Pour every piece through a centred column_mm square (a heap, not a patch).

        ``layers`` lattice layers at a time, each batch settled for at least 0.2 s.
        """
        self._park()
        ids = np.arange(len(self.pieces))
        pitch = 2.0 * float(self.pieces.size_m[:, :2].min(axis=1).max() / MM) + 2.4
        batch = max(1, int(column_mm // pitch) ** 2 * layers)
        for start in range(0, len(ids), batch):
            top = self.pile_top_mm() if start else 0.0
            self._lay(ids[start : start + batch], top, rng, (column_mm, column_mm))
            mujoco.mj_forward(self.model, self.data)
            self._run(self._steps(max(self.world.patch.settle_s, 0.2)))
        self._run(self._steps(self.world.patch.pour_s))

    def ejected(self) -> int:
        """Pieces outside the patch by more than eject_margin_mm, or below the floor."""
        p = self.piece_pos_mm()
        px, py = self.world.patch.size_mm
        e = self.world.patch.eject_margin_mm
        out = (np.abs(p[:, 0]) > px / 2 + e) | (np.abs(p[:, 1]) > py / 2 + e) | (p[:, 2] < -e)
        return int(out.sum())

    def run_grasp(
        self,
        surface_mm: float,
        depth_mm: float,
        offset_mm: tuple[float, float] = (0.0, 0.0),
        record: Recorder | None = None,
    ) -> GraspOutcome:
        """The grasp motion from the current state (module docstring); nothing laid back."""
        g, dt_s = self.gripper, self.world.solver.timestep_s
        d = self.data
        top = self.pile_top_mm()
        tip = max(surface_mm - depth_mm, FLOOR_CLEARANCE_MM)
        z = surface_mm + g.approach_mm
        warn0 = sum(int(w.number) for w in d.warning)
        self._set('carriage', z * MM)
        self._set('carriage_x', offset_mm[0] * MM)
        self._set('carriage_y', offset_mm[1] * MM)
        self._set('finger_left', -g.stroke_mm * MM)
        self._set('finger_right', g.stroke_mm * MM)
        mujoco.mj_forward(self.model, d)
        vmax = 0.0
        pen = 0.0

        def step() -> None:
            nonlocal vmax, pen
            mujoco.mj_step(self.model, d)
            if d.ncon:
                pen = max(pen, -float(d.contact.dist[: d.ncon].min()))
            v = d.qvel[self._vadr[:, None] + np.arange(3)]
            vmax = max(vmax, float(np.sqrt((v * v).sum(axis=1)).max()))

        while z > tip:
            z = max(tip, z - g.descend_mm_s * dt_s)
            self._ctrl('carriage', z * MM)
            step()
        for _ in range(2):
            step()
        if record is not None:
            record('inserted', self)
        n = self._steps(g.close_s)
        for k in range(n):
            f = (k + 1) / n
            target = -g.stroke_mm * (1 - f) + OVERCLOSE_MM * f
            self._ctrl('finger_left', -target * MM)
            self._ctrl('finger_right', target * MM)
            step()
        if record is not None:
            record('closed', self)
        clear = top + g.lift_clear_mm
        while z < clear:
            z = min(clear, z + g.lift_mm_s * dt_s)
            self._ctrl('carriage', z * MM)
            step()
        for _ in range(self._steps(g.hold_s)):
            step()
        if record is not None:
            record('lifted', self)
        gx, gy, gz, _, _ = self.gripper_pos_mm()
        p = self.piece_pos_mm()
        inside = (
            (p[:, 2] > gz - 1.0)
            & (np.abs(p[:, 0] - gx) < g.gap_mm / 2 + g.stroke_mm)
            & (np.abs(p[:, 1] - gy) < g.width_mm / 2 + 2.0)
        )
        held = [int(i) for i in np.flatnonzero(inside)]
        warn = sum(int(w.number) for w in d.warning) - warn0
        return GraspOutcome(
            held_g=float(self.piece_mass_g()[held].sum()),
            held=held,
            surface_mm=surface_mm,
            tip_mm=tip,
            ejected=self.ejected(),
            warnings=warn,
            max_speed_m_s=vmax,
            max_penetration_mm=pen / MM,
        )

    def relayer(self, held: list[int]) -> None:
        """Lay the held (and any ejected) pieces back as a level layer, park, re-settle."""
        p = self.piece_pos_mm()
        px, py = self.world.patch.size_mm
        e = self.world.patch.eject_margin_mm
        lost = (np.abs(p[:, 0]) > px / 2 + e) | (np.abs(p[:, 1]) > py / 2 + e) | (p[:, 2] < -e)
        ids = sorted(set(held) | {int(i) for i in np.flatnonzero(lost)})
        self._park()
        if ids:
            rest = np.setdiff1d(np.arange(len(self.pieces)), ids)
            z = self.data.xpos[self._bodies[rest], 2] + self.pieces.bounding_radius_m()[rest]
            z0 = float(np.percentile(z, 90) / MM) if len(rest) else 0.0
            self._lay(ids, z0, self._rng_layer)
        mujoco.mj_forward(self.model, self.data)
        self._run(self._steps(self.world.patch.settle_s))

    # --- saved states ----------------------------------------------------------------------

    def snapshot(self) -> mujoco.MjData:
        """A copy of the physics state (restore with `restore`)."""
        copy = mujoco.MjData(self.model)
        mujoco.mj_copyData(copy, self.model, self.data)
        return copy

    def restore(self, state: mujoco.MjData) -> None:
        """Back to a saved physics state (the moisture's parameters are kept as now)."""
        mujoco.mj_copyData(self.data, self.model, state)
