"""``servo_controller`` node: the decoupled P law of :mod:`cnn_ibvs_ros.control.servo_law` on ROS topics.

Subscribes ``pose_estimate/current`` (geometry_msgs/PoseWithCovarianceStamped, best effort,
depth 1: only the newest estimate matters and this matches reliable and best-effort
publishers; frame_id = the estimate's reference frame, infinite x/y/z/yaw variances = invalid)
and ``pose_estimate/goal`` (PoseStamped in the same reference frame, reliable + transient
local, depth 1, so a goal published before this node started still arrives; all-NaN = no goal).

Publishes ``cmd_twist`` (geometry_msgs/TwistStamped in ``command_frame``, m/s and rad/s,
stamped with this node's clock; the simulator applies each for ``command_timeout`` after its
arrival) once per new trusted estimate while servoing, and a single zero twist whenever it stops;
``servo/error`` (TwistStamped: linear = e_x, e_y, e_z in m, angular.z = e_rz in rad, in the
reference frame, stamped with the estimate's stamp); ``servo/converged`` (std_msgs/Bool,
reliable + transient local, on change) and ``/diagnostics`` (on change and at 1 Hz of wall
time).  Service ``~/enable`` (std_srvs/SetBool) switches servoing on and off and clears a fault.

The watchdog and the diagnostics run on a steady (wall) clock, so a stopped ``/clock`` is
detected; a drop of the estimates' publication sequence numbers means the estimator restarted.
"""
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from cnn_ibvs_ros.nodes.image_conversion import WarningThrottle
from cnn_ibvs_ros.nodes.node_main import run_node
from cnn_ibvs_ros.nodes.msg_conversions import (pose_cov_stamped_to_estimate, pose_stamped_to_pose4,
                                          stamp_to_seconds, twist4_to_twist_stamped)
from cnn_ibvs_ros.core.pose import DOF_NAMES
from cnn_ibvs_ros.core.realtime import DEFAULT_PRIORITY, MAX_PRIORITY, check_priority
from cnn_ibvs_ros.core.timing import StageTimes
from cnn_ibvs_ros.control.servo_law import (MAX_FRAME_GAIN, MAX_INPUT_TIMEOUT, MAX_JUMP_TOLERANCE,
                                    MAX_ANGULAR_SPEED, MAX_LINEAR_NORM, MAX_LINEAR_SPEED, Sample,
                                    ServoConfig, ServoController, ServoState, format_pose)

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATEST_ESTIMATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.VOLATILE)
CONFIG_FIELDS = ('gains', 'max_speed', 'max_linear_speed', 'tolerances', 'converge_cycles',
                 'converge_on_mean', 'hysteresis', 'input_timeout', 'estimate_rate',
                 'jump_tolerance', 'trusted_min', 'trusted_max', 'reference_frame', 'command_frame',
                 'delay_compensation', 'reanchor_after', 'command_timeout')
DIAGNOSTIC_LEVELS = {
    ServoState.DISABLED: DiagnosticStatus.OK,
    ServoState.IDLE: DiagnosticStatus.OK,
    ServoState.SERVOING: DiagnosticStatus.OK,
    ServoState.CONVERGED: DiagnosticStatus.OK,
    ServoState.NO_GOAL: DiagnosticStatus.WARN,
    ServoState.UNTRUSTED: DiagnosticStatus.WARN,
    ServoState.STALE_INPUT: DiagnosticStatus.ERROR,
    ServoState.FAULT: DiagnosticStatus.ERROR,
}
DIAGNOSTICS_PERIOD = 1.0  # s of wall time, as diagnostic_updater; also on every state change
WARN_PERIOD = 5.0         # s, throttle of each kind of repeated warning
GAP_FACTOR = 1.5          # estimate stamps further apart than this many periods: a gap
READ_ONLY = ('start_enabled', 'thread_priority')


