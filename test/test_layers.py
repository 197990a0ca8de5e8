"""The package tree shows the architecture: each layer imports only itself and the layers below
(core < simulation < learning < control < nodes < tools), and only nodes and tools use rclpy."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'cnn_ibvs_ros'
LAYERS = ('core', 'simulation', 'learning', 'control', 'nodes', 'tools')
ROS_FREE = ('core', 'simulation', 'learning', 'control')


def _imports(path):
    """Module names a file imports (absolute imports only; the package uses no relative ones)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f'{path}: relative import'
            if node.module == 'cnn_ibvs_ros':
                yield from (f'cnn_ibvs_ros.{alias.name}' for alias in node.names)
            elif node.module:
                yield node.module


def _modules():
    return sorted(p for p in PACKAGE.rglob('*.py'))


def test_every_module_lives_in_a_layer():
    loose = [p.name for p in PACKAGE.glob('*.py') if p.name != '__init__.py']
    assert not loose, f'modules outside the layer packages: {loose}'
    assert sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != '__pycache__') \
        == sorted(LAYERS)


@pytest.mark.parametrize('path', _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_only_point_down(path):
    rel = path.relative_to(PACKAGE)
    if len(rel.parts) < 2:
        return
    layer = LAYERS.index(rel.parts[0])
    for name in _imports(path):
        parts = name.split('.')
        if parts[0] == 'cnn_ibvs_ros' and len(parts) > 1 and parts[1] in LAYERS:
            assert LAYERS.index(parts[1]) <= layer, \
                f'{rel} ({LAYERS[layer]}) imports {name} from the layer above'
        if rel.parts[0] in ROS_FREE:
            assert parts[0] not in ('rclpy', 'launch', 'launch_ros'), f'{rel} imports {name}'
