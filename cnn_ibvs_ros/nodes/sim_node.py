"""The ``mh5_sim`` node: the MuJoCo MH5 and its eye-in-hand camera on ROS 2 topics.

A thin wrapper around :class:`cnn_ibvs_ros.simulation.sim.MH5Sim`.  One wall-clock timer at
``camera_rate`` takes the latest ``cmd_twist``, advances the physics by one camera period,
publishes ``/clock`` (so every other node can run with ``use_sim_time``), the camera image and
info, ``joint_states`` and the ground-truth camera pose.  The node itself runs on wall time; it
owns the simulated clock.
"""
import json
import math

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from cnn_ibvs_ros.nodes.node_main import run_node
from cnn_ibvs_ros.nodes.image_conversion import rgb_to_image_msg
from cnn_ibvs_ros.nodes.msg_conversions import (pose4_to_pose_stamped, pose_stamped_to_pose4,
                                          stamp_to_seconds, twist_stamped_to_twist4)
from cnn_ibvs_ros.core.estimate import BASE_FRAME
from cnn_ibvs_ros.simulation.sim import (DISTRACTORS, SCENE_VARIANTS, MH5Sim, SimConfig,
                                         add_camera_noise)
from cnn_ibvs_ros.nodes.sim_tf import SimTf

CAMERA_FRAME = 'camera_optical_frame'
WARN_PERIOD = 5.0  # s, throttle of repeated warnings
MAX_COMMAND_AGE = 0.25  # s of sim time: an older cmd_twist stamp is refused