def _parameter_table():
    """(name, default, description) of every parameter of the node."""
    cfg = ServoConfig()
    deg = math.degrees
    return (
        ('gains', list(cfg.gains), f'P gains lambda [x, y, z, rz] in 1/s: v = -gain * e '
         f'(0 <= gain <= {MAX_FRAME_GAIN:g} * estimate_rate)'),
        ('max_speed', list(cfg.max_speed), f'per-axis speed limits [x, y, z, rz] in m/s, m/s, '
         f'm/s, rad/s (> 0, <= {MAX_LINEAR_SPEED:g} m/s and {MAX_ANGULAR_SPEED:g} rad/s)'),
        ('max_linear_speed', cfg.max_linear_speed, f'limit on the norm of the linear velocity '
         f'(m/s, > 0, <= {MAX_LINEAR_NORM:.3g}): above it vx, vy, vz are scaled down together, '
         f'the direction kept; it bounds the travel after a node dies'),
        ('tolerances', list(cfg.tolerances),
         'convergence tolerances on |e| [x, y, z, rz] in m, m, m, rad (> 0)'),
        ('converge_cycles', cfg.converge_cycles,
         'consecutive estimates with every |e| under tolerance to converge (>= 1)'),
        ('converge_on_mean', cfg.converge_on_mean,
         'converge on the mean of the last converge_cycles errors (Rz: circular mean), not on '
         'each of them, where the estimates\' variances resolve the tolerances and the errors '
         'scatter as those variances allow (not while the arm still moves): their '
         'frame-to-frame noise at the goal is averaged'),
        ('hysteresis', cfg.hysteresis,
         'converged is kept while every |e| (of the mean, with converge_on_mean) <= '
         'hysteresis * tolerance (>= 1)'),
        ('input_timeout', cfg.input_timeout, f'an estimate older than this (s of node time, of '
         f'wall time once the clock stops; 2 / estimate_rate .. {MAX_INPUT_TIMEOUT:g}) is lost: '
         f'fault after motion'),
        ('estimate_rate', cfg.estimate_rate,
         'rate of the estimates (Hz, <= 1000): bounds the gains and input_timeout'),
        ('jump_tolerance', list(cfg.jump_tolerance), f'trust gate: largest change [x, y, z, rz]'
         f' (m, rad) between trusted estimates beyond the commanded motion (<= '
         f'{MAX_JUMP_TOLERANCE[0]:g} m, {deg(MAX_JUMP_TOLERANCE[3]):g} deg)'),
        ('trusted_min', list(cfg.trusted_min),
         'trust gate: lower corner [x, y, z, rz] of the poses the estimator was trained on'),
        ('trusted_max', list(cfg.trusted_max),
         'trust gate: upper corner [x, y, z, rz] (rz -pi..pi = any heading)'),
        ('reference_frame', cfg.reference_frame,
         "frame estimates and goal must be in ('' = any, as long as they agree)"),
        ('command_frame', cfg.command_frame,
         'frame of cmd_twist: camera_optical_frame, or base_link with base_link estimates'),
        ('delay_compensation', cfg.delay_compensation,
         'predict the pose forward from the image stamp with the commands sent since'),
        ('reanchor_after', cfg.reanchor_after,
         'after a refused jump, this many agreeing estimates of the still arm become the new '
         'reference, unless the jump is beyond 4 sigmas of both estimates\' variances; 0 = '
         'never (for estimators that cannot mark garbage invalid); 0 or 2..10'),
        ('command_timeout', cfg.command_timeout, 'the robot\'s command watchdog (s): a command '
         'moves the arm until the next or for this long (mh5_sim\'s command_timeout, MoveIt '
         'Servo\'s incoming_command_timeout: set it to the robot\'s); the delay predictor and '
         'the trust gate count the commanded motion up to there.  0 = the robot holds a '
         'command until the next; else 0.1 / estimate_rate .. 1 s'),
        ('watchdog_rate', 20.0, 'rate (Hz of wall time, 2 / input_timeout .. 1000) of the '
         'input watchdog'),
        ('hardware_id', 'mh5', 'hardware_id of the diagnostics status (the arm it drives)'),
        ('start_enabled', False, 'servo from start-up without a call to ~/enable (read-only)'),
        ('thread_priority', DEFAULT_PRIORITY, f"SCHED_FIFO priority (1 .. {MAX_PRIORITY}) of the "
         "node's threads (callbacks, DDS) under ros2 run; 0 = normal scheduling; refused "
         'without permission, with a warning (docs/safety.md; read-only)'),
    )


def _config(values):
    return ServoConfig(**{name: values[name] for name in CONFIG_FIELDS})


