"""pose_estimator: the CNN as a ROS 2 node (one stream per image, shared weights).

Subscribes ``camera/image_raw`` and publishes the estimate of every frame it processes on
``pose_estimate/current`` (geometry_msgs/PoseWithCovarianceStamped, stamped with the image's
stamp; frame_id = the estimate's reference frame, ``part`` for part-relative models; infinite
variances = invalid: the part is not (fully) in view, the pose is outside the trained range or
the image is garbage, see :mod:`cnn_ibvs_ros.core.estimate`).  The goal image's pose goes on
``pose_estimate/goal`` (PoseStamped, latched).  The goal comes from ``~/capture_goal`` (latest
camera frame), the ``goal_image`` topic or the ``goal_image_path`` parameter; a goal image whose
estimate is invalid is refused.  ``~/clear_goal`` drops it and publishes an all-NaN pose on
``pose_estimate/goal`` (latched), which consumers read as "no goal"; so does every start-up, so
a restarted estimator never leaves an old goal in force.

The arm's pose (method ``cnn_aligned``): from ``joint_states`` and ``robot_description``
(the URDF, latched, as robot_state_publisher sends it) the node knows the pose of
``camera_link`` in the arm's base at each joint state, and at a goal image's stamp; each frame
gets the camera's pose and its height change since the goal at its own stamp: a valid
estimate's z is the goal's plus that change, and the images must agree with it
(``max_height_error``); a tracked lock that moves the part in the arm's base further than
``max_part_shift`` since it was acquired has slid and is acquired afresh
(:mod:`cnn_ibvs_ros.learning.part_alignment`).  The part must rest still, on the platform it
was taught on.  Without either topic, or for a goal from the ``goal_image`` topic or a file
(only ``~/capture_goal``'s frame is known to show the arm at its stamp: no height change), the
estimates go out as before and diagnostics say what is unknown.

Threading: subscription callbacks only store the newest message; one worker thread decodes,
runs torch and publishes (the fine stage registers a tracked frame on a helper thread of its own
meanwhile, without torch).  OpenCV runs on its callers' threads (``opencv_threads`` 1): its own
pool's threads would take the worker's real-time priority.  A frame arriving while the worker
is busy replaces the pending one (counted as skipped).  Goal images are estimated on the same
worker, with ``predict_one``.  With the arm's pose in use, the worker waits up to
``JOINTS_WAIT_S`` (10 ms) for the joint states of a frame's stamp where none has come yet.
"""
import math
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import rclpy.clock

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cnn_ibvs_ros.nodes.node_main import run_node
from cnn_ibvs_ros.learning.checkpoint import CheckpointError, load_estimator
from cnn_ibvs_ros.learning.classical import ClassicalEstimator
from cnn_ibvs_ros.learning.crop_stage import load_crop_stage
from cnn_ibvs_ros.learning.part_alignment import (INTERIOR_WEIGHT, LOW_CONTRAST,
                                                  PartAlignedEstimator)
from cnn_ibvs_ros.learning.part_gate import PartGatedEstimator
from cnn_ibvs_ros.core.estimate import CAMERA_FRAME, PART_FRAME
from cnn_ibvs_ros.core.pose import pose4_from_site
from cnn_ibvs_ros.simulation.tf_frames import estimated_part_transform
from cnn_ibvs_ros.simulation.urdf_kinematics import UrdfModel
from cnn_ibvs_ros.core.frame_gaps import FrameGapDetector
from cnn_ibvs_ros.core.arm_pose_history import ArmPoseHistory
from cnn_ibvs_ros.core.realtime import (DEFAULT_OPENCV_THREADS, DEFAULT_PRIORITY, MAX_PRIORITY,
                                        check_priority)
from cnn_ibvs_ros.core.timing import StageTimes
from cnn_ibvs_ros.nodes.image_conversion import (ImageConversionError, WarningThrottle, image_msg_to_rgb,
                                           load_image_file)
from cnn_ibvs_ros.nodes.msg_conversions import (estimate_to_pose_cov_stamped, frame_transform_to_msg,
                                                pose4_to_pose_stamped, stamp_to_seconds)

DEVICE_PATTERN = re.compile(r'auto|cpu|cuda(:\d+)?')
DEVICE_CHOICES = 'auto, cpu, cuda, cuda:N'
METHODS = ('cnn', 'cnn_aligned', 'orb')
CROP_STAGE_OFF = 'none'     # crop_model_path: no crop stage
GOAL_WAIT_S = 30.0
DIAGNOSTICS_PERIOD = 1.0    # s of wall time, as diagnostic_updater          # how long ~/capture_goal waits for the goal's estimate
WARN_THROTTLE_S = 5.0
JOINTS_WAIT_S = 0.01        # s a frame waits for the joint states of its stamp
MAX_ARM_TOLERANCE = 0.05    # m: the largest max_height_error and max_part_shift (a false
                            # lock 7 % off at 0.3 m: 20 mm)

