"""In-process tests of the servo_controller node: one rclpy Context per test (conftest)."""
import math
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from cnn_ibvs_ros.core.estimate import Estimate, reference_to_optical
from cnn_ibvs_ros.nodes.msg_conversions import (estimate_to_pose_cov_stamped, pose4_to_pose_stamped,
                                          twist_stamped_to_twist4)
from cnn_ibvs_ros.nodes.servo_controller_node import LATCHED_QOS, ServoControllerNode

GOAL = (0.0, 0.0, 0.30, 0.0)      # in the part frame
FRAME = 'part'
ZERO = (0.0, 0.0, 0.0, 0.0)


def at(dx=0.0, dy=0.0, dz=0.0, drz=0.0):
    return tuple(np.add(GOAL, (dx, dy, dz, drz)))


class Harness:
    """The node under test plus a probe node that feeds estimates and records every output."""

    def __init__(self, context, executor, early_goal=None, **overrides):
        self.probe = p = rclpy.create_node('probe', context=context)
        self.goal_pub = p.create_publisher(PoseStamped, 'pose_estimate/goal', LATCHED_QOS)
        if early_goal is not None:  # published before the controller exists
            self.goal_pub.publish(self.pose(early_goal))
        params = {'start_enabled': True, 'gains': [2.0, 2.0, 2.0, 2.0], 'input_timeout': 1.0,
                  'jump_tolerance': [0.05, 0.05, 0.05, 0.5]}
        params.update(overrides)
        self.node = ServoControllerNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.executor = executor
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.cmds, self.errors, self.converged, self.diags = [], [], [], []
        p.create_subscription(TwistStamped, 'cmd_twist', self.cmds.append, 10)
        p.create_subscription(TwistStamped, 'servo/error', self.errors.append, 10)
        p.create_subscription(Bool, 'servo/converged', lambda m: self.converged.append(m.data),
                              LATCHED_QOS)
        p.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, 10)
        self.current_pub = p.create_publisher(PoseWithCovarianceStamped,
                                              'pose_estimate/current', 10)
        self.enable_client = p.create_client(SetBool, 'servo_controller/enable')
        self.params_client = p.create_client(SetParameters, 'servo_controller/set_parameters')

    def spin_until(self, condition, timeout=5.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, 'timed out waiting for the node'
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    @staticmethod
    def pose(pose4, stamp_sec=0, frame_id=FRAME):
        msg = pose4_to_pose_stamped(pose4, frame_id=frame_id)
        msg.header.stamp.sec = stamp_sec
        return msg

    @staticmethod
    def estimate(pose4, stamp_sec=7, frame_id=FRAME, valid=True):
        msg = estimate_to_pose_cov_stamped(
            Estimate(np.asarray(pose4, dtype=float), valid, 1.0, frame_id))
        msg.header.stamp.sec = stamp_sec
        return msg

    def connect(self):
        """Wait until the probe's publishers are matched, so nothing sent is lost."""
        pubs = (self.current_pub, self.goal_pub, self.node._cmd_pub, self.node._error_pub,
                self.node._converged_pub, self.node._diag_pub)
        self.spin_until(lambda: all(pub.get_subscription_count() > 0 for pub in pubs))

    def send_goal(self, pose4=GOAL, frame_id=FRAME):
        self.goal_pub.publish(self.pose(pose4, frame_id=frame_id))
        self.spin_until(lambda: self.node._controller.goal is not None)

    def send_current(self, pose4, stamp_sec=7, **kw):
        """Publish one estimate and wait until the node has acted on it (its error appears).

        Right after enable an equal estimate goes first: nothing moves until two agree.
        """
        controller = self.node._controller
        first = controller.enabled and controller.trusted_pose is None and kw.get('valid', True)
        for _ in range(2 if first else 1):
            count = len(self.errors)
            self.current_pub.publish(self.estimate(pose4, stamp_sec, **kw))
            self.spin_until(lambda: len(self.errors) > count)

    def call(self, client, request):
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(request)
        self.spin_until(future.done)
        return future.result()

    def enable(self, on=True):
        reply = self.call(self.enable_client, SetBool.Request(data=on))
        assert reply.success
        return reply

    def wait_state(self, state, timeout=5.0):
        """Wait for a diagnostics message reporting ``state``; return its status."""
        def matching():
            return [d.status[0] for d in self.diags if values(d.status[0])['state'] == state]
        self.spin_until(matching, timeout)
        return matching()[-1]


@pytest.fixture
def harness(ros_context, executor):
    """``harness(**parameter_overrides)``: a connected Harness on the test's context."""
    def factory(**overrides):
        h = Harness(ros_context, executor, **overrides)
        h.connect()
        return h
    return factory


def values(status):
    return {kv.key: kv.value for kv in status.values}


def twist4(msg):
    return tuple(twist_stamped_to_twist4(msg))


def test_command_error_and_convergence(harness):
    h = harness(converge_cycles=2)
    h.send_goal()
    h.spin_until(lambda: h.converged == [False])  # latched initial value
    current = at(0.01, -0.02, 0.0, math.radians(-10.0))
    h.send_current(current)
    h.spin_until(lambda: h.cmds)
    cmd = h.cmds[-1]
    assert cmd.header.frame_id == 'camera_optical_frame'
    v_ref = (-0.02, 0.04, 0.0, 2.0 * math.radians(10.0))
    assert twist4(cmd) == pytest.approx(tuple(reference_to_optical(v_ref, current[3])))
    err = h.errors[-1]
    assert err.header.stamp.sec == 7 and err.header.frame_id == FRAME
    assert (err.twist.linear.x, err.twist.linear.y, err.twist.angular.z) == \
        pytest.approx((0.01, -0.02, math.radians(-10.0)))
    assert err.twist.angular.x == err.twist.angular.y == 0.0
    status = h.wait_state('servoing')
    assert status.level == DiagnosticStatus.OK
    assert status.name == '/servo_controller: servo' and status.hardware_id == 'mh5'
    assert float(values(status)['e_rz (rad)']) == pytest.approx(math.radians(-10.0))

    for _ in range(2):
        h.send_current(GOAL)
    h.spin_until(lambda: h.converged == [False, True])
    h.wait_state('converged')


def test_base_link_estimates_may_be_commanded_in_base_link(harness):
    h = harness(reference_frame='base_link', command_frame='base_link',
                trusted_min=[0.3, -0.1, 0.2, -math.pi], trusted_max=[0.5, 0.1, 0.5, math.pi])
    h.send_goal((0.40, 0.0, 0.35, 0.0), frame_id='base_link')
    h.send_current((0.41, 0.0, 0.35, 0.1), frame_id='base_link')
    h.spin_until(lambda: h.cmds)
    assert h.cmds[-1].header.frame_id == 'base_link'
    assert twist4(h.cmds[-1]) == pytest.approx((-0.02, 0.0, 0.0, -0.2))


def test_disable_sends_one_zero_then_stays_quiet(harness):
    h = harness()
    h.send_goal()
    h.send_current(at(0.02))
    h.spin_until(lambda: h.cmds)
    assert 'disabled' in h.enable(False).message
    h.spin_until(lambda: twist4(h.cmds[-1]) == ZERO)
    count = len(h.cmds)
    errors = len(h.errors)
    h.send_current(at(0.03))
    h.send_current(at(0.04))
    h.spin_for(0.2)
    assert len(h.cmds) == count  # no command while disabled, ...
    assert len(h.errors) == errors + 2  # ... but the error is still reported
    h.wait_state('disabled')

    h.enable()
    h.send_current(at(0.03))
    h.spin_until(lambda: len(h.cmds) > count)
    assert h.cmds[-1].twist.linear.y == pytest.approx(0.06)   # optical y = -reference x


def test_start_disabled_by_default(harness):
    h = harness(start_enabled=False)
    h.send_goal()
    h.send_current(at(0.02))
    h.spin_for(0.1)
    assert h.cmds == []
    h.wait_state('disabled')


def test_input_loss_latches_a_fault_until_enable(harness):
    h = harness(input_timeout=0.2)
    h.send_goal()
    h.send_current(at(0.02))
    h.spin_until(lambda: h.cmds)
    status = h.wait_state('fault')
    assert status.level == DiagnosticStatus.ERROR
    assert 'input lost' in status.message and 'call ~/enable' in status.message
    assert twist4(h.cmds[-1]) == ZERO
    count = len(h.cmds)
    h.send_current(at(0.02))                     # estimates are back: still stopped
    h.spin_for(0.2)
    assert len(h.cmds) == count
    h.enable()
    h.send_current(at(0.02))
    h.spin_until(lambda: len(h.cmds) > count and any(twist4(h.cmds[-1])))


def test_estimator_restart_is_a_fault(harness):
    h = harness()
    h.send_goal()
    for _ in range(3):
        h.send_current(at(0.02))
    h.spin_until(lambda: h.cmds)
    h.probe.destroy_publisher(h.current_pub)       # a new publisher numbers from 1 again
    h.current_pub = h.probe.create_publisher(PoseWithCovarianceStamped,
                                             'pose_estimate/current', 10)
    h.spin_until(lambda: h.current_pub.get_subscription_count() > 0)
    h.send_current(at(0.02))
    status = h.wait_state('fault')
    assert 'pose estimator restarted' in status.message
    assert twist4(h.cmds[-1]) == ZERO


def test_a_cleared_goal_during_motion_is_a_fault(harness):
    h = harness()
    h.send_goal()
    h.send_current(at(0.02))
    h.spin_until(lambda: h.cmds)
    h.goal_pub.publish(h.pose((math.nan,) * 4))
    assert 'goal disappeared' in h.wait_state('fault').message


def test_invalid_estimates_stop_once_and_recover(harness):
    h = harness(converge_cycles=1)
    h.send_goal()
    h.send_current(at(0.02))
    h.spin_until(lambda: h.cmds)
    count = len(h.cmds)
    h.current_pub.publish(h.estimate((math.nan,) * 4, valid=False))
    status = h.wait_state('untrusted')
    assert status.level == DiagnosticStatus.WARN and 'invalid' in status.message
    h.spin_until(lambda: len(h.cmds) == count + 1)
    assert twist4(h.cmds[-1]) == ZERO
    h.current_pub.publish(h.estimate(at(0.02), valid=False))
    h.spin_for(0.2)
    assert len(h.cmds) == count + 1            # one zero only
    h.send_current(at(0.0001))
    h.wait_state('converged')


def test_a_jump_the_commands_cannot_explain_is_refused(harness):
    h = harness(jump_tolerance=[0.005, 0.005, 0.005, 0.05], gains=[0.1, 0.1, 0.1, 0.1])
    h.send_goal()
    h.send_current(at(0.002))
    h.send_current(at(0.03))
    assert 'jumped' in h.wait_state('untrusted').message


def test_no_goal_is_a_warning_without_command(harness):
    h = harness()
    h.current_pub.publish(h.estimate(at(0.02)))
    assert h.wait_state('no_goal').level == DiagnosticStatus.WARN
    assert h.cmds == []


def test_goal_published_before_start_arrives_and_nan_goal_clears_it(harness):
    h = harness(early_goal=(0.01, 0.01, 0.3, 0.5))
    h.spin_until(lambda: h.node._controller.goal is not None)
    assert h.node._controller.goal == pytest.approx((0.01, 0.01, 0.3, 0.5))
    h.goal_pub.publish(h.pose((math.nan, 0.0, 0.0, 0.0)))
    h.spin_until(lambda: h.node._controller.goal is None)
    h.wait_state('idle')                        # nothing had moved: no fault


def test_estimate_in_another_frame_is_refused(harness):
    h = harness()
    h.send_goal()
    h.current_pub.publish(h.estimate(at(0.02), frame_id='goal_camera'))
    assert "frame 'goal_camera'" in h.wait_state('untrusted').message
    assert h.cmds == [] and h.errors == []


def test_a_stopped_clock_is_detected_on_wall_time_and_diagnostics_keep_flowing(harness):
    h = harness(use_sim_time=True, input_timeout=0.3)
    clock_pub = h.probe.create_publisher(Clock, '/clock', 10)
    h.spin_until(lambda: clock_pub.get_subscription_count() > 0)
    clock = Clock()
    clock.clock.sec = 100
    clock_pub.publish(clock)
    h.spin_until(lambda: h.node.get_clock().now().nanoseconds == 100 * 10**9)
    h.send_goal()
    h.send_current(at(0.02), stamp_sec=100)
    h.spin_until(lambda: h.cmds)
    start = time.monotonic()
    h.wait_state('fault', timeout=3.0)           # no more /clock, no more estimates
    assert time.monotonic() - start < 1.5
    count = len(h.diags)
    h.spin_until(lambda: len(h.diags) >= count + 2, timeout=3.5)   # 1 Hz, /clock stopped


def test_bad_parameters_are_rejected(harness):
    h = harness()
    bad = [Parameter('gains', value=[1.0, -1.0, 1.0, 1.0]),
           Parameter('gains', value=[1e6, 1.0, 1.0, 1.0]),
           Parameter('max_speed', value=[0.1, 0.1, 0.1]),
           Parameter('max_speed', value=[1.0, 0.1, 0.1, 0.5]),
           Parameter('max_linear_speed', value=0.0),
           Parameter('max_linear_speed', value=1.0),
           Parameter('input_timeout', value=0.0),
           Parameter('input_timeout', value=1e9),
           Parameter('watchdog_rate', value=-1.0),
           Parameter('watchdog_rate', value=1.0),       # < 2 / input_timeout
           Parameter('jump_tolerance', value=[1.0, 0.01, 0.01, 0.1]),
           Parameter('command_frame', value='base_link'),   # estimates are in 'part'
           Parameter('hardware_id', value=''),
           Parameter('start_enabled', value=True)]  # read-only
    for param in bad:
        result = h.node.set_parameters([param])[0]
        assert not result.successful and param.name in result.reason, (param.name, result.reason)
    # the same check over the ROS service, and a good value is applied to the controller
    negative = Parameter('tolerances', value=[0.001, 0.001, 0.001, -0.1])
    reply = h.call(h.params_client,
                   SetParameters.Request(parameters=[negative.to_parameter_msg()]))
    assert not reply.results[0].successful
    assert h.node.set_parameters([Parameter('gains', value=[1.0, 1.0, 1.0, 0.5])])[0].successful
    assert h.node._controller.config.gains == (1.0, 1.0, 1.0, 0.5)
    assert h.node._controller.config.converge_on_mean
    assert h.node.set_parameters([Parameter('converge_on_mean', value=False)])[0].successful
    assert not h.node._controller.config.converge_on_mean


def test_invalid_startup_parameter_raises(ros_context):
    with pytest.raises(ValueError, match='max_speed'):
        ServoControllerNode(context=ros_context, parameter_overrides=[
            Parameter('max_speed', value=[0.1, 0.1, -0.1, 0.6])])
    with pytest.raises(ValueError, match='thread_priority must be 0'):
        ServoControllerNode(context=ros_context, parameter_overrides=[
            Parameter('thread_priority', value=99)])


def test_command_is_stamped_with_the_node_clock(harness):
    h = harness(use_sim_time=True)
    clock_pub = h.probe.create_publisher(Clock, '/clock', 10)
    msg = Clock()
    msg.clock.sec = 1234
    h.spin_until(lambda: clock_pub.get_subscription_count() > 0)
    clock_pub.publish(msg)
    h.spin_until(lambda: h.node.get_clock().now().nanoseconds == 1234 * 10**9)
    h.send_goal()
    h.send_current(at(0.02), stamp_sec=1234)
    h.spin_until(lambda: h.cmds)
    assert h.cmds[-1].header.stamp.sec == 1234
    assert h.errors[-1].header.stamp.sec == 1234
    status = h.wait_state('servoing')
    assert float(values(status)['image age (s)']) == pytest.approx(0.0)


def test_the_config_file_holds_the_node_defaults():
    """config/servo_controller.yaml documents every parameter with the node's own default."""
    from pathlib import Path

    import yaml

    from cnn_ibvs_ros.nodes.servo_controller_node import _check_parameters, _parameter_table

    path = Path(__file__).resolve().parents[1] / 'config' / 'servo_controller.yaml'
    document = yaml.safe_load(path.read_text())['/**/servo_controller']['ros__parameters']
    defaults = {name: default for name, default, _ in _parameter_table()}
    assert set(document) == set(defaults)
    for name, value in document.items():
        assert type(value) is type(defaults[name]) and value == pytest.approx(defaults[name]), name
    assert _check_parameters(document) is None
