"""launch/fleet.launch.py (launch is not installable here: checked statically, as cell's)."""

from __future__ import annotations

import ast
import py_compile

from node_harness import REPO

from helpers import calls

LAUNCH = REPO / 'launch' / 'fleet.launch.py'


def test_fleet_launch_compiles_and_names_installed_executables() -> None:
    py_compile.compile(str(LAUNCH), doraise=True)
    tree = ast.parse(LAUNCH.read_text())
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in names
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    setup = (REPO / 'setup.py').read_text()
    for exe in ('fleet_host', 'grasp_weight_node', 'sim_cell'):
        assert exe in strings and f"'{exe} = " in setup, exe
    assert {'grasp_weight_predictor', 'params.yaml', 'cells', 'model_path'} <= strings


def test_every_argument_is_declared_and_used() -> None:
    tree = ast.parse(LAUNCH.read_text())
    declared = {
        c.args[0].value
        for c in calls(tree, 'DeclareLaunchArgument')
        if isinstance(c.args[0], ast.Constant)
    }
    assert {'model_path', 'cells', 'params_file', 'state_root', 'one_process', 'sim'} == declared
    used = {
        c.args[0].value
        for c in calls(tree, 'LaunchConfiguration')
        if isinstance(c.args[0], ast.Constant)
    }
    assert declared == used
    for node in calls(tree, 'Node'):
        keywords = {k.arg for k in node.keywords}
        assert {'parameters', 'package', 'executable', 'name'} <= keywords
    # Cells are namespaced: every per-cell node takes namespace=cell.
    per_cell = [n for n in calls(tree, 'Node') if any(k.arg == 'namespace' for k in n.keywords)]
    assert len(per_cell) == 2


def test_the_cell_list_is_parsed_by_the_host_code() -> None:
    """The launch file and fleet_host share one parser (tested in test_fleet_host)."""
    source = LAUNCH.read_text()
    assert 'from trendid_ros.nodes.fleet_host import parse_cells' in source
    assert "parse_cells(LaunchConfiguration('cells').perform(context))" in source
