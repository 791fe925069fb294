"""The node's cell calibration: from its parameters, the camera's CameraInfo and the model.

Each field of :class:`~trendid_ros.core.calibration.CellCalibration` comes from the first of

    mm_per_px         camera_info: floor_mm / f   >  roi_mm_per_px              >  the model's
    floor_mm          calibration_floor_mm                                      >  the model's
    footprint         calibration_footprint_length_mm and _width_mm (both), with
                      calibration_footprint_angle_deg                           >  the model's
    surface_patch_mm  calibration_surface_patch_mm                              >  the model's
    surface_ref       calibration_surface_ref                                   >  the model's

where a parameter at 0 (``''`` for the reference) leaves its field to the model, f is the
camera's focal length in pixels of the published image (CameraInfo ``K[0] / binning_x``: the
scale at the tray floor's distance), and "the model's" is the value every training
calibration of the checkpoint shares (:func:`training_values`; none when they differ, or
for a checkpoint without calibrations). The footprint is one unit: its length, width and
angle come together from the parameters or from the model. A model that sees no volumes
(inputs ``cnn``) ignores the calibration; for one that does, :func:`problems` names what is
missing (the scale may still come from ``camera_info`` once active) and what does not fit a
sized region of interest. ROS-free.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from typing import Any

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.nodes.params import NodeParams
from trendid_ros.nodes.params import problems as param_problems

FOOTPRINT = ('footprint_length_mm', 'footprint_width_mm', 'footprint_angle_deg')
"""The footprint's fields: set together (module docstring)."""

PARAMETER = {
    'mm_per_px': 'roi_mm_per_px',
    'floor_mm': 'calibration_floor_mm',
    'footprint_length_mm': 'calibration_footprint_length_mm',
    'footprint_width_mm': 'calibration_footprint_width_mm',
    'footprint_angle_deg': 'calibration_footprint_angle_deg',
    'surface_patch_mm': 'calibration_surface_patch_mm',
    'surface_ref': 'calibration_surface_ref',
}
"""The node parameter of each calibration field."""

CALIBRATION_PARAMETERS = frozenset(PARAMETER.values())
"""Parameters a change of which changes the calibration."""

SCALE_DISAGREEMENT = 0.01
"""camera_info and roi_mm_per_px further apart than this (relative) are logged (camera wins)."""


@dataclass(frozen=True)
class CalibrationContext:
    """What the node knows of the calibration besides its parameters."""

    inputs: str = 'cnn'
    """The model's ``ModelConfig.inputs``."""
    training: tuple[CellCalibration, ...] = ()
    """The model's training calibrations (``GraspModel.calibrations``)."""
    camera_focal_px: float = 0.0
    """f of the newest accepted ``camera_info``, pixels (0: none yet)."""

    @property
    def uses_volume(self) -> bool:
        """The model computes footprint volumes (it needs a calibration)."""
        return self.inputs != 'cnn'


@dataclass(frozen=True)
class Resolved:
    """The calibration of a set of parameters in a context (module docstring)."""

    values: dict[str, Any]
    """Field -> value of every field that has one."""
    sources: dict[str, str]
    """Field -> where its value came from: ``camera_info``, ``parameter`` or ``model``."""
    missing: tuple[str, ...] = field(default=())
    """Fields without a value, in `CellCalibration` order."""

    def calibration(self) -> CellCalibration | None:
        """The calibration (None if a field is missing); CalibrationError if it is invalid."""
        return None if self.missing else CellCalibration(**self.values)


def training_values(calibrations: tuple[CellCalibration, ...]) -> dict[str, Any]:
    """Field -> the value every calibration shares (the footprint only whole); {} for none."""
    if not calibrations:
        return {}
    out = {}
    for f in fields(CellCalibration):
        values = {getattr(c, f.name) for c in calibrations}
        if len(values) == 1:
            out[f.name] = values.pop()
    if not all(name in out for name in FOOTPRINT):
        for name in FOOTPRINT:
            out.pop(name, None)
    return out


def resolve(p: NodeParams, ctx: CalibrationContext) -> Resolved:
    """The calibration of ``p`` in ``ctx`` (module docstring: what comes from where)."""
    model = training_values(ctx.training)
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}

    def take(names: tuple[str, ...], given: bool) -> None:
        for name in names:
            if given:
                values[name], sources[name] = getattr(p, PARAMETER[name]), 'parameter'
            elif name in model:
                values[name], sources[name] = model[name], 'model'

    take(('floor_mm',), p.calibration_floor_mm > 0)
    take(FOOTPRINT, p.calibration_footprint_length_mm > 0 and p.calibration_footprint_width_mm > 0)
    take(('surface_patch_mm',), p.calibration_surface_patch_mm > 0)
    take(('surface_ref',), bool(p.calibration_surface_ref))
    floor = values.get('floor_mm')
    if ctx.camera_focal_px > 0 and floor is not None:
        values['mm_per_px'], sources['mm_per_px'] = floor / ctx.camera_focal_px, 'camera_info'
    else:
        take(('mm_per_px',), p.roi_mm_per_px > 0)
    order = [f.name for f in fields(CellCalibration)]
    missing = tuple(name for name in order if name not in values)
    return Resolved({k: values[k] for k in order if k in values}, sources, missing)


