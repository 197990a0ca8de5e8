"""``servo_controller`` node: the decoupled P law of :mod:`cnn_ibvs_ros.servo_law` on ROS topics.

Subscribes ``pose_estimate/current`` (best effort, depth 1: only the newest estimate matters and
this matches reliable and best-effort publishers) and ``pose_estimate/goal`` (reliable +
transient local, depth 1, so a goal published before this node started still arrives).  A goal
with NaNs (what the pose estimator's ``~/clear_goal`` publishes) clears the goal.

Publishes ``cmd_twist`` (geometry_msgs/TwistStamped in ``frame_id``, m/s and rad/s, stamped with
this node's clock; remap it to MoveIt Servo's ``~/delta_twist_cmds``) once per new current
estimate while servoing, and a single zero twist whenever it stops (disabled, stale input, no
goal); ``servo/error`` (TwistStamped: linear = e_x, e_y, e_z in m, angular.z = e_rz in rad,
stamped with the estimate's stamp); ``servo/converged`` (std_msgs/Bool, reliable + transient
local, on change) and ``/diagnostics``.  Service ``~/enable`` (std_srvs/SetBool) switches
servoing on and off.
"""
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from cnn_ibvs_ros.node_main import run_node
from cnn_ibvs_ros.msg_conversions import pose_stamped_to_pose4, twist4_to_twist_stamped
from cnn_ibvs_ros.pose import DOF_NAMES
from cnn_ibvs_ros.servo_law import ServoConfig, ServoController, ServoState, format_pose

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATEST_ESTIMATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.VOLATILE)
CONFIG_FIELDS = ('gains', 'max_speed', 'tolerances', 'converge_cycles', 'hysteresis',
                 'input_timeout')
DIAGNOSTIC_LEVELS = {
    ServoState.DISABLED: DiagnosticStatus.OK,
    ServoState.IDLE: DiagnosticStatus.OK,
    ServoState.SERVOING: DiagnosticStatus.OK,
    ServoState.CONVERGED: DiagnosticStatus.OK,
    ServoState.NO_GOAL: DiagnosticStatus.WARN,
    ServoState.STALE_INPUT: DiagnosticStatus.ERROR,
}
DIAGNOSTICS_PERIOD = 1.0  # s, as diagnostic_updater; also published on every state change
READ_ONLY = ('start_enabled',)


def _parameter_table():
    """(name, default, description) of every parameter of the node."""
    cfg = ServoConfig()
    return (
        ('gains', list(cfg.gains), 'P gains lambda [x, y, z, rz] in 1/s (>= 0): v = -gain * e'),
        ('max_speed', list(cfg.max_speed),
         'per-axis speed limits [x, y, z, rz] in m/s, m/s, m/s, rad/s (> 0), each clamped'),
        ('tolerances', list(cfg.tolerances),
         'convergence tolerances on |e| [x, y, z, rz] in m, m, m, rad (> 0)'),
        ('converge_cycles', cfg.converge_cycles,
         'consecutive estimates with every |e| under tolerance to converge (>= 1)'),
        ('hysteresis', cfg.hysteresis,
         'converged is kept while every |e| <= hysteresis * tolerance (>= 1)'),
        ('input_timeout', cfg.input_timeout,
         'a current estimate older than this (s, > 0) is stale: zero velocity'),
        ('watchdog_rate', 20.0, 'rate (Hz, > 0) of the stale-input watchdog'),
        ('frame_id', 'base_link', 'frame of cmd_twist and servo/error; estimates must be in it'),
        ('start_enabled', False, 'servo from start-up without a call to ~/enable (read-only)'),
    )


