# mypy: disable-error-code="no-untyped-call"
"""The ROS side of :class:`~trendid_ros.nodes.params.NodeParams`, for the node only.

Each field's ``ParameterDescriptor`` (description, range or choices, read-only, from the
field's metadata), and declaring the parameters on a node: a start value rclpy refuses is a
:class:`NodeStartError` in the words of :func:`~trendid_ros.nodes.params.problems`, and the
whole set is checked by :func:`~trendid_ros.nodes.cell_calibration.check` (those problems
and the cell calibration's).
"""

from __future__ import annotations

import re
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

from trendid_ros.nodes.cell_calibration import CalibrationContext, check
from trendid_ros.nodes.node_start import NodeStartError
from trendid_ros.nodes.params import FIELDS, NodeParams, choice_text


def descriptor(name: str) -> ParameterDescriptor:
    """The ROS parameter descriptor of one field: description, range, read-only."""
    meta = FIELDS[name].metadata
    d = ParameterDescriptor(name=name, read_only=meta['read_only'])
    d.description = meta['description']
    if meta['choices']:
        d.additional_constraints = 'one of: ' + choice_text(meta['choices'])
    kind = FIELDS[name].type
    if meta['low'] is not None and kind == 'float':
        d.floating_point_range = [
            FloatingPointRange(from_value=float(meta['low']), to_value=float(meta['high']))
        ]
    elif meta['low'] is not None and kind == 'int':
        d.integer_range = [
            IntegerRange(from_value=int(meta['low']), to_value=int(meta['high']), step=1)
        ]
    return d


def start_refusal(name: str, e: Exception) -> str:
    """Why rclpy refused the start value of ``name`` (its exception ``e``), as problems says."""
    text = str(e)
    meta = FIELDS[name].metadata
    value = re.search(r'Invalid parameter value \((.*?)\) for parameter', text)
    typed = re.search(r"to '(.*?)' of type '(\w+)', expecting type '(\w+)'", text)
    if value is not None:
        return f'{name} = {value[1]} is outside [{meta["low"]}, {meta["high"]}]'
    if typed is not None:
        return f'{name} = {typed[1]!r} is a {typed[2].lower()}, expected a {typed[3].lower()}'
    return text


def declare(node: Node, name: str, default: Any) -> Any:
    """Declare one parameter on ``node``; its value."""
    try:
        return node.declare_parameter(name, default, descriptor(name)).value
    except (InvalidParameterValueException, InvalidParameterTypeException) as e:
        raise NodeStartError(f'parameter {name} refused: {start_refusal(name, e)}') from e


def param(node: Node, name: str, default: Any) -> Any:
    """The value of a parameter, declared on first use (a configure after a cleanup)."""
    if node.has_parameter(name):
        return node.get_parameter(name).value
    return declare(node, name, default)


def declare_all(
    node: Node,
    defaults: NodeParams,
    model_range_mm: tuple[float, float],
    model_region_mm: float,
    ctx: CalibrationContext,
) -> NodeParams:
    """Every parameter but ``model_path`` and ``autostart`` (taken from ``defaults``), checked.

    ``model_range_mm``, ``model_region_mm``: the model's trained depth range and region side,
    ``ctx``: what the calibration takes from the model
    (:func:`~trendid_ros.nodes.cell_calibration.check`).
    """
    values = {
        name: param(node, name, getattr(defaults, name))
        for name in FIELDS
        if name not in ('model_path', 'autostart')
    }
    p = defaults.replace(**values)
    bad = check(p, model_range_mm, model_region_mm, ctx)
    if bad:
        raise NodeStartError(
            '; '.join(f'parameter {name} refused: {reason}' for name, reason in bad.items())
        )
    return p