def stated_mm_per_px(p: NodeParams, ctx: CalibrationContext) -> float:
    """The scale the cell states (camera_info, else roi_mm_per_px), mm/px; 0: not stated.

    The region of interest is checked against the model's trained region at this scale only
    (a scale taken from the model says nothing about the camera).
    """
    r = resolve(p, ctx)
    stated = r.sources.get('mm_per_px') in ('camera_info', 'parameter')
    return float(r.values['mm_per_px']) if stated else 0.0


def problems(p: NodeParams, ctx: CalibrationContext) -> dict[str, str]:
    """Why the calibration of ``p`` cannot be used, by parameter name (empty: it can).

    Nothing for a model that sees no volumes. A missing scale is not a problem (camera_info
    may bring it once active; images wait for it); the other missing fields are, as one
    reason naming every parameter to set.
    """
    if not ctx.uses_volume:
        return {}
    out: dict[str, str] = {}
    length, width = p.calibration_footprint_length_mm, p.calibration_footprint_width_mm
    if (length > 0) != (width > 0):
        name = PARAMETER['footprint_width_mm' if length > 0 else 'footprint_length_mm']
        out[name] = (
            f'{name} is 0: a footprint given by parameters needs both '
            'calibration_footprint_length_mm and calibration_footprint_width_mm'
        )
    elif length == 0 and p.calibration_footprint_angle_deg != 0:
        out['calibration_footprint_angle_deg'] = (
            f'calibration_footprint_angle_deg = {p.calibration_footprint_angle_deg:g} with the '
            "model's footprint: set calibration_footprint_length_mm and _width_mm with it"
        )
    if out:
        return out
    r = resolve(p, ctx)
    absent = [PARAMETER[n] for n in r.missing if n not in ('mm_per_px', 'footprint_angle_deg')]
    if absent:
        n = len(ctx.training)
        why = (
            f'its {n} training calibrations differ in them'
            if n > 1
            else 'its checkpoint has no training calibration'
        )
        out[absent[0]] = (
            f'this model (inputs {ctx.inputs!r}) computes footprint volumes and {why}: set '
            f'{", ".join(absent)} to the cell calibration (docs/INTERFACE.md, Cell calibration)'
        )
        return out
    full = r if not r.missing else Resolved({**r.values, 'mm_per_px': 1.0}, r.sources)
    try:
        cal = full.calibration()
    except CalibrationError as e:
        return {_blame(r, e): str(e)}
    if cal is not None and 'mm_per_px' not in r.missing and p.roi_width and p.roi_height:
        try:
            cal.check_region(p.roi_height, p.roi_width)
        except CalibrationError as e:
            out[_blame(r, e)] = f'region of interest {p.roi.text()}: {e}'
    return out


def _blame(r: Resolved, e: CalibrationError) -> str:
    """The parameter a calibration error is reported under: the footprint's, else the ROI's."""
    if 'patch' in str(e):
        return PARAMETER['surface_patch_mm'] if r.sources.get('surface_patch_mm') else 'roi_width'
    if r.sources.get('footprint_length_mm') == 'parameter':
        return PARAMETER['footprint_length_mm']
    return 'roi_width'


def check(
    p: NodeParams,
    model_range_mm: tuple[float, float] | None,
    model_region_mm: float,
    ctx: CalibrationContext,
) -> dict[str, str]:
    """Every reason, by parameter name, why ``p`` cannot be used (empty: it can).

    `params.problems` (the region's scale at the stated scale), then the calibration's
    (:func:`problems`).
    """
    out = param_problems(p, model_range_mm, model_region_mm, stated_mm_per_px(p, ctx))
    if not any(name in out for name in CALIBRATION_PARAMETERS | {'roi_width', 'roi_height'}):
        for name, reason in problems(p, ctx).items():
            out.setdefault(name, reason)
    return out


def as_params(cal: CellCalibration) -> dict[str, float | str]:
    """The node parameters that state ``cal`` (the scale as ``roi_mm_per_px``)."""
    return {PARAMETER[name]: value for name, value in cal.to_dict().items()}


def describe(r: Resolved, ctx: CalibrationContext) -> tuple[str, str]:
    """``/diagnostics`` ``calibration`` and ``calibration_source`` of a resolved calibration.

    ``calibration``: the calibration in force as the JSON object bags carry (sorted keys),
    ``waiting for the camera scale (camera_info or roi_mm_per_px)``, or ``not used (model
    inputs cnn)``; ``calibration_source``: ``field source, ...`` of every field that has one.
    """
    sources = ', '.join(f'{name} {r.sources[name]}' for name in r.values)
    if not ctx.uses_volume:
        return 'not used (model inputs cnn)', sources
    if r.missing:
        missing = ', '.join(PARAMETER[name] for name in r.missing)
        if r.missing == ('mm_per_px',):
            return 'waiting for the camera scale (camera_info or roi_mm_per_px)', sources
        return f'incomplete: {missing} not set', sources
    return json.dumps(r.values, sort_keys=True), sources
