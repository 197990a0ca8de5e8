"""The ROS route: colcon builds the package into a workspace and `ros2 run` finds it there.

colcon (from PyPI) builds a copy of the package; the executables must land in
install/cnn_ibvs_ros/lib/cnn_ibvs_ros/ (where `ros2 run` looks) and the ament index marker,
package.xml, config/ and launch/ in share/.  One executable is then run from there.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = 'cnn_ibvs_ros'


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    ws = tmp_path_factory.mktemp('ws')
    tracked = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    for rel in tracked:
        src = ROOT / rel
        if src.is_file():
            dst = ws / 'src' / PKG / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get('AMENT_PREFIX_PATH', sys.prefix))
    result = subprocess.run([str(colcon), 'build'], cwd=ws, env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return ws


def test_install_layout_is_what_ros2_run_and_launch_expect(workspace):
    install = workspace / 'install' / PKG
    for exe in ('mh5_sim', 'pose_estimator', 'servo_controller', 'cnn_ibvs'):
        assert os.access(install / 'lib' / PKG / exe, os.X_OK), exe
    share = install / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    assert (share / PKG / 'package.xml').is_file()
    assert sorted(p.name for p in (share / PKG / 'config').glob('*.yaml')) == \
        sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    assert sorted(p.name for p in (share / PKG / 'launch').glob('*.launch.py')) == \
        sorted(p.name for p in (ROOT / 'launch').glob('*.launch.py'))
    assert (share / PKG / 'urdf' / 'mh5_camera.urdf').is_file()


def test_installed_executable_runs_from_the_install_tree(workspace):
    install = workspace / 'install'
    script = (f'. "{install}/setup.sh" && "{install}/{PKG}/lib/{PKG}/cnn_ibvs" --help && '
              f'python -c "import {PKG}, sys; sys.stdout.write({PKG}.__file__)"')
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}:{os.environ["PATH"]}')
    result = subprocess.run(['bash', '-c', script], cwd=workspace, env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'collect' in result.stdout and 'demo' in result.stdout
    assert str(install) in result.stdout.splitlines()[-1]
