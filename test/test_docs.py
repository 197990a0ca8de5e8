"""No drift between the docs and the code: every documented `cnn_ibvs` command and flag exists,
every node parameter is documented in docs/nodes.md and every documented one is declared, and
the config files set exactly the declared parameters."""
import argparse
import importlib
import re
from pathlib import Path

import pytest
import yaml

from cnn_ibvs_ros.tools import cli

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / 'README.md'] + sorted((ROOT / 'docs').glob('*.md'))
COMMAND = re.compile(r'cnn_ibvs ([a-z][a-z-]*)')
FLAG = re.compile(r'(?<![\w-])(--[a-z][a-z0-9-]*)')


def _code_uses():
    """(doc, command, the rest of the line) of every `cnn_ibvs COMMAND` in code spans/blocks."""
    for doc in DOCS:
        in_block = False
        for line in doc.read_text().splitlines():
            if line.lstrip().startswith('```'):
                in_block = not in_block
                continue
            for match in COMMAND.finditer(line):
                in_span = line[:match.start()].count('`') % 2 == 1
                if in_block or in_span:
                    rest = line[match.end():]
                    following = COMMAND.search(rest)
                    yield doc.name, match.group(1), rest[:following.start()] if following else rest


def _parser(command):
    module = importlib.import_module(cli.COMMANDS[command][0])
    parser = argparse.ArgumentParser(prog=f'cnn_ibvs {command}')
    module.add_arguments(parser)
    return parser


def test_every_documented_command_and_flag_exists():
    parsers, checked = {}, 0
    for doc, command, rest in _code_uses():
        assert command in cli.COMMANDS, f'{doc}: unknown command `cnn_ibvs {command}`'
        parser = parsers.setdefault(command, _parser(command))
        if '`' in rest:
            rest = rest[:rest.index('`')]
        for flag in FLAG.findall(rest):
            assert flag in parser._option_string_actions, \
                f'{doc}: `cnn_ibvs {command}` has no option {flag}'
            checked += 1
    assert checked > 20   # the docs do show options


def _declared_parameters():
    """node name -> set of the parameters the node declares (from the code's tables)."""
    from cnn_ibvs_ros.nodes import pose_estimator_node, servo_controller_node, sim_node, sim_tf
    sim = set(sim_node.SIM_PARAMETERS) | set(sim_node.RUN_PARAMETERS) | \
        set(sim_node.SCENE_PARAMETERS) | set(sim_tf.PARAMETERS)
    source = Path(pose_estimator_node.__file__).read_text()
    estimator = set(re.findall(r"declare_parameter\('(\w+)'", source))
    controller = {name for name, _, _ in servo_controller_node._parameter_table()}
    return {'mh5_sim': sim, 'pose_estimator': estimator, 'servo_controller': controller}


def _documented_parameters():
    """node name -> parameter names in the node's parameter table(s) of docs/nodes.md."""
    text = (ROOT / 'docs' / 'nodes.md').read_text()
    sections = re.split(r'^## ', text, flags=re.M)
    found = {}
    for section in sections:
        node = re.search(r'\(`(mh5_sim|pose_estimator|servo_controller)`\)', section.split('\n')[0])
        if not node:
            continue
        names = set()
        for row in re.findall(r'^\| (`[^|]+`) \|', section, flags=re.M):
            names |= set(re.findall(r'`([a-z_]+)`', row))
        if node.group(1) == 'servo_controller':   # listed in a sentence there
            listed = re.search(r'Parameters \(`config/servo_controller.yaml`.*?:(.*?)\. The',
                               section, flags=re.S)
            names |= set(re.findall(r'`([a-z_]+)`', listed.group(1)))
        found[node.group(1)] = names
    return found


def test_every_parameter_is_documented_and_every_documented_one_exists():
    declared, documented = _declared_parameters(), _documented_parameters()
    assert set(documented) == set(declared)
    for node, names in declared.items():
        table = documented[node]
        assert names - table == set(), f'{node}: undocumented parameters {sorted(names - table)}'
        if node != 'servo_controller':   # its table also lists topics
            extra = {n for n in table - names if '/' not in n and not n.startswith('~')}
            topics_and_services = {n for n in extra if n in _topic_words()}
            assert extra - topics_and_services == set(), \
                f'{node}: documented but not declared: {sorted(extra - topics_and_services)}'


def _topic_words():
    return {'joint_states', 'robot_description', 'goal_image', 'cmd_twist'}


@pytest.mark.parametrize('node', ['mh5_sim', 'pose_estimator', 'servo_controller'])
def test_config_files_set_declared_parameters(node):
    config = yaml.safe_load((ROOT / 'config' / f'{node}.yaml').read_text())
    (key, values), = config.items()
    assert key == f'/**/{node}'
    names = set(values['ros__parameters'])
    unknown = names - _declared_parameters()[node]
    assert not unknown, f'config/{node}.yaml sets unknown parameters {sorted(unknown)}'