def _check_parameters(values):
    """Return why ``values`` (name -> value) is not a valid configuration, or None."""
    try:
        ServoConfig(**{name: values[name] for name in CONFIG_FIELDS})
    except ValueError as exc:
        return str(exc)
    if not (math.isfinite(values['watchdog_rate']) and values['watchdog_rate'] > 0.0):
        return f"watchdog_rate must be > 0 Hz, got {values['watchdog_rate']!r}"
    if not values['frame_id']:
        return 'frame_id must not be empty'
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
        self._controller = ServoController(
            ServoConfig(**{name: values[name] for name in CONFIG_FIELDS}),
            enabled=values['start_enabled'])
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._cmd_pub = self.create_publisher(TwistStamped, 'cmd_twist', 1)
        self._error_pub = self.create_publisher(TwistStamped, 'servo/error', 10)
        self._converged_pub = self.create_publisher(Bool, 'servo/converged', LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(PoseStamped, 'pose_estimate/current', self._on_current,
                                 LATEST_ESTIMATE_QOS)
        self.create_subscription(PoseStamped, 'pose_estimate/goal', self._on_goal, LATCHED_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self._watchdog = self.create_timer(1.0 / values['watchdog_rate'], self._on_watchdog)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)

        self._last = self._controller.update(self._now())
        self._converged_pub.publish(Bool(data=False))
        self._publish_diagnostics()
        self.get_logger().info(
            f'servo_controller ready, {self._last.state.value}: {self._last.reason}')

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
        self._controller.config = ServoConfig(**{name: values[name] for name in CONFIG_FIELDS})
        if any(p.name == 'watchdog_rate' for p in params):
            self.destroy_timer(self._watchdog)
            self._watchdog = self.create_timer(1.0 / values['watchdog_rate'], self._on_watchdog)

    # --- inputs -----------------------------------------------------------------------------
    def _read_pose(self, msg, topic):
        """(x, y, z, rz) of a PoseStamped in ``frame_id`` (or without a frame), else None."""
        frame_id = self.get_parameter('frame_id').value
        try:
            if msg.header.frame_id not in ('', frame_id):
                raise ValueError(f"frame '{msg.header.frame_id}', expected '{frame_id}'")
            return pose_stamped_to_pose4(msg)
        except ValueError as exc:
            self.get_logger().error(f'ignoring {topic}: {exc}', throttle_duration_sec=5.0)
            return None

    def _on_current(self, msg):
        pose = self._read_pose(msg, 'pose_estimate/current')
        if pose is None:
            return
        try:
            out = self._controller.update(self._now(), current=pose)
        except ValueError as exc:
            self.get_logger().error(f'ignoring pose_estimate/current: {exc}',
                                    throttle_duration_sec=5.0)
            return
        self._handle(out, estimate_stamp=msg.header.stamp)

    def _on_goal(self, msg):
        goal = self._read_pose(msg, 'pose_estimate/goal')
        if goal is None:
            return
        if np.all(np.isfinite(goal)):
            self._controller.set_goal(goal)
            self.get_logger().info(f'goal: {format_pose(goal)}')
        else:
            self._controller.set_goal(None)
            self.get_logger().info('goal cleared')
        self._handle(self._controller.update(self._now()))

    def _on_enable(self, request, response):
        was = self._controller.enabled
        if request.data != was:
            self._controller.set_enabled(request.data)
        self._handle(self._controller.update(self._now()))
        verb = 'enabled' if request.data else 'disabled'
        response.success = True
        response.message = (f"{'already ' if request.data == was else ''}{verb}; "
                            f'{self._last.state.value}: {self._last.reason}')
        return response

    def _on_watchdog(self):
        self._handle(self._controller.update(self._now()))

    # --- outputs ----------------------------------------------------------------------------
    def _handle(self, out, estimate_stamp=None):
        """Publish what ``out`` calls for: command, error, converged and diagnostics on change."""
        changed = out.state is not self._last.state
        if estimate_stamp is not None and out.error is not None:
            self._error_pub.publish(self._twist(out.error, estimate_stamp))
        if out.state.moving and estimate_stamp is not None:
            self._publish_command(out.velocity)
        elif changed and not out.state.moving:
            self._publish_command(np.zeros(4))
        if out.converged != self._last.converged:
            self._converged_pub.publish(Bool(data=out.converged))
        previous, self._last = self._last, out
        if changed:
            self.get_logger().info(f'{previous.state.value} -> {out.state.value}: {out.reason}')
            self._publish_diagnostics()

    def _twist(self, vec4, stamp):
        return twist4_to_twist_stamped(vec4, stamp, self.get_parameter('frame_id').value)

    def _publish_command(self, velocity):
        """cmd_twist stamped with this node's clock (sim time under use_sim_time)."""
        self._cmd_pub.publish(self._twist(velocity, self.get_clock().now().to_msg()))

    def _publish_diagnostics(self):
        out = self._last
        errors = [''] * 4 if out.error is None else [f'{v:.6g}' for v in out.error]
        values = [KeyValue(key='state', value=out.state.value),
                  KeyValue(key='reason', value=out.reason),
                  KeyValue(key='enabled', value=str(self._controller.enabled)),
                  KeyValue(key='converged', value=str(out.converged))]
        values += [KeyValue(key=f"e_{dof} ({'rad' if dof == 'rz' else 'm'})", value=err)
                   for dof, err in zip(DOF_NAMES, errors)]
        status = DiagnosticStatus(
            level=DIAGNOSTIC_LEVELS[out.state], name=f'{self.get_name()}: servo',
            message=f'{out.state.value}: {out.reason}', hardware_id='', values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def destroy_node(self):
        """Send a last zero twist if still commanding motion, then destroy the node."""
        if self._last.state.moving and self.context.ok():
            self._publish_command(np.zeros(4))
        super().destroy_node()


def main(args=None):
    """Entry point of ``ros2 run cnn_ibvs_ros servo_controller``."""
    return run_node(ServoControllerNode, args, fatal=(ValueError, InvalidParameterTypeException))
