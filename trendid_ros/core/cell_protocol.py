"""`GraspCell`: what the closed loop, `sim_cell` and the demo need of a simulated cell.

Both the closed-form `core.sim.SimCell` and the MuJoCo `core.world.WorldCell` satisfy it: one
``observe()`` (the candidate region's depth image, mm from the camera, NaN invalid, and its
time, s), then one ``grasp(depth_mm)`` (the weighed result, g), repeated; the cell's
calibration, its environment (factory, material, seed, condition, date) and its true latent
state for evaluation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import FloatArray, ImageArray


class GraspCell(Protocol):
    """One simulated environment driven grasp by grasp (module docstring)."""

    factory: str
    material: str
    seed: int
    condition: int
    date: str
    t_s: float

    @property
    def calibration(self) -> CellCalibration:
        """The cell's camera scale, floor, footprint and depth reference."""
        ...

    def observe(self) -> tuple[ImageArray, float]:
        """The next candidate region's depth image (mm, NaN invalid) and its time (s)."""
        ...

    def grasp(self, depth_mm: float) -> float:
        """Grasp the last observed region at this insertion depth; the weight in grams."""
        ...

    def latent(self) -> FloatArray:
        """The true latent state now (evaluation only)."""
        ...


if TYPE_CHECKING:  # mypy checks that both simulated cells satisfy the protocol
    from trendid_ros.core.sim.cell import SimCell
    from trendid_ros.core.world.cell import WorldCell

    def _both_are_grasp_cells(a: SimCell, b: WorldCell) -> tuple[GraspCell, GraspCell]:
        return a, b