IMAGE_QOS = QoSProfile(
    history=qos_profile_sensor_data.history, depth=1,
    reliability=qos_profile_sensor_data.reliability,
    durability=qos_profile_sensor_data.durability)
LATCHED_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class GoalRefused(Exception):
    """A goal image whose estimate is invalid (no part in view, ...)."""


def _format_pose(pose):
    return 'x={:.4f} y={:.4f} z={:.4f} rz={:.4f}'.format(*pose)


class PoseEstimatorNode(Node):
    """Thin wrapper around :func:`cnn_ibvs_ros.learning.checkpoint.load_estimator`."""

    NODE_NAME = 'pose_estimator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._declare_parameters()
        device = self.get_parameter('device').value
        if not DEVICE_PATTERN.fullmatch(device):
            raise ValueError(f"parameter device='{device}': must be one of {DEVICE_CHOICES}")
        threads = {name: self.get_parameter(name).value
                   for name in ('torch_threads', 'opencv_threads')}
        for name, value in threads.items():
            if value < 0:
                raise ValueError(f'parameter {name}={value}: must be >= 0')
        priority = self.get_parameter('thread_priority').value
        problem = check_priority(priority)
        if problem:
            raise ValueError(f'parameter thread_priority={priority}: {problem}')
        method = self.get_parameter('method').value
        if method not in METHODS:
            raise ValueError(f"parameter method='{method}': must be one of {', '.join(METHODS)}")
        min_confidence = self.get_parameter('min_confidence').value
        if not 0.0 < min_confidence < 1.0:
            raise ValueError(f'parameter min_confidence={min_confidence}: must be in (0, 1)')
        for name in ('min_pose_outline', 'min_fit_margin'):
            value = self.get_parameter(name).value
            if not 0.0 <= value < 1.0:
                raise ValueError(f'parameter {name}={value}: must be in [0, 1)')
        interior_weight = self.get_parameter('interior_weight').value
        if not 0.0 <= interior_weight <= 1.0:
            raise ValueError(f'parameter interior_weight={interior_weight}: must be in [0, 1]')
        for name in ('max_height_error', 'max_part_shift'):
            problem = _tolerance_problem(name, self.get_parameter(name).value)
            if problem:
                raise ValueError(f'parameter {problem}')
        problem = _contrast_problem(self.get_parameter('min_goal_contrast').value)
        if problem:
            raise ValueError(f'parameter {problem}')
        self._lock = threading.Lock()
        self._joints_arrived = threading.Condition(self._lock)
        self._stopping = False
        self._latest = None          # newest camera frame (for ~/capture_goal)
        self._pending = None         # (newest frame not yet taken by the worker, its arrival)
        self._stages = StageTimes(('queue', 'decode', 'joints', 'inference', 'publish', 'total'))
        self._counts = {'processed': 0, 'invalid': 0, 'skipped': 0, 'bad': 0, 'aligned': 0,
                        'recovered': 0, 'slid': 0, 'ambiguous': 0}
        self._goal_pose = None       # cached goal estimate, None = no goal
        self._goal_generation = 0    # bumped by every goal change, so stale jobs don't publish
        self._staged_goal = None     # (path, image) validated by the parameter callback
        self._throttle = WarningThrottle(WARN_THROTTLE_S)   # one per kind of problem
        self._gaps = FrameGapDetector()
        self._last_estimate = None   # the latest Estimate, for diagnostics
        self._last_outline = None    # cnn_aligned: its outline check's fraction on that frame
        self._arm_poses = ArmPoseHistory()   # joint_states -> the camera's pose in the arm's base
        self._chain_joints = None    # robot_description: the joints camera_link's pose needs
        self._goal_height = None     # the camera's height at the goal image, None: unknown
        self._goal_contrast = None   # cnn_aligned: the goal's outline_contrast, None: unknown
        self._last_height_change = None   # the latest frame's (diagnostics)
        self._last_part_shift = None      # cnn_aligned: the latest tracked frame's (diagnostics)
        self._reported_missing = 0
        # The one thread that runs torch: it loads the model, then serves frames and goals.
        self._worker = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix='pose_estimator_worker',
            initializer=self._init_worker,
            initargs=(threads['torch_threads'], threads['opencv_threads']))
        try:  # CheckpointError (file + problem) propagates: no model, no node.
            cnn = self._worker.submit(
                load_estimator, self.get_parameter('model_path').value or None, device,
                min_confidence).result()
        except BaseException:
            self._worker.shutdown()
            raise
        self.get_logger().info(
            f'model loaded on {cnn.device}, input size {cnn.input_size}, '
            f"estimates in frame '{cnn.reference_frame}'")
        orb = ClassicalEstimator(goal_depth=self.get_parameter('orb_goal_depth').value)
        if self.get_parameter('orb_part_check').value:
            if cnn.reference_frame == PART_FRAME:
                orb = PartGatedEstimator(orb, cnn)
            else:
                self.get_logger().warn(
                    f"orb_part_check: the model's frame is '{cnn.reference_frame}', it has no "
                    'part-in-view output: method orb runs unchecked')
        coarse = cnn
        crop_path = self.get_parameter('crop_model_path').value
        if cnn.reference_frame == PART_FRAME and crop_path != CROP_STAGE_OFF:
            try:  # CheckpointError propagates, as the model's
                coarse = self._worker.submit(load_crop_stage, cnn, crop_path or None, device,
                                             min_confidence=min_confidence).result()
            except BaseException:
                self._worker.shutdown()
                raise
            self.get_logger().info('crop stage loaded: the CNN looks again at a '
                                   'full-resolution crop around the part')
        self._estimators = {'cnn': coarse, 'orb': orb}
        if cnn.reference_frame == PART_FRAME:   # the fine stage needs the part's geometry
            self._estimators['cnn_aligned'] = PartAlignedEstimator(
                coarse, min_pose_outline=self.get_parameter('min_pose_outline').value,
                min_fit_margin=self.get_parameter('min_fit_margin').value,
                interior_weight=self.get_parameter('interior_weight').value,
                max_height_error=self.get_parameter('max_height_error').value,
                max_part_shift=self.get_parameter('max_part_shift').value)
        if method not in self._estimators:
            self._worker.shutdown()
            raise ValueError(f"parameter method='{method}' needs a part-relative model; "
                             f"'{self.get_parameter('model_path').value}' estimates in frame "
                             f"'{cnn.reference_frame}'")
        self._estimator = self._estimators[method]
        self._frame_id = self._estimator.reference_frame

        self._current_pub = self.create_publisher(
            PoseWithCovarianceStamped, 'pose_estimate/current', 1)
        self._goal_pub = self.create_publisher(PoseStamped, 'pose_estimate/goal', LATCHED_QOS)
        self._publish_no_goal()   # a (re)started estimator has no goal: say so, latched
        self._tf_pub = self._make_tf_publisher()
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics,
                          clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
        self._image_sub = self.create_subscription(
            Image, 'camera/image_raw', self._on_image, IMAGE_QOS)
        self.create_subscription(Image, 'goal_image', self._on_goal_image, 1)
        self.create_subscription(String, 'robot_description', self._on_description, LATCHED_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_joints, 10)
        self.create_service(Trigger, '~/capture_goal', self._on_capture_goal)
        self.create_service(Trigger, '~/clear_goal', self._on_clear_goal)

        goal_path = self.get_parameter('goal_image_path').value
        if goal_path:
            try:
                self._set_goal(load_image_file(goal_path), f"file '{goal_path}'", None)
            except ImageConversionError as exc:
                self.get_logger().error(f'goal_image_path: {exc}; starting without a goal')
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _declare_parameters(self):
        def desc(text, type_, read_only=False, constraints=''):
            return ParameterDescriptor(description=text, type=type_, read_only=read_only,
                                       additional_constraints=constraints)

        string, integer = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER
        self.declare_parameter('model_path', '', desc(
            "checkpoint (.pt) to load; '' = the shipped model", string, read_only=True))
        self.declare_parameter('crop_model_path', '', desc(
            'checkpoint of the crop stage, a second CNN on a full-resolution crop around the '
            "part that refines the CNN's pose and decides validity (methods cnn and "
            f"cnn_aligned, part-relative models); '' = the shipped one, '{CROP_STAGE_OFF}' = "
            'no crop stage', string, read_only=True))
        self.declare_parameter('device', 'auto', desc(
            'torch device for inference', string, True, 'one of: ' + DEVICE_CHOICES))
        self.declare_parameter('torch_threads', 1, desc(
            'CPU threads for torch on the worker; 0 = torch default', integer, True, '>= 0'))
        self.declare_parameter('opencv_threads', DEFAULT_OPENCV_THREADS, desc(
            "threads of OpenCV's pool for the whole node (1 = each call on its caller's "
            "thread); 0 = OpenCV's default (one per core). The pool's threads take the "
            'real-time priority of the thread that starts them, whatever thread calls',
            integer, True, '>= 0'))
        self.declare_parameter('thread_priority', DEFAULT_PRIORITY, desc(
            "SCHED_FIFO priority of the node's threads (inference, callbacks, DDS) under ros2 "
            'run (0 = normal scheduling); refused without permission, with a warning '
            '(docs/safety.md)',
            integer, True, f'0 .. {MAX_PRIORITY}'))
        self.declare_parameter('goal_image_path', '', desc(
            "image file used as the goal; setting it (again) loads it; '' = none", string))
        self.declare_parameter('min_confidence', 0.5, desc(
            'an estimate whose part-in-view confidence is below this is invalid',
            ParameterType.PARAMETER_DOUBLE, True, 'in (0, 1)'))
        self.declare_parameter('min_pose_outline', 0.65, desc(
            "method cnn_aligned: an estimate is invalid where fewer than this fraction of the "
            "part's outline, projected at its pose, lies within 1 px of an edge of the image, "
            'or where the part turned end for end fits better (a registration not bound to '
            'the network must fit 0.15 more); 0 = no check',
            ParameterType.PARAMETER_DOUBLE, True, 'in [0, 1)'))
        self.declare_parameter('min_fit_margin', 0.1, desc(
            "method cnn_aligned: an estimate is invalid where the registration that passed the "
            "outline check has less than this fraction of the goal's points on an edge more "
            'than another registration of the same frame 3 px or more away (the frame fits two '
            'places about as well: a dim part in sensor noise); 0 = no check',
            ParameterType.PARAMETER_DOUBLE, True, 'in [0, 1)'))
        self.declare_parameter('interior_weight', INTERIOR_WEIGHT, desc(
            "method cnn_aligned: weight of the goal's edge points inside the part's top face "
            '(its grooves and steps, whose shadows move with the light) in the refinement of '
            'the pose that goes out, which moves it by at most 1 px and leaves the checks and '
            'the track as they were; 1 = no refinement',
            ParameterType.PARAMETER_DOUBLE, True, 'in [0, 1]'))
        self.declare_parameter('max_height_error', 0.005, desc(
            "method cnn_aligned: where the arm's joint_states and robot_description give the "
            "camera's height change since the goal image, a valid estimate's z is the goal's "
            'plus that change, and a registration whose change of standoff differs from it by '
            "more than this (m) does not count (the part rests on the platform it was taught "
            "on); 0 = the arm's height is not used",
            ParameterType.PARAMETER_DOUBLE, constraints=f'in [0, {MAX_ARM_TOLERANCE:g}] m'))
        self.declare_parameter('max_part_shift', 0.003, desc(
            "method cnn_aligned: where the arm's joint_states and robot_description give the "
            "camera's pose, a tracked frame whose estimate puts the part's outline further than "
            'this (m) from where the lock\'s acquisition put it in the arm\'s base is not '
            'tracked but acquired afresh (the part lies still while the arm servos: the lock '
            "slid along an edge); 0 = no check",
            ParameterType.PARAMETER_DOUBLE, constraints=f'in [0, {MAX_ARM_TOLERANCE:g}] m'))
        self.declare_parameter('min_goal_contrast', LOW_CONTRAST, desc(
            "method cnn_aligned: warn (log, ~/capture_goal's reply, diagnostics) when the part's "
            'outline stands out from its surroundings in the goal image by less than this '
            '(grey levels, the median over the outline of the largest colour channel\'s step): '
            'servo runs in light that dim missed a third of the time (docs/integration.md); '
            '0 = no warning', ParameterType.PARAMETER_DOUBLE, constraints='>= 0 grey levels'))
        self.declare_parameter('camera_link', CAMERA_FRAME, desc(
            "the camera's link in robot_description, whose pose max_height_error and "
            'max_part_shift use',
            string, read_only=True))
        self.declare_parameter('method', 'cnn', desc(
            'estimator: cnn (the network, part-relative), cnn_aligned (the network, refined by '
            "aligning the goal image's part with the current image; part-relative models) or orb "
            '(the classical baseline: ORB matches + RANSAC similarity against the goal image); '
            'a change clears the goal',
            string, constraints='one of: ' + ', '.join(METHODS)))
        self.declare_parameter('part_frame', 'part', desc(
            "TF frame of the estimated part: every valid part-relative estimate is sent on /tf "
            "as <image frame_id> -> part_frame at the image's stamp; '' = no TF",
            string, read_only=True))
        self.declare_parameter('orb_part_check', True, desc(
            "method orb: also run the CNN's part-in-view output on every image and refuse "
            'the ORB estimate when it says the part is not (fully) in view (ORB alone matches '
            'the platform and servos to where the goal was taught in the world, part or not)',
            ParameterType.PARAMETER_BOOL, read_only=True))
        self.declare_parameter('orb_goal_depth', 0.31, desc(
            'method orb: distance (m) from the goal camera to the platform plane; scales the '
            'translation estimates', ParameterType.PARAMETER_DOUBLE, constraints='in (0.05, 2]'))

    # ---------------------------------------------------------------- parameters

    def _validate_parameters(self, params):
        """on-set callback: refuse bad values; a goal file is loaded here so errors can refuse."""
        self._staged_goal = None
        for param in params:
            if param.name == 'method' and param.value not in METHODS:
                return SetParametersResult(
                    successful=False, reason=f'method must be one of {", ".join(METHODS)}')
            if param.name == 'method' and param.value not in self._estimators:
                return SetParametersResult(
                    successful=False, reason=f'method {param.value} needs a part-relative model')
            if param.name == 'orb_goal_depth' and not 0.05 < param.value <= 2.0:
                return SetParametersResult(
                    successful=False, reason='orb_goal_depth must be in (0.05, 2] m')
            if param.name in ('max_height_error', 'max_part_shift') and \
                    _tolerance_problem(param.name, param.value):
                return SetParametersResult(
                    successful=False, reason=_tolerance_problem(param.name, param.value))
            if param.name == 'min_goal_contrast' and _contrast_problem(param.value):
                return SetParametersResult(
                    successful=False, reason=_contrast_problem(param.value))
            if param.name == 'goal_image_path' and param.value:
                try:
                    self._staged_goal = (param.value, load_image_file(param.value))
                except ImageConversionError as exc:
                    return SetParametersResult(
                        successful=False, reason=f'{exc}; the current goal is kept')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params):
        """post-set callback: act on accepted values."""
        for param in params:
            if param.name == 'orb_goal_depth':
                self._worker.submit(self._estimators['orb'].set_goal_depth, param.value)
            if param.name in ('max_height_error', 'max_part_shift') and \
                    'cnn_aligned' in self._estimators:
                setattr(self._estimators['cnn_aligned'], param.name, param.value)
            if param.name == 'method' and self._estimators[param.value] is not self._estimator:
                self._worker.submit(self._switch_method, param.value).result()
        if self._staged_goal is not None:
            path, image = self._staged_goal
            self._staged_goal = None
            self._set_goal(image, f"file '{path}'", None)

    # ---------------------------------------------------------------- camera frames

    def _on_image(self, msg):
        with self._lock:
            self._latest = msg
            if self._stopping:
                return
            replaced = self._pending is not None
            self._pending = (msg, time.perf_counter())
        if replaced:  # the worker will pick up this newer frame instead
            skipped = self._count('skipped')
            self.get_logger().debug(f'{skipped} frames skipped so far (worker busy)',
                                    throttle_duration_sec=WARN_THROTTLE_S)
        else:
            self._worker.submit(self._process_pending)

    def _count(self, key):
        with self._lock:
            self._counts[key] += 1
            return self._counts[key]

    def _process_pending(self):
        """Worker: decode the newest frame, estimate its pose, publish it."""
        with self._lock:
            (msg, arrival), self._pending = self._pending, None
            missing = self._gaps.update(stamp_to_seconds(msg.header.stamp))
        if missing and self._throttle.ready('gap'):
            self.get_logger().warn(f'{missing} camera frame(s) missing before the one stamped '
                                   f'{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d} '
                                   f'({self._gaps.missing} so far; see docs/safety.md on the '
                                   f'DDS profile)')
        self._stages.start(since=arrival)
        self._stages.mark('queue')
        try:
            image = image_msg_to_rgb(msg)
        except ImageConversionError as exc:
            bad = self._count('bad')
            if self._throttle.ready(exc.kind):
                self.get_logger().warn(f'skipping camera frame: {exc} ({bad} bad frames so far)')
            return
        self._stages.mark('decode')
        aligned = self._estimator is self._estimators.get('cnn_aligned')
        change, arm = (self._arm_at(stamp_to_seconds(msg.header.stamp)) if aligned
                       else (None, None))
        self._stages.mark('joints')
        try:
            estimate = (self._estimator.estimate(image, change, arm) if aligned
                        else self._estimator.estimate(image))
        except Exception as exc:  # keep the worker alive whatever torch throws
            if self._throttle.ready('inference'):
                self.get_logger().error(f'inference failed: {exc!r}')
            return
        self._stages.mark('inference')
        stats = getattr(self._estimator, 'last_stats', None) or {}
        with self._lock:
            self._last_estimate, self._last_outline = estimate, stats.get('pose_outline')
            self._last_height_change = change
            self._last_part_shift = stats.get('part_shift')
        # Counted before publishing: whoever receives the estimate sees it counted.
        self._count('processed' if estimate.valid else 'invalid')
        if stats.get('aligned'):
            self._count('aligned')   # cnn_aligned: the fine stage counted for this frame
        if stats.get('recovered'):
            self._count('recovered')     # ... found by the search beyond the coarse stage
        if stats.get('ambiguous'):       # another place fitted about as well: refused
            self._count('ambiguous')
        if stats.get('slid'):            # a tracked registration moved the part: acquired afresh
            slid = self._count('slid')
            if self._throttle.ready('slid'):
                self.get_logger().info(
                    f"tracked lock slid: the part's outline {1e3 * stats['part_shift']:.1f} mm "
                    f'from where its acquisition put it in the arm\'s base (max_part_shift), '
                    f'acquired afresh ({slid} such frames so far)')
        self._current_pub.publish(estimate_to_pose_cov_stamped(estimate, msg.header.stamp))
        if self._tf_pub is not None and estimate.valid and estimate.frame == PART_FRAME:
            self._publish_part_tf(estimate.pose, msg.header)
        self._stages.mark('publish')
        self._stages.record('total', 1e3 * (time.perf_counter() - arrival))
        if not estimate.valid and self._throttle.ready('invalid'):
            self.get_logger().warn(f'invalid estimate: {estimate.reason}')

    # ---------------------------------------------------------------- goal

    def _set_goal(self, image, source, stamp, captured=False):
        """Queue the estimate of a goal image on the worker; returns its Future (-> pose).
        ``captured``: the latest camera frame (``~/capture_goal``), the one goal image known
        to show the arm's pose at its stamp: the arm's height there is the goal's."""
        with self._lock:
            self._goal_generation += 1
            generation = self._goal_generation
        return self._worker.submit(self._estimate_goal, image, source, stamp, generation,
                                   captured)

    def _estimate_goal(self, image, source, stamp, generation, captured):
        try:
            estimate = self._estimator.estimate_goal(image)
        except Exception as exc:
            self.get_logger().error(f'goal from {source} not set: inference failed: {exc!r}')
            raise
        if not estimate.valid:
            kept = getattr(self._estimator, 'has_goal', True)   # orb drops its old goal
            if not kept:
                with self._lock:
                    self._drop_goal()
            self.get_logger().error(f'goal from {source} refused: {estimate.reason}; '
                                    f"{'the current goal is kept' if kept else 'no goal now'}")
            raise GoalRefused(estimate.reason)
        pose = estimate.pose
        contrast = getattr(self._estimator, 'goal_contrast', None)
        note = self._contrast_note(contrast)
        with self._lock:
            if generation != self._goal_generation:   # cleared or replaced meanwhile
                return pose, note
            self._goal_pose, self._goal_contrast = pose, contrast
            # (only a captured frame is known to show the arm's pose at its stamp)
            arm = self._arm_poses.at(stamp_to_seconds(stamp)) if captured else None
            self._goal_height = None if arm is None else float(arm[2])
            stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
            self._goal_pub.publish(pose4_to_pose_stamped(pose, stamp, self._frame_id))
        self.get_logger().info(f'goal set from {source}: {_format_pose(pose)}')
        if note:
            self.get_logger().warn(f'goal from {source}: {note}')
        return pose, note

    def _contrast_note(self, contrast):
        """The warning for a goal whose outline contrast is below ``min_goal_contrast``, or ''."""
        least = self.get_parameter('min_goal_contrast').value
        if contrast is None or contrast >= least:
            return ''
        return (f"the part's outline stands out by only {contrast:.1f} grey levels (< "
                f'min_goal_contrast {least:g}): in light this dim many frames are refused; '
                'light the part or give it a background it stands out from')

    def _on_goal_image(self, msg):
        try:
            image = image_msg_to_rgb(msg)
        except ImageConversionError as exc:
            self.get_logger().warn(f'ignoring goal_image: {exc}',
                                   throttle_duration_sec=WARN_THROTTLE_S)
            return
        self._set_goal(image, 'goal_image topic', msg.header.stamp)

    def _on_capture_goal(self, request, response):
        with self._lock:
            msg = self._latest
        if msg is None:
            response.success = False
            response.message = f'no camera frame received yet on {self._image_sub.topic_name}'
            return response
        try:
            image = image_msg_to_rgb(msg)
        except ImageConversionError as exc:
            response.success = False
            response.message = f'latest camera frame unusable: {exc}'
            return response
        future = self._set_goal(image, 'captured camera frame', msg.header.stamp, captured=True)
        try:
            pose, note = future.result(timeout=GOAL_WAIT_S)
        except GoalRefused as exc:
            response.success = False
            response.message = f'goal refused: {exc}'
            return response
        except Exception as exc:
            response.success = False
            response.message = f'goal estimate failed: {exc!r}'
            return response
        response.success = True
        response.message = 'goal captured: ' + _format_pose(pose) + (
            f'; warning: {note}' if note else '')
        return response

    def _on_clear_goal(self, request, response):
        with self._lock:
            had_goal = self._goal_pose is not None
            self._drop_goal()
        response.success = True
        response.message = 'goal cleared' if had_goal else 'there was no goal'
        self.get_logger().info(response.message)
        return response

    def _publish_diagnostics(self):
        """`<full name>: estimator` at 1 Hz of wall time: counts, gaps, the latest validity."""
        with self._lock:
            counts, missing, estimate = dict(self._counts), self._gaps.missing, self._last_estimate
            outline = self._last_outline
            height = self._height_status(self._last_height_change)
            shift = self._last_part_shift
            contrast = self._goal_contrast
        goal_note = self._contrast_note(contrast)
        level, message = DiagnosticStatus.OK, 'estimating'
        if estimate is None:
            level, message = DiagnosticStatus.WARN, 'no camera frame estimated yet'
        elif not estimate.valid:
            level, message = DiagnosticStatus.WARN, f'invalid: {estimate.reason}'
        if goal_note:
            level = max(level, DiagnosticStatus.WARN)
            message += f'; goal: {goal_note}'
        if missing > self._reported_missing:
            level = max(level, DiagnosticStatus.WARN)
            message += f'; {missing - self._reported_missing} frame(s) missing in the last period'
        self._reported_missing = missing
        values = [KeyValue(key='method', value=self.get_parameter('method').value),
                  KeyValue(key='frame', value=self._frame_id),
                  KeyValue(key='goal', value=str(self._goal_pose is not None)),
                  KeyValue(key='confidence',
                           value='' if estimate is None else f'{estimate.confidence:.3f}'),
                  KeyValue(key='pose outline',
                           value='' if outline is None else f'{outline:.3f}'),
                  KeyValue(key='goal contrast',
                           value='' if contrast is None else f'{contrast:.1f}'),
                  KeyValue(key='arm height', value=height),
                  KeyValue(key='part shift',
                           value='' if shift is None else f'{1e3 * shift:.2f} mm'),
                  KeyValue(key='missing frames', value=str(missing))]
        values += [KeyValue(key=f'{key} frames', value=str(n)) for key, n in counts.items()]
        values += [KeyValue(key=key, value=text) for key, text in self._stages.key_values()]
        status = DiagnosticStatus(level=level, name=f'{self.get_fully_qualified_name()}: estimator',
                                  message=message, hardware_id='camera', values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def _make_tf_publisher(self):
        """/tf publisher for the estimated part, or None (part_frame '' or no tf2_msgs)."""
        if not self.get_parameter('part_frame').value:
            return None
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            self.get_logger().warn('tf2_msgs is not installed: the estimated part is not sent '
                                   'on /tf (see docs/tf_and_description.md)')
            return None
        self._tf_message = TFMessage
        self._part_frame = self.get_parameter('part_frame').value   # read-only
        return self.create_publisher(TFMessage, '/tf', 10)

    def _publish_part_tf(self, pose, header):
        """<camera frame> -> part_frame from a part-relative estimate, at the image's stamp."""
        frame = estimated_part_transform(pose, header.frame_id or CAMERA_FRAME, self._part_frame)
        self._tf_pub.publish(self._tf_message(
            transforms=[frame_transform_to_msg(frame, header.stamp, TransformStamped)]))

    def _switch_method(self, method):
        """Worker: make ``method`` the estimator; the goal is cleared (it was another's)."""
        with self._lock:
            self._estimator = self._estimators[method]
            self._frame_id = self._estimator.reference_frame
            self._drop_goal()
        self.get_logger().info(f"method {method}: estimates in frame '{self._frame_id}'; "
                               f'goal cleared, set a new one')

    def _drop_goal(self):
        """(Under the lock.)  No goal now: stale goal jobs do not publish, and the latched
        "no goal" goes out."""
        self._goal_generation += 1
        self._goal_pose = self._goal_height = self._goal_contrast = None
        self._publish_no_goal()

    # ---------------------------------------------------------------- the arm's pose

    def _on_description(self, msg):
        """robot_description: the URDF whose ``camera_link`` pose the joint states give."""
        link = self.get_parameter('camera_link').value
        try:
            model = UrdfModel(msg.data)
        except (ValueError, SyntaxError, AttributeError) as exc:   # (ParseError: SyntaxError)
            self.get_logger().error(f'robot_description is not a usable URDF ({exc}): the '
                                    "arm's pose is unknown")
            model = None
        if model is not None and link not in model.links:
            self.get_logger().error(f"robot_description has no link '{link}' (camera_link): "
                                    "the arm's pose is unknown")
            model = None
        with self._lock:
            if model is None:
                self._chain_joints, self._arm_poses = None, ArmPoseHistory()
                return
            self._chain_joints = {j.name for j in model.chain(link) if j.moving}
            # (forward kinematics only for the joint states a frame's lookup uses)
            self._arm_poses = ArmPoseHistory(pose=lambda positions: _camera_pose(
                model.link_pose(link, positions)))

    def _on_joints(self, msg):
        """joint_states: the arm's joints at the message's stamp, for the camera's pose."""
        with self._lock:
            needed = self._chain_joints
        if needed is None:
            return
        positions = dict(zip(msg.name, msg.position))
        missing = needed - positions.keys()
        if missing:
            if self._throttle.ready('joints'):
                self.get_logger().warn(f'joint_states lacks joints {sorted(missing)} of '
                                       "robot_description: the arm's pose is unknown")
            return
        with self._lock:
            self._arm_poses.add(stamp_to_seconds(msg.header.stamp), positions)
            self._joints_arrived.notify_all()

    def _arm_at(self, stamp):
        """(The camera's height at ``stamp`` (s) minus at the goal image, its 4-DOF pose in
        the arm's base at ``stamp``), each None where unknown.  Waits up to JOINTS_WAIT_S for
        a joint state at or after ``stamp`` (a frame is often published just before the joint
        states of its instant), then extrapolates; not where neither check would use it."""
        fine = self._estimators['cnn_aligned']
        with self._lock:
            used = fine.max_part_shift or (fine.max_height_error and self._goal_height is not None)
            if used and len(self._arm_poses):
                self._joints_arrived.wait_for(lambda: self._arm_poses.newest >= stamp,
                                              JOINTS_WAIT_S)
            now, goal = self._arm_poses.at(stamp), self._goal_height
        return (None if now is None or goal is None else float(now[2]) - goal), now

    def _height_status(self, change):
        """(Under the lock.)  What the diagnostics say of the arm's height."""
        if self._estimator is not self._estimators.get('cnn_aligned') or \
                not self.get_parameter('max_height_error').value:
            return 'not used'
        if change is not None:
            return f'{1e3 * change:+.1f} mm since the goal'
        if self._chain_joints is None:
            return 'unknown: no robot_description with camera_link'
        if not len(self._arm_poses):
            return 'unknown: no joint_states'
        return ('unknown: no height at the goal image' if self._goal_pose is not None
                and self._goal_height is None else 'unknown at the latest frame')

    def _publish_no_goal(self):
        """The latched all-NaN pose: "no goal" for current and late subscribers."""
        self._goal_pub.publish(pose4_to_pose_stamped(
            [math.nan] * 4, self.get_clock().now().to_msg(), self._frame_id))

    # ---------------------------------------------------------------- state and shutdown

    @property
    def goal_pose(self):
        """Cached (4,) goal estimate, or None without a goal."""
        with self._lock:
            return self._goal_pose

    @property
    def frame_counts(self):
        """Counts of camera frames: processed (valid estimate), invalid (estimate marked
        invalid), skipped (replaced while busy), bad (undecodable), aligned (method
        cnn_aligned: the alignment refined the estimate), recovered (of those, found where
        the coarse stage was refused or far off: the search where the part was last seen, or
        the wide search), slid (a tracked registration moved the part further than
        max_part_shift in the arm's base: acquired afresh), ambiguous (method cnn_aligned:
        refused, another place fitted the frame's edges within min_fit_margin as well)."""
        with self._lock:
            return dict(self._counts)

    @staticmethod
    def _init_worker(torch_threads, opencv_threads):
        if torch_threads:
            import torch
            torch.set_num_threads(torch_threads)
        if opencv_threads:     # (process-wide: the searches' thread too)
            cv2.setNumThreads(opencv_threads)

    def destroy_node(self):
        """Stop the worker (finishing the job it is on) before destroying the node."""
        with self._lock:
            self._stopping = True
        self._worker.shutdown(wait=True, cancel_futures=True)
        return super().destroy_node()


def _contrast_problem(value):
    """Why ``min_goal_contrast`` = ``value`` is refused, or ''."""
    if not (math.isfinite(value) and value >= 0.0):
        return f'min_goal_contrast={value}: must be >= 0 (grey levels)'
    return ''


def _tolerance_problem(name, value):
    """Why ``max_height_error`` or ``max_part_shift`` (``name``) = ``value`` is refused, or ''."""
    if not 0.0 <= value <= MAX_ARM_TOLERANCE:
        return f'{name}={value}: must be in [0, {MAX_ARM_TOLERANCE:g}] m'
    return ''


def _camera_pose(transform):
    """The 4-DOF pose (x, y, z, Rz) of a camera frame given as a 4x4 transform."""
    return pose4_from_site(transform[:3, 3], transform[:3, :3])


def main(args=None):
    """Entry point of ``ros2 run cnn_ibvs_ros pose_estimator``."""
    return run_node(PoseEstimatorNode, args, fatal=(CheckpointError, ValueError))
