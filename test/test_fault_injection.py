"""Fault injection on the whole loop over DDS (`cnn_ibvs faults`): garbage frames, bad commands,
nodes killed and restarted mid-servo, a stopped clock.  Bounds on motion, the fault latch, and
recovery after re-enable; no timing is asserted (the machine may be loaded)."""
import json
import os
import subprocess
import sys

import pytest

from cnn_ibvs_ros.learning.checkpoint import DEFAULT_MODEL_PATH
from cnn_ibvs_ros.tools.processes import dds_environment

RESTART_STALL = 'waiting for estimates after restarting'   # (faults' error where no data came)
SCENARIOS = ('garbage', 'bad-commands', 'kill-estimator', 'kill-controller', 'restart-sim',
             'clock-stop')


@pytest.fixture(scope='module')
def report():
    if not (DEFAULT_MODEL_PATH.parent / 'base_frame.pt').is_file():
        pytest.skip('no shipped base-frame model')
    # The first round's base-frame model converges reliably in the nominal scene, which these
    # scenarios start from; the faults, not the network, are under test.
    model = DEFAULT_MODEL_PATH.parent / 'base_frame.pt'
    cmd = [sys.executable, '-m', 'cnn_ibvs_ros.tools.cli', 'faults', '--json', '--model',
           str(model), '--scenarios', *SCENARIOS]
    env = dds_environment(dict(os.environ, MUJOCO_GL=os.environ.get('MUJOCO_GL', 'egl')))
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    if result.returncode and RESTART_STALL in result.stdout:
        # Fast DDS 2.14 (the wheels') can fail to reclaim a SIGKILLed participant's shared-memory
        # port, and the restarted node then never talks (eProsima/Fast-DDS#5053; once in CI,
        # twenty-seventh round): the whole run once more, in the next domain.  Any other
        # failure, or that one twice, fails the tests.
        domain = int(env.get('ROS_DOMAIN_ID', '0'))
        env['ROS_DOMAIN_ID'] = str(domain % 101 + 1)
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads(result.stdout.splitlines()[-1])


def test_garbage_frames_do_not_move_a_converged_arm(report):
    for kind in ('noise', 'black', 'white'):
        assert report['garbage'][kind]['motion_mm'] < 2.0, report['garbage']


def test_bad_commands_do_not_move_the_arm(report):
    assert report['bad-commands']['motion_mm'] < 0.1, report['bad-commands']


@pytest.mark.parametrize('name, state', [('kill-estimator', 'fault'),
                                         ('kill-controller', 'disabled')])
def test_a_killed_node_stops_the_arm_and_nothing_moves_until_re_enabled(report, name, state):
    figures = report[name]
    assert figures['travel_after_kill_mm'] < 30.0, figures    # 15 mm target, frame-lag slack
    assert figures['state_after_restart'] == state, figures
    assert figures['travel_after_restart_mm'] < 0.5, figures
    assert figures['recovered_after_enable_s'] >= 0.0, figures  # converged after ~/enable


def test_a_restarted_simulator_is_not_servoed_without_re_enable(report):
    figures = report['restart-sim']
    assert figures['state_after_restart'] == 'fault', figures
    assert figures['travel_after_restart_mm'] < 0.5, figures


def test_a_stopped_clock_is_a_fault_and_diagnostics_keep_coming(report):
    figures = report['clock-stop']
    assert figures['state_after_resume'] == 'fault', figures
    assert figures['diagnostics_hz_in_outage'] > 0.0, figures


def test_controller_parameters_follow_the_checkpoint():
    if not (DEFAULT_MODEL_PATH.parent / 'base_frame.pt').is_file():
        pytest.skip('no shipped base-frame model')
    from cnn_ibvs_ros.learning.checkpoint import load_estimator
    from cnn_ibvs_ros.tools.faults import controller_parameters
    from cnn_ibvs_ros.control.servo_law import ServoConfig

    params = controller_parameters()
    estimator = load_estimator(None, 'cpu')
    assert params['reference_frame'] == estimator.reference_frame
    for i, name in enumerate(('x', 'y', 'z')):
        low, high = estimator.pose_ranges[name]
        assert params['trusted_min'][i] < low < high < params['trusted_max'][i]
    ServoConfig(**params)                       # a valid controller configuration


def test_memory_is_split_into_private_and_shared_memory():
    """The soak's figure of a leak is private memory; DDS shared-memory pages are apart."""
    import os
    from cnn_ibvs_ros.tools.faults import memory_mb

    mine = memory_mb(os.getpid())
    assert set(mine) == {'rss', 'private', 'shared_memory'}
    assert 0 < mine['private'] <= mine['rss'] and mine['shared_memory'] <= mine['rss']
    assert memory_mb(2**22 + 1) is None             # above Linux's pid_max: no such process


def test_the_soak_summary_takes_each_nodes_longest_lived_process():
    from cnn_ibvs_ros.tools.faults import soak_summary

    def mb(rss, private, shared):
        return {'rss': rss, 'private': private, 'shared_memory': shared}

    windows = [(0.0, [10.0, 12.0]), (30.0, [11.0]), (100.0, [20.0, 30.0])]
    samples = {'pose_estimator': [(1, mb(100, 50, 10)), (2, mb(90, 40, 5)), (2, None),
                                  (2, mb(99, 44, 5))],
               'servo_controller': [(3, mb(100, 40, 20)), (3, mb(120, 40, 40)),
                                    (3, mb(130, 42, 48))]}
    summary = soak_summary(windows, samples)
    estimator = summary['memory']['pose_estimator']
    assert estimator['samples'] == 2 and estimator['private'] == {
        'first_mb': 40.0, 'last_mb': 44.0, 'growth_pct': 10.0}
    controller = summary['memory']['servo_controller']
    assert controller['rss']['growth_pct'] == 30.0 and controller['private']['growth_pct'] == 5.0
    assert summary['latency_first_minute']['samples'] == 3
    assert summary['latency_last_minute']['p50_ms'] == 25.0
