"""The node's cell calibration in force: what its features use, kept in step (ROS-free).

`CalibrationState` holds the context (`cell_calibration.CalibrationContext`: the model's
training calibrations, the newest accepted ``depth/camera_info`` focal length), the
calibration the parameters and that context resolve to, and the scale the cell states. One
per cell session (:mod:`.cell_session`). The node journals `stated` whenever it changes
(`Journal.note_calibration`), calls `use` after every checked parameter change, `for_image`
per image and `camera` per ``camera_info`` (which logs what it takes); a refusal is
`InputRejectedError`.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.nodes import topics
from trendid_ros.nodes.cell_calibration import (
    SCALE_DISAGREEMENT,
    CalibrationContext,
    check,
    describe,
    resolve,
    stated_mm_per_px,
)
from trendid_ros.nodes.diagnostics import NodeStats
from trendid_ros.nodes.params import NodeParams
from trendid_ros.nodes.ros_messages import InputRejectedError


class Logger(Protocol):
    """The two levels this module logs at (an rclpy node's logger)."""

    def info(self, message: str) -> object:
        """Log at INFO."""

    def warning(self, message: str) -> object:
        """Log at WARN."""


class CalibrationState:
    """The calibration of a configured node (module docstring)."""

    def __init__(self, ctx: CalibrationContext | None = None) -> None:
        """The state under ``ctx`` (the model's; no calibration in force until `use`)."""
        self.ctx = ctx or CalibrationContext()
        """What the calibration takes from the model and camera_info."""
        self.calibration: CellCalibration | None = None
        """The cell calibration the features use (None: a cnn model, or no scale yet)."""
        self.mm_per_px = 0.0
        """The scale the cell states (camera_info, else roi_mm_per_px; 0: none), mm/px."""
        self.stated: CellCalibration | None = None
        """The calibration the cell states, what the journal records: `calibration` for a
        model that sees volumes; for a cnn model the one its parameters and context resolve
        to (None: incomplete or invalid, which a cnn model does not need)."""
        self._camera_ignored = False

    def use(self, p: NodeParams, stats: NodeStats | None = None) -> str:
        """Put the calibration of ``p`` in force (checked before: `check`); what to log.

        ``stats``: where ``/diagnostics`` shows it (None: not shown yet, a session being
        prepared).
        """
        r = resolve(p, self.ctx)
        if self.ctx.uses_volume:
            self.calibration = self.stated = r.calibration()
        else:
            self.calibration = None
            try:
                self.stated = r.calibration()
            except CalibrationError:
                self.stated = None
        self.mm_per_px = stated_mm_per_px(p, self.ctx)
        text, source = describe(r, self.ctx)
        if stats is not None:
            stats.calibration, stats.calibration_source = text, source
        return f'cell calibration {text} ({source})'

    def refit_missing(self) -> str:
        """Why the journal refit cannot compute features yet ('' : it can)."""
        if self.calibration is None and self.ctx.uses_volume:
            return 'the camera scale is not known yet'
        return ''

    def for_image(self) -> CellCalibration | None:
        """The calibration an image's features use; InputRejectedError while there is none."""
        if self.calibration is None and self.ctx.uses_volume:
            raise InputRejectedError(
                'image_no_camera_scale',
                'the model computes footprint volumes and the camera scale is not known yet: '
                f'waiting for {topics.CAMERA_INFO}, or set roi_mm_per_px',
            )
        return self.calibration

    def camera(
        self,
        focal_px: float,
        p: NodeParams,
        model_range: tuple[float, float],
        model_region_mm: float,
        stats: NodeStats,
        log: Logger,
    ) -> None:
        """A ``camera_info`` focal length, logged when taken; InputRejectedError if refused.

        The scale is mm_per_px = floor_mm / f (`cell_calibration`), taken when f changed.
        """
        if focal_px == self.ctx.camera_focal_px:
            return
        ctx = dataclasses.replace(self.ctx, camera_focal_px=focal_px)
        r = resolve(p, ctx)
        if r.sources.get('mm_per_px') != 'camera_info':
            if not self._camera_ignored:
                log.warning(
                    f'{topics.CAMERA_INFO} ignored: the scale needs the floor distance '
                    '(calibration_floor_mm, or a model whose training calibrations share one)'
                )
            self._camera_ignored = True
            return
        scale = float(r.values['mm_per_px'])
        bad = check(p, model_range, model_region_mm, ctx)
        if bad:
            raise InputRejectedError(
                'camera_info_invalid',
                f'f {focal_px:.6g} px gives {scale:.6g} mm/px at the floor: '
                f'{"; ".join(bad.values())}; kept {stats.calibration}',
            )
        self.ctx = ctx
        self.use(p, stats)
        log.info(
            f'camera scale from {topics.CAMERA_INFO}: f {focal_px:.6g} px, {scale:.6g} mm/px; '
            f'cell calibration {stats.calibration}'
        )
        if p.roi_mm_per_px and abs(scale / p.roi_mm_per_px - 1.0) > SCALE_DISAGREEMENT:
            log.warning(
                f'{topics.CAMERA_INFO} gives {scale:.6g} mm/px, roi_mm_per_px is '
                f'{p.roi_mm_per_px:g}: the camera_info scale is used'
            )