def _stamp(seconds):
    sec, nanosec = divmod(int(round(seconds * 1e9)), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _timing_problem(camera_rate, command_timeout):
    """Why a command_timeout does not suit the camera rate (the halt needs it short), or None."""
    if not (isinstance(camera_rate, (int, float)) and isinstance(command_timeout, (int, float))):
        return None                 # the type checks report it
    top = 3.0 / camera_rate
    if not 0.0 < command_timeout <= top:
        return (f'command_timeout must be > 0 and <= 3 camera periods = {top:g} s at '
                f'{camera_rate:g} Hz (longer lets a dead controller move the arm), '
                f'got {command_timeout!r}')
    return None


def camera_info_msg(intrinsics, stamp, frame_id):
    """CameraInfo for an ideal pinhole camera (no distortion) with the given intrinsics."""
    fx, fy, cx, cy = (intrinsics[k] for k in ('fx', 'fy', 'cx', 'cy'))
    msg = CameraInfo()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.width, msg.height = intrinsics['width'], intrinsics['height']
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


# name -> (default, description); simulator settings, read at start-up only.
SIM_PARAMETERS = {
    'width': (480, 'image width (px)'),
    'height': (360, 'image height (px)'),
    'fovy_deg': (45.0, 'vertical field of view (deg); horizontal follows from the aspect'),
    'block_xy_yaw': ([0.40, 0.0, 0.0], 'block centre x, y (m) and yaw (rad) in base_link'),
    'home_joints_deg': ([0.0, 5.0, -24.0, 0.0, -61.0, 0.0], 'home joint positions (deg)'),
    'workspace_min': ([0.32, -0.09, 0.28], 'camera workspace box, lower corner (m, base_link)'),
    'workspace_max': ([0.48, 0.09, 0.50], 'camera workspace box, upper corner (m, base_link)'),
    'max_linear_speed': (0.25, 'commands are clamped to this speed per axis (m/s)'),
    'max_angular_speed': (1.5, 'commands are clamped to this yaw rate (rad/s)'),
    'seed': (0, 'seed of ~/teleport_random'),
    'msaa_samples': (4, 'anti-aliasing of the camera, samples per pixel: 0 (off), 2, 4 or 8'),
}
# name -> (default, description), may be changed at run time: the scene changes of
# ~/randomize_scene and the camera noise.
SCENE_PARAMETERS = {
    'scene_variant': ('eval', "surfaces ~/randomize_scene draws from: 'eval' (none of them is in "
                              "any training images), 'train', 'train_wide' or 'train_hard' "
                              "(train_wide's with the hard tails, docs/learning.md)"),
    'distractors': ([0, 5], 'least and most distractor objects ~/randomize_scene puts on the '
                            'platform [min, max], 0..5'),
    'randomize_lights': (True, '~/randomize_scene also draws lights, colours and the surface'),
    'camera_noise_std': (0.0, 'std of Gaussian noise added to every camera frame '
                              '(grey levels, 0..64; 0 = none)'),
    'scene_seed': (-1, '>= 0: ~/randomize_scene draws the scene of this seed (the same on every '
                       'call) and the camera noise restarts from it when it is set; -1: each '
                       'call draws a new scene from the generator of `seed`'),
}
RUN_PARAMETERS = {
    'camera_rate': (30.0, 'camera frames and physics chunks per second of wall time (Hz)'),
    'command_timeout': (0.05, 'a command halts the arm this long (s, sim time, at most 3 '
                        'camera periods) after its arrival'),
    'base_frame': ('base_link', 'frame of cmd_twist, the ground truth and ~/teleport'),
    'random_rz_deg': (30.0, 'largest |Rz| (deg) chosen by ~/teleport_random'),
}


class MH5SimNode(Node):
    """ROS 2 node wrapping :class:`MH5Sim`."""

    NODE_NAME = 'mh5_sim'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        for name, (default, text) in SIM_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=text + ' (read at start-up)', read_only=True))
        for name, (default, text) in RUN_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=text))
        problem = _timing_problem(self._param('camera_rate'), self._param('command_timeout'))
        if problem:
            raise ValueError(f'mh5_sim: invalid parameter: {problem}')
        for name, (default, text) in SCENE_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=text))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_on_set_parameters_callback(self._check_scene_parameters)
        config = SimConfig.from_dict(
            {name: self.get_parameter(name).value for name in SIM_PARAMETERS})
        self.sim = MH5Sim(config)
        self._tf = SimTf(self)   # robot_description, /tf, /tf_static (docs/tf_and_description.md)
        self._rng = np.random.default_rng(config.seed)
        self._warned_uncontrolled = False
        self._camera_info = camera_info_msg(self.sim.intrinsics(), Time(), CAMERA_FRAME)

        self._image_pub = self.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        self._info_pub = self.create_publisher(CameraInfo, 'camera/camera_info',
                                               qos_profile_sensor_data)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._truth_pub = self.create_publisher(PoseStamped, 'ground_truth/camera_pose', 10)
        self._part_truth_pub = self.create_publisher(PoseStamped, 'ground_truth/part_pose', 10)
        self._clock_pub = self.create_publisher(Clock, '/clock', 10)
        # depth 1: only the newest command counts; a backlog would keep a dead controller's arm moving
        self._command_sub = self.create_subscription(TwistStamped, 'cmd_twist',
                                                     self._on_command, 1)
        self.create_subscription(PoseStamped, '~/teleport', self._on_teleport, 10)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(Trigger, '~/teleport_random', self._on_teleport_random)
        self.create_subscription(PoseStamped, '~/place_part', self._on_place_part, 10)
        self.create_service(Trigger, '~/remove_part', self._on_remove_part)
        self.create_service(Trigger, '~/randomize_scene', self._on_randomize_scene)
        self._scene_rng = np.random.default_rng([config.seed, 1])
        self._noise_rng = np.random.default_rng([config.seed, 2])
        self.add_post_set_parameters_callback(self._reseed_noise)
        self._timer = self.create_timer(1.0 / self._param('camera_rate'), self._tick)
        self.get_logger().info(
            f'MH5 simulator up: {config.width}x{config.height} camera at '
            f'{self._param("camera_rate"):g} Hz, camera at {np.round(self.sim.camera_pose(), 4).tolist()}')

    def _param(self, name):
        return self.get_parameter(name).value

    def _on_set_parameters(self, params):
        for p in params:
            if p.name in ('camera_rate', 'command_timeout', 'random_rz_deg'):
                if p.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER) \
                        or not math.isfinite(p.value) or p.value <= 0:
                    return SetParametersResult(successful=False,
                                               reason=f'{p.name} must be a positive number')
            if p.name == 'camera_rate' and p.value > 1000:
                return SetParametersResult(successful=False, reason='camera_rate must be <= 1000 Hz')
            if p.name == 'base_frame' and not str(p.value):
                return SetParametersResult(successful=False, reason='base_frame must not be empty')
        proposed = {p.name: p.value for p in params}
        problem = _timing_problem(proposed.get('camera_rate', self._param('camera_rate')),
                                  proposed.get('command_timeout', self._param('command_timeout')))
        if problem:
            return SetParametersResult(successful=False, reason=problem)
        for p in params:
            if p.name == 'camera_rate' and hasattr(self, '_timer'):
                self._timer.timer_period_ns = int(1e9 / p.value)
        return SetParametersResult(successful=True)

    # -- inputs --------------------------------------------------------------------------
    def _on_command(self, msg):
        frame = msg.header.frame_id
        if frame in ('', self._param('base_frame')):
            frame = BASE_FRAME
        elif frame != CAMERA_FRAME:
            self.get_logger().warn(
                f"cmd_twist rejected: frame_id '{frame}', expected '{self._param('base_frame')}' "
                f"or '{CAMERA_FRAME}'", throttle_duration_sec=WARN_PERIOD)
            return
        twist = twist_stamped_to_twist4(msg)
        extra = (msg.twist.angular.x, msg.twist.angular.y)
        if not (np.all(np.isfinite(twist)) and np.all(np.isfinite(extra))):
            self.get_logger().warn('cmd_twist rejected: NaN or infinite component',
                                   throttle_duration_sec=WARN_PERIOD)
            return
        if any(extra) and not self._warned_uncontrolled:
            self._warned_uncontrolled = True
            self.get_logger().warn('cmd_twist: only linear x/y/z and angular z are controllable; '
                                   'angular x/y are ignored (the camera is held looking down)')
        expires_at = self._expiry(msg.header.stamp)
        if expires_at is not None:
            self.sim.set_command(twist, frame=frame, expires_at=expires_at)

    def _expiry(self, stamp):
        """Sim time at which a command with ``stamp`` stops, or None (refused, with a warning).

        A command acts for command_timeout from its arrival, checked every physics step, but
        from no later than one camera period after its stamp (sim time): a command taken in
        late by a busy simulator (one that cannot keep its camera rate) does not extend the
        motion after its publisher died (arrival alone allowed up to 100 ms of it, measured).
        Unstamped commands (stamp 0, as ``ros2 topic pub`` sends) count from their arrival.  A
        stamp ahead of the simulator's clock, or older than MAX_COMMAND_AGE (a command that sat
        in a queue), is refused.
        """
        now, timeout = self.sim.time, self._param('command_timeout')
        stamped = stamp_to_seconds(stamp)
        if stamped > now + 1.0 / self._param('camera_rate'):
            self.get_logger().warn(
                f'cmd_twist rejected: stamped {stamped - now:.3f} s ahead of the simulator clock '
                f'(its publisher is not on /clock time, use_sim_time, or it predates a restart)',
                throttle_duration_sec=WARN_PERIOD)
            return None
        if stamped and now - stamped > MAX_COMMAND_AGE:
            self.get_logger().warn(
                f'cmd_twist rejected: stamped {1e3 * (now - stamped):.0f} ms ago, older than '
                f'{1e3 * MAX_COMMAND_AGE:.0f} ms', throttle_duration_sec=WARN_PERIOD)
            return None
        if not stamped:
            return now + timeout
        return min(now, stamped + 1.0 / self._param('camera_rate')) + timeout

    def _on_teleport(self, msg):
        if msg.header.frame_id not in ('', self._param('base_frame')):
            self.get_logger().warn(f"~/teleport rejected: frame_id '{msg.header.frame_id}'")
            return
        self._place(pose_stamped_to_pose4(msg))

    def _place(self, pose):
        try:
            self.sim.place(pose)
        except ValueError as exc:
            self.get_logger().warn(f'teleport refused: {exc}')
            return False, str(exc)
        self._publish_state()
        return True, f'camera at {np.round(pose, 4).tolist()}'

    def _on_place_part(self, msg):
        if msg.header.frame_id not in ('', self._param('base_frame')):
            self.get_logger().warn(f"~/place_part rejected: frame_id '{msg.header.frame_id}', "
                                   f"expected '{self._param('base_frame')}'")
            return
        x, y, _, yaw = pose_stamped_to_pose4(msg)
        try:
            self.sim.set_part_pose(x, y, yaw)
        except ValueError as exc:
            self.get_logger().warn(f'~/place_part refused: {exc}')
            return
        self.get_logger().info(f'part placed at x {x:.4f} m, y {y:.4f} m, yaw '
                               f'{math.degrees(yaw):.1f} deg')
        self._publish_state()

    def _on_remove_part(self, request, response):
        self.sim.remove_part()
        self._publish_state()
        response.success = True
        response.message = 'part taken out of the scene (~/place_part or ~/reset brings it back)'
        return response

    @staticmethod
    def _check_scene_parameters(params):
        for p in params:
            problem = None
            if p.name == 'scene_variant' and p.value not in SCENE_VARIANTS:
                problem = f'scene_variant must be one of {list(SCENE_VARIANTS)}'
            elif p.name == 'distractors' and not (
                    p.type_ == Parameter.Type.INTEGER_ARRAY and len(p.value) == 2
                    and 0 <= p.value[0] <= p.value[1] <= len(DISTRACTORS)):
                problem = f'distractors must be [min, max] with 0 <= min <= max <= {len(DISTRACTORS)}'
            elif p.name == 'scene_seed' and not (
                    p.type_ == Parameter.Type.INTEGER and p.value >= -1):
                problem = 'scene_seed must be an integer >= -1 (-1: no seed of its own)'
            elif p.name == 'camera_noise_std' and not (
                    p.type_ in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER)
                    and 0.0 <= p.value <= 64.0):
                problem = 'camera_noise_std must be a number in [0, 64] (grey levels)'
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _reseed_noise(self, params):
        """Setting ``scene_seed`` (>= 0) restarts the camera noise from it."""
        for p in params:
            if p.name == 'scene_seed' and p.value >= 0:
                self._noise_rng = np.random.default_rng([p.value, 2])

    def _on_randomize_scene(self, request, response):
        seed = self._param('scene_seed')
        rng = self._scene_rng if seed < 0 else np.random.default_rng([seed, 1])
        drawn = self.sim.change_scene(rng, self._param('randomize_lights'),
                                      self._param('distractors'), self._param('scene_variant'))
        if seed >= 0:
            drawn['scene_seed'] = seed
        self._publish_state()
        response.success = True
        response.message = 'scene randomised: ' + json.dumps(drawn)
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request, response):
        self.sim.reset_scene()
        self.sim.reset()
        self._publish_state()
        response.success = True
        response.message = f'home: camera at {np.round(self.sim.camera_pose(), 4).tolist()}'
        return response

    def _on_teleport_random(self, request, response):
        pose = self.sim.random_pose(math.radians(self._param('random_rz_deg')))
        response.success, response.message = self._place(pose)
        return response

    # -- the loop ------------------------------------------------------------------------
    def _tick(self):
        if not self.context.ok():      # shutting down (Ctrl-C): publishing would raise
            return
        self._take_pending_command()
        self.sim.advance(1.0 / self._param('camera_rate'))
        self._publish_state()

    def _take_pending_command(self):
        """Apply a ``cmd_twist`` that is waiting to be taken before the physics advances.

        The executor runs a ready timer before a ready subscription, so where ticks come back
        to back (a host that cannot keep the camera rate) a command sent while a frame rendered
        would wait out the next tick: it acted a frame late, and, capped by its stamp, for half
        a frame (measured: the arm made ~70 % of the commanded motion, two frames late).  Taken
        here, as ``rclpy.wait_for_message`` takes one, it acts from this tick.
        """
        sub = self._command_sub
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is not None:
            self._on_command(taken[0])

    def _publish_state(self):
        stamp = _stamp(self.sim.time)
        image = self.sim.render()
        if not self.context.ok():      # shut down while rendering
            return
        self._clock_pub.publish(Clock(clock=stamp))
        noise = self._param('camera_noise_std')
        if noise > 0:
            image = add_camera_noise(image, self._noise_rng, noise)
        self._image_pub.publish(rgb_to_image_msg(image, stamp, CAMERA_FRAME))
        self._camera_info.header.stamp = stamp
        self._info_pub.publish(self._camera_info)
        joints = JointState(name=list(self.sim.joint_names),
                            position=self.sim.joint_positions().tolist(),
                            velocity=self.sim.joint_velocities().tolist())
        joints.header.stamp = stamp
        self._joint_pub.publish(joints)
        self._tf.publish(stamp, self.sim)
        self._truth_pub.publish(
            pose4_to_pose_stamped(self.sim.camera_pose(), stamp, self._param('base_frame')))
        if self.sim.part_present:   # the part frame: origin on its top face, x along it
            x, y, yaw = self.sim.part_pose()
            self._part_truth_pub.publish(pose4_to_pose_stamped(
                [x, y, self.sim.block_top_z, yaw], stamp, self._param('base_frame')))

    def destroy_node(self):
        """Release the renderer with the node."""
        self.sim.close()
        return super().destroy_node()


def main(args=None):
    """Entry point of ``ros2 run cnn_ibvs_ros mh5_sim``."""
    return run_node(MH5SimNode, args)
