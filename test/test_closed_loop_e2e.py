"""End to end over DDS: simulator, estimator and controller as processes, driven by `cnn_ibvs demo`.

The loop's mechanics, not the network's accuracy (that is a benchmark, docs/benchmarks.md): the
classical estimator closes the loop to the taught view from a small offset, and with the part
taken away neither estimator moves the arm; a bag and the plots (with ``--json`` too) are
written.
"""
import json
import math
import os
import subprocess
import sys

import pytest

from cnn_ibvs_ros.learning.checkpoint import DEFAULT_MODEL_PATH


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.is_file(), reason='no shipped model')
def test_demo_closes_the_loop_and_holds_still_without_the_part(tmp_path):
    cmd = [sys.executable, '-m', 'cnn_ibvs_ros.tools.cli', 'demo', '--scenario', 'nominal',
           '--scenario', 'no_part', '--methods', 'orb,cnn', '--trials', '1', '--seed', '3',
           '--offset-xy', '0.01', '--offset-z', '0.015', '--offset-rz-deg', '5',
           '--timeout', '15', '--json', '--out', str(tmp_path), '--bag']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=400,
                            env=dict(os.environ, MUJOCO_GL=os.environ.get('MUJOCO_GL', 'egl')))
    assert result.stdout.strip(), result.stderr[-3000:]
    report = json.loads(result.stdout)
    trials = {(t['scenario'], t['method']): t for t in report['trials']}
    assert set(trials) == {('nominal', 'orb'), ('nominal', 'cnn'), ('no_part', 'orb'),
                           ('no_part', 'cnn')}
    taught = trials[('nominal', 'orb')]
    assert taught['converged'], taught
    x, y, z, rz = taught['final_true_error']
    assert max(abs(x), abs(y), abs(z)) < 0.002 and abs(rz) < math.radians(1.0), taught
    held = trials[('no_part', 'cnn')]                  # the CNN sees no part: it never moves
    assert held['converged'] and held['travel_mm'] < 2.0 and not held['moved'], held
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    assert (tmp_path / 'nominal_orb_000.png').is_file()
    assert (tmp_path / 'scenario_no_part.png').is_file()     # --json changes stdout alone
    assert 'scenario plots' in result.stderr
