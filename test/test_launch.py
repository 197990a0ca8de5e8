"""launch/servo.launch.py: checked statically everywhere, built where launch_ros is installed."""
import ast
import configparser
import importlib.util
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILE = ROOT / 'launch' / 'servo.launch.py'
NODES = ('mh5_sim', 'pose_estimator', 'servo_controller')
ARGUMENTS = {'start_sim', 'use_sim_time', 'model_path', 'crop_model_path', 'method', 'namespace',
             'camera_topic', 'robot_state_publisher'}
OPTIONAL = {'robot_state_publisher': 'robot_state_publisher'}   # executable -> its package


def _calls(tree, name):
    """Calls of ``name(...)`` (plain or attribute) anywhere in the module."""
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _keyword(call, name):
    return next((k.value for k in call.keywords if k.arg == name), None)


@pytest.fixture(scope='module')
def tree():
    source = LAUNCH_FILE.read_text(encoding='utf-8')
    compile(source, str(LAUNCH_FILE), 'exec')          # SyntaxError here fails every test
    return ast.parse(source)


def test_defines_generate_launch_description(tree):
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions


def test_starts_the_three_console_scripts(tree):
    executables = {_keyword(c, 'executable').value for c in _calls(tree, 'Node')}
    assert executables == set(NODES) | set(OPTIONAL)
    scripts = re.findall(r"'(\w+) = cnn_ibvs_ros\.", (ROOT / 'setup.py').read_text())
    assert set(NODES) <= set(scripts)
    for call in _calls(tree, 'Node'):
        assert _keyword(call, 'name').value == _keyword(call, 'executable').value
        executable = _keyword(call, 'executable').value
        package = _keyword(call, 'package')
        if executable in OPTIONAL:
            assert package.value == OPTIONAL[executable]
            assert _keyword(call, 'condition') is not None     # only when asked for
        else:
            assert package.id == 'PACKAGE'
    sim = next(c for c in _calls(tree, 'Node') if _keyword(c, 'executable').value == 'mh5_sim')
    assert _keyword(sim, 'condition') is not None          # start_sim:=false leaves it out


def test_declares_the_documented_arguments(tree):
    declared = {c.args[0].value for c in _calls(tree, 'DeclareLaunchArgument')}
    assert declared == ARGUMENTS
    for call in _calls(tree, 'DeclareLaunchArgument'):
        assert _keyword(call, 'description') is not None, call.args[0].value


@pytest.mark.parametrize('node', NODES)
def test_config_file_exists_with_an_entry_for_the_node(tree, node):
    assert node in {c.args[0].value for c in _calls(tree, 'node_config')}
    path = ROOT / 'config' / f'{node}.yaml'
    assert path.is_file(), f'{path} missing: the launch file reads it'
    document = yaml.safe_load(path.read_text(encoding='utf-8'))
    keys = [k for k in (node, '/' + node, '/**/' + node, '/**') if k in document]
    assert keys, f'{path}: no entry for {node}'
    assert isinstance(document[keys[0]]['ros__parameters'], dict)


def test_config_and_launch_files_are_installed():
    data_files = (ROOT / 'setup.py').read_text()
    assert "glob('config/*.yaml')" in data_files
    assert "glob('launch/*.launch.py')" in data_files
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / 'setup.cfg')
    assert cfg['install']['install_scripts'].endswith('lib/cnn_ibvs_ros')   # ros2 run finds them


def _load_launch_module(monkeypatch):
    pytest.importorskip('launch_ros')
    import ament_index_python.packages

    monkeypatch.setattr(ament_index_python.packages, 'get_package_share_directory',
                        lambda package: str(ROOT))
    spec = importlib.util.spec_from_file_location('servo_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _nodes(description):
    from launch.actions import GroupAction
    from launch_ros.actions import Node

    found = []
    for entity in description.entities:
        if isinstance(entity, GroupAction):
            found += [e for e in entity.get_sub_entities() if isinstance(e, Node)]
    return found


def test_generate_launch_description_where_launch_ros_is_installed(monkeypatch):
    module = _load_launch_module(monkeypatch)
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument

    description = module.generate_launch_description()
    arguments = {a.name: a for a in description.entities if isinstance(a, DeclareLaunchArgument)}
    assert set(arguments) == ARGUMENTS
    context = LaunchContext()
    for name in ('start_sim', 'model_path', 'crop_model_path', 'method', 'namespace',
                 'camera_topic'):
        arguments[name].visit(context)
    assert context.launch_configurations['start_sim'] == 'true'
    assert context.launch_configurations['model_path'] == ''
    assert context.launch_configurations['crop_model_path'] == ''     # the shipped crop stage
    assert context.launch_configurations['method'] == 'cnn_aligned'   # the shipped config's
    arguments['use_sim_time'].visit(context)
    assert context.launch_configurations['use_sim_time'] == 'true'   # follows start_sim

    nodes = {n.node_executable: n for n in _nodes(description)}
    assert set(nodes) == set(NODES) | set(OPTIONAL)
    assert nodes['mh5_sim'].condition.evaluate(context)
    context.launch_configurations['start_sim'] = 'false'
    assert not nodes['mh5_sim'].condition.evaluate(context)
