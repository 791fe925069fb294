"""The picture of one MuJoCo world grasp (`trendid world-check --picture`).

The patch and the gripper before, during and after, drawn from the ray-cast depth and the
bodies' positions (matplotlib's Agg backend, headless: no OpenGL needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.world import WorldCell


def _snap(cell: WorldCell) -> dict[str, Any]:
    px = cell.world.patch.size_mm[0]
    return {
        'heights': cell.height_mm(96, 96, px / 96),
        'pieces': cell.piece_pos_mm().copy(),
        'radius': cell.pieces.size_m[:, 0] * 1e3,
        'gripper': cell.gripper_pos_mm(),
    }


def draw_grasp(cell: WorldCell, depth_mm: float, path: Path) -> None:
    """PNG of one grasp: top views (ray-cast heights) and side sections, four phases."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    cell.observe()
    c = cell.world.camera
    surface = cell.surface_ref_mm(cell.height_mm(c.image_px, c.image_px, c.mm_per_px))
    frames = [('before', _snap(cell))]
    out = cell.run_grasp(surface, depth_mm, record=lambda name, x: frames.append((name, _snap(x))))
    px, py = cell.world.patch.size_mm
    g = cell.gripper
    fig, axes = plt.subplots(2, 4, figsize=(14, 7))
    top = max(float(np.nanmax(f['heights'])) for _, f in frames)
    for k, (name, f) in enumerate(frames):
        ax = axes[0, k]
        im = ax.imshow(
            f['heights'],
            extent=(-px / 2, px / 2, -py / 2, py / 2),
            origin='lower',
            vmin=0,
            vmax=top,
            cmap='viridis',
        )
        gx, gy, gz, fl, fr = f['gripper']
        if gz < cell.world.patch.wall_mm:
            for x0 in (gx - g.gap_mm / 2 + fl - g.thickness_mm, gx + g.gap_mm / 2 + fr):
                ax.add_patch(
                    Rectangle(
                        (x0, gy - g.width_mm / 2),
                        g.thickness_mm,
                        g.width_mm,
                        color='red',
                        alpha=0.8,
                    )
                )
        ax.set_title(f'{name}: camera height map', fontsize=9)
        ax.set_xlabel('x (mm)')
        ax.set_ylabel('y (mm)')
        side = axes[1, k]
        p = f['pieces']
        sel = np.abs(p[:, 1] - gy) < 4.0
        for (x, _, z), r in zip(p[sel], f['radius'][sel], strict=True):
            side.add_patch(Circle((x, z), r, color='tan', ec='saddlebrown', lw=0.5))
        if gz < cell.world.patch.wall_mm:
            h = g.finger_height_mm
            lip = g.lip_length_mm
            left = gx - g.gap_mm / 2 + fl
            right = gx + g.gap_mm / 2 + fr
            side.add_patch(Rectangle((left - g.thickness_mm, gz), g.thickness_mm, h, color='red'))
            side.add_patch(Rectangle((right, gz), g.thickness_mm, h, color='red'))
            side.add_patch(Rectangle((left, gz), lip, g.thickness_mm, color='red'))
            side.add_patch(Rectangle((right - lip, gz), lip, g.thickness_mm, color='red'))
        side.axhline(surface, color='k', ls=':', lw=0.8)
        side.set_xlim(-px / 2, px / 2)
        side.set_ylim(0, top + g.lift_clear_mm + 30)
        side.set_aspect('equal')
        side.set_title(f'{name}: section |y| < 4 mm', fontsize=9)
        side.set_xlabel('x (mm)')
        side.set_ylabel('z (mm)')
    fig.colorbar(im, ax=axes[0, :].tolist(), shrink=0.8)
    fig.suptitle(
        f'world {cell.world.name}: {cell.factory} {cell.material}, insertion {depth_mm:g} mm '
        f'below the surface reference (dotted), held {out.held_g:.2f} g '
        f'({len(out.held)} pieces)'
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
