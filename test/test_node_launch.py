"""The launch file and package.xml (launch is not installable here: the launch file is checked
statically, the nodes it starts are `nodes/cell_launch.py`'s, run by test_readme_commands)."""

from __future__ import annotations

import ast
import py_compile
import xml.etree.ElementTree as ET

import pytest
from node_harness import REPO

from helpers import calls
from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.cell_launch import ARGUMENTS, cell_nodes

LAUNCH = REPO / 'launch' / 'cell.launch.py'


def test_launch_file_compiles_and_starts_what_cell_launch_says() -> None:
    py_compile.compile(str(LAUNCH), doraise=True)
    source = LAUNCH.read_text()
    tree = ast.parse(source)
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in names
    assert 'from trendid_ros.nodes.cell_launch import ARGUMENTS, cell_nodes' in source
    # every argument declared from ARGUMENTS, read back by name, each spec one Node
    assert 'for name, (default, text) in ARGUMENTS.items()' in source
    assert 'LaunchConfiguration(name).perform(context) for name in ARGUMENTS' in source
    assert "'params.yaml'" in source and len(calls(tree, 'Node')) == 1
    setup = (REPO / 'setup.py').read_text()
    for spec in cell_nodes({'model_path': 'm.pt', 'sim': 'true'}, 'p.yaml'):
        assert f"'{spec.executable} = " in setup, spec.executable


def test_launch_arguments_reach_the_nodes() -> None:
    assert set(ARGUMENTS) == {
        'model_path',
        'params_file',
        'state_dir',
        'namespace',
        'use_sim_time',
        'autostart',
        'sim',
        'factory',
    }
    (node,) = cell_nodes({'model_path': 'm.pt'}, 'installed/params.yaml')
    assert (node.executable, node.name, node.namespace) == (
        'grasp_weight_node',
        'grasp_weight_predictor',
        '',
    )
    assert node.params_file == 'installed/params.yaml'
    assert node.parameters == {
        'model_path': 'm.pt',
        'state_dir': '',
        'use_sim_time': False,
        'autostart': True,
    }
    given = {
        'model_path': 'm.pt',
        'params_file': 'cell.yaml',
        'namespace': 'cell1',
        'use_sim_time': 'True',
        'autostart': 'false',
        'sim': 'true',
        'factory': 'f2',
        'state_dir': '/var/lib/trendid',
    }
    node, cell = cell_nodes(given, 'installed/params.yaml')
    assert node.params_file == cell.params_file == 'cell.yaml'
    assert node.namespace == cell.namespace == 'cell1'
    calibration = as_params(SimConfig().calibration('f2'))
    assert node.parameters == {
        'model_path': 'm.pt',
        'state_dir': '/var/lib/trendid',
        'use_sim_time': True,
        'autostart': False,
        **calibration,
    }
    assert cell.parameters == {'use_sim_time': True, 'factory': 'f2'}
    argv = node.argv()
    assert argv[:5] == ['--ros-args', '-r', '__node:=grasp_weight_predictor', '-r', '__ns:=/cell1']
    assert argv[5:7] == ['--params-file', 'cell.yaml'] and "model_path:='m.pt'" in argv
    for bad, why in (
        ({}, 'model_path is required'),
        ({'model_path': 'm.pt', 'sim': 'yes'}, 'sim'),
        ({'model_path': 'm.pt', 'cells': 'a'}, 'unknown launch arguments'),
    ):
        with pytest.raises(ValueError, match=why):
            cell_nodes(bad, 'p.yaml')


def test_package_xml_declares_every_ros_import() -> None:
    root = ET.parse(REPO / 'package.xml').getroot()
    depends = {e.text for e in root if e.tag in ('exec_depend', 'depend')}
    imported = set()
    for path in [*(REPO / 'trendid_ros').rglob('*.py'), LAUNCH]:
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                imported.add(n.module.split('.')[0])
            elif isinstance(n, ast.Import):
                imported.update(a.name.split('.')[0] for a in n.names)
    ros = {
        m
        for m in imported
        if m.endswith(('_msgs', '_srvs', '_interfaces'))
        or m in ('rclpy', 'launch', 'launch_ros', 'ament_index_python')
    }
    assert 'rclpy' in ros and 'launch_ros' in ros
    assert ros <= depends, ros - depends
    rosdep = {'numpy': 'numpy', 'cv2': 'opencv', 'matplotlib': 'matplotlib', 'tqdm': 'tqdm'}
    for module, key in rosdep.items():
        assert module in imported and f'python3-{key}' in depends, key
    xml_text = (REPO / 'package.xml').read_text()
    for pip_only in ('torch==2.13.0', 'rosbags', 'mcap'):  # documented, not rosdep keys
        assert pip_only in xml_text, pip_only