def _check_parameters(values):
    """Return why ``values`` (name -> value) is not a valid configuration, or None."""
    try:
        _config(values)
    except ValueError as exc:
        return str(exc)
    rate, lowest = values['watchdog_rate'], 2.0 / values['input_timeout']
    if not (math.isfinite(rate) and lowest <= rate <= 1000.0):
        return (f'watchdog_rate must be >= 2 / input_timeout = {lowest:g} Hz and <= 1000 Hz, '
                f'got {rate!r}')
    if not values['hardware_id']:
        return 'hardware_id must not be empty'
    problem = check_priority(values['thread_priority'])
    if problem:
        return f'thread_priority {problem}'
    return None


class ServoControllerNode(Node):
    """Thin ROS wrapper: estimates in, ServoController.update, twist/error/state out."""

    NODE_NAME = 'servo_controller'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        for name, default, description in _parameter_table():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=description, read_only=name in READ_ONLY))
        values = self._parameter_values()
        problem = _check_parameters(values)
        if problem:
            raise ValueError(f'servo_controller: invalid parameter: {problem}')
        self._controller = ServoController(_config(values), enabled=values['start_enabled'])
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_seq = None
        self._last_stamp = None
        self._gaps = 0
        self._estimate_frame = ''
        self._warnings = WarningThrottle(WARN_PERIOD)
        self._stages = StageTimes(('estimate to command',))

        self._cmd_pub = self.create_publisher(TwistStamped, 'cmd_twist', 1)
        self._error_pub = self.create_publisher(TwistStamped, 'servo/error', 10)
        self._converged_pub = self.create_publisher(Bool, 'servo/converged', LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(PoseWithCovarianceStamped, 'pose_estimate/current',
                                 self._on_current, LATEST_ESTIMATE_QOS)
        self.create_subscription(PoseStamped, 'pose_estimate/goal', self._on_goal, LATCHED_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self._watchdog = self._wall_timer(1.0 / values['watchdog_rate'], self._on_watchdog)
        self._wall_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)

        self._last = self._update()
        self._converged_pub.publish(Bool(data=False))
        self._publish_diagnostics()
        self.get_logger().info(
            f'servo_controller ready, {self._last.state.value}: {self._last.reason}')

    def _wall_timer(self, period, callback):
        return self.create_timer(period, callback, clock=self._steady)

    # --- parameters -------------------------------------------------------------------------
    def _parameter_values(self):
        return {name: self.get_parameter(name).value for name, _, _ in _parameter_table()}

    def _validate_parameters(self, params):
        values = self._parameter_values()
        values.update({p.name: p.value for p in params})
        problem = _check_parameters(values)
        return SetParametersResult(successful=problem is None, reason=problem or '')

    def _apply_parameters(self, params):
        values = self._parameter_values()
        self._controller.config = _config(values)
        if any(p.name == 'watchdog_rate' for p in params):
            self.destroy_timer(self._watchdog)
            self._watchdog = self._wall_timer(1.0 / values['watchdog_rate'], self._on_watchdog)

    # --- inputs -----------------------------------------------------------------------------
    def _throttled(self, kind, text):
        """Log a warning, throttled per ``kind`` (one throttle per kind of problem)."""
        if self._warnings.ready(kind):
            self.get_logger().warn(text)

    def _on_current(self, msg, info):
        self._stages.start()
        seq = info.get('publication_sequence_number') if isinstance(info, dict) else None
        if seq is not None:
            if self._last_seq is not None and seq <= self._last_seq:
                self._controller.fault('the pose estimator restarted (publication sequence '
                                       f'numbers began again: {seq} after {self._last_seq})')
            self._last_seq = seq
        pose, valid, variances = pose_cov_stamped_to_estimate(msg)
        stamp = stamp_to_seconds(msg.header.stamp) or None
        rate = self._controller.config.estimate_rate
        if stamp is not None and self._last_stamp is not None and \
                stamp - self._last_stamp > GAP_FACTOR / rate:
            self._gaps += 1
        self._last_stamp = stamp
        self._estimate_frame = msg.header.frame_id
        sample = Sample(pose, valid, msg.header.frame_id, stamp,
                        '' if valid else 'infinite covariance or NaN pose', variances)
        try:
            out = self._update(sample)
        except ValueError as exc:
            self._throttled('bad estimate', f'ignoring pose_estimate/current: {exc}')
            return
        self._handle(out, estimate_stamp=msg.header.stamp)
        self._stages.mark('estimate to command')

    def _on_goal(self, msg):
        try:
            goal = pose_stamped_to_pose4(msg)
        except ValueError as exc:
            self._throttled('bad goal', f'ignoring pose_estimate/goal: {exc}')
            return
        if np.all(np.isfinite(goal)):
            self._controller.set_goal(goal, msg.header.frame_id)
            self.get_logger().info(f"goal in '{msg.header.frame_id}': {format_pose(goal)}")
        else:
            self._controller.set_goal(None)
            self.get_logger().info('goal cleared')
        self._handle(self._update())

    def _on_enable(self, request, response):
        was = self._controller.enabled
        if request.data != was or self._controller.fault_reason:
            self._controller.set_enabled(request.data)
        self._handle(self._update())
        verb = 'enabled' if request.data else 'disabled'
        response.success = True
        response.message = (f"{'already ' if request.data == was else ''}{verb}; "
                            f'{self._last.state.value}: {self._last.reason}')
        return response

    def _on_watchdog(self):
        self._handle(self._update())

    # --- outputs ----------------------------------------------------------------------------
    def _handle(self, out, estimate_stamp=None):
        """Publish what ``out`` calls for: command, error, converged and diagnostics on change."""
        changed = out.state is not self._last.state
        if out.command is not None:     # the command first: the arm waits for it
            self._publish_command(out.command)
        if estimate_stamp is not None and out.error is not None:
            self._error_pub.publish(
                twist4_to_twist_stamped(out.error, estimate_stamp, self._estimate_frame))
        if out.converged != self._last.converged:
            self._converged_pub.publish(Bool(data=out.converged))
        previous, self._last = self._last, out
        if changed:
            log = self.get_logger().warn if DIAGNOSTIC_LEVELS[out.state] else \
                self.get_logger().info
            log(f'{previous.state.value} -> {out.state.value}: {out.reason}')
            self._publish_diagnostics()

    def _publish_command(self, velocity):
        """cmd_twist stamped with this node's clock (sim time under use_sim_time)."""
        self._cmd_pub.publish(twist4_to_twist_stamped(
            velocity, self.get_clock().now().to_msg(), self._controller.config.command_frame))

    def _publish_diagnostics(self):
        out = self._last
        errors = [''] * 4 if out.error is None else [f'{v:.6g}' for v in out.error]
        values = [KeyValue(key='state', value=out.state.value),
                  KeyValue(key='reason', value=out.reason),
                  KeyValue(key='enabled', value=str(self._controller.enabled)),
                  KeyValue(key='converged', value=str(out.converged)),
                  KeyValue(key='fault', value=self._controller.fault_reason),
                  KeyValue(key='image age (s)',
                           value='' if out.delay is None else f'{out.delay:.4f}'),
                  KeyValue(key='estimate gaps', value=str(self._gaps))]
        values += [KeyValue(key=f"e_{dof} ({'rad' if dof == 'rz' else 'm'})", value=err)
                   for dof, err in zip(DOF_NAMES, errors)]
        values += [KeyValue(key=key, value=text) for key, text in self._stages.key_values()]
        status = DiagnosticStatus(
            level=DIAGNOSTIC_LEVELS[out.state],
            name=f'{self.get_fully_qualified_name()}: servo',
            message=f'{out.state.value}: {out.reason}',
            hardware_id=self.get_parameter('hardware_id').value, values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def _update(self, sample=None):
        """ServoController.update at monotonic wall time and node clock time."""
        return self._controller.update(time.monotonic(), sample,
                                       self.get_clock().now().nanoseconds * 1e-9)

    def destroy_node(self):
        """Send a last zero twist if still commanding motion, then destroy the node."""
        if self._last.state.moving and self.context.ok():
            self._publish_command(np.zeros(4))
        super().destroy_node()


def main(args=None):
    """Entry point of ``ros2 run cnn_ibvs_ros servo_controller``."""
    return run_node(ServoControllerNode, args, fatal=(ValueError, InvalidParameterTypeException))
