"""The launch file (launch is not installable here: it must at least compile and match)."""

from __future__ import annotations

import ast
import py_compile

from node_harness import REPO


def test_launch_file_compiles_and_names_the_package_executables() -> None:
    path = REPO / 'launch' / 'cell.launch.py'
    py_compile.compile(str(path), doraise=True)
    tree = ast.parse(path.read_text())
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in names
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    setup = (REPO / 'setup.py').read_text()
    for exe in ('grasp_weight_node', 'sim_cell'):
        assert exe in strings and f"'{exe} = " in setup
    assert {'grasp_weight_predictor', 'params.yaml', 'model_path'} <= strings
