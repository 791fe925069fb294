"""The launch file and package.xml (launch is not installable here: checked statically)."""

from __future__ import annotations

import ast
import py_compile
import xml.etree.ElementTree as ET

from node_harness import REPO

from helpers import calls

LAUNCH = REPO / 'launch' / 'cell.launch.py'


def test_launch_file_compiles_and_names_the_package_executables() -> None:
    py_compile.compile(str(LAUNCH), doraise=True)
    tree = ast.parse(LAUNCH.read_text())
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in names
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    setup = (REPO / 'setup.py').read_text()
    for exe in ('grasp_weight_node', 'sim_cell'):
        assert exe in strings and f"'{exe} = " in setup
    assert {'grasp_weight_predictor', 'params.yaml', 'model_path'} <= strings


def test_launch_arguments_reach_the_nodes() -> None:
    tree = ast.parse(LAUNCH.read_text())
    declared = {
        c.args[0].value
        for c in calls(tree, 'DeclareLaunchArgument')
        if isinstance(c.args[0], ast.Constant)
    }
    assert {
        'model_path',
        'params_file',
        'state_dir',
        'namespace',
        'use_sim_time',
        'autostart',
        'sim',
    } <= declared
    used = {
        c.args[0].value
        for c in calls(tree, 'LaunchConfiguration')
        if isinstance(c.args[0], ast.Constant)
    }
    assert declared == used  # every argument is used, none is undeclared
    nodes = calls(tree, 'Node')
    assert len(nodes) == 2
    for node in nodes:
        keywords = {k.arg for k in node.keywords}
        assert {'namespace', 'parameters', 'package', 'executable', 'name'} <= keywords
    source = LAUNCH.read_text()
    assert "'use_sim_time': sim_time" in source and 'value_type=bool' in source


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
