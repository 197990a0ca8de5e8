"""End to end over DDS: simulator, estimator (shipped model) and controller as processes.

`cnn_ibvs demo` starts the three nodes, captures a goal image through the service, starts
from a small offset, enables the controller and waits for servo/converged; the final pose
is checked against the simulator's ground truth.
"""
import json
import math
import os
import subprocess
import sys

import pytest

from cnn_ibvs_ros.learning.checkpoint import DEFAULT_MODEL_PATH


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.is_file(), reason='no shipped model')
def test_demo_converges_from_a_small_offset(tmp_path):
    cmd = [sys.executable, '-m', 'cnn_ibvs_ros.tools.cli', 'demo', '--trials', '1', '--seed', '3',
           '--offset-xy', '0.01', '--offset-z', '0.015', '--offset-rz-deg', '5',
           '--timeout', '30', '--json', '--out', str(tmp_path), '--bag']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=240,
                            env=dict(os.environ, MUJOCO_GL=os.environ.get('MUJOCO_GL', 'egl')))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads(result.stdout)
    trial = report['trials'][0]
    assert trial['converged']
    x, y, z, rz = trial['final_true_error']
    assert max(abs(x), abs(y), abs(z)) < 0.002, trial
    assert abs(rz) < math.radians(1.0), trial
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    assert (tmp_path / 'trial_000.png').is_file()
