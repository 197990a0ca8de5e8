"""Decoupled proportional servo law (paper sec. 3.3, eq. 8-12) with the safety logic around it.

ROS-free core of the ``servo_controller`` node.  Estimates r_c and the goal r* are 4-DOF poses
(x, y, z in m, Rz in rad) in one *reference frame* (:mod:`cnn_ibvs_ros.core.estimate`).  For the
error e = r_c - r* (Rz wrapped to (-pi, pi]) the velocity in the reference frame's axes is

    v_i = clip(-gain_i * e_i, -max_speed_i, +max_speed_i),   i in (x, y, z, rz)

with gains in 1/s, so v is in m/s and rad/s.  Each axis is clamped on its own, which keeps the
four loops decoupled as in the paper; then the linear part (vx, vy, vz) is scaled down as a
whole, its direction kept, to a norm of at most ``max_linear_speed``: the speed, whichever way
the camera goes, is what bounds the travel after a node dies.  It is sent in
``command_frame``: ``camera_optical_frame`` (any reference frame: v is turned by the current
heading, so it reduces e for any part yaw) or ``base_link`` (only when the reference frame is
``base_link``: the paper's formulation).

Delay-aware control: the estimate is of the pose when its image was taken.  The commands sent
since then (each in force until the next, or until the robot's command watchdog halts it:
``command_timeout``) have moved the camera on; the law is applied to the
pose predicted forward with them, r_c + integral(v dt) from the image stamp to now (a Smith
predictor for the integrator plant), so a frame or two of latency does not make it overshoot.

:class:`ServoController` is the state machine around the law; time is passed in explicitly, a
monotonic wall time ``now`` (freshness: works when ``/clock`` stops) and the node's clock
``ros_now`` (sim time; image stamps and command stamps are on it).  Input age counts on the
node's clock, so a simulator slower than real time is not taken for lost input, and on wall
time once that clock has not advanced for ``input_timeout``:

* ``disabled``    -- not enabled; zero velocity.
* ``idle``        -- enabled, waiting for the first estimates: nothing moves until two
  agree (a single garbage frame is never taken as the first reference); zero velocity.
* ``stale_input`` -- the last estimate is older than ``input_timeout`` (before any motion).
* ``no_goal``     -- no goal pose (before any motion).
* ``untrusted``   -- the trust gate refuses the latest estimate: marked invalid, in another
  frame than the goal, outside the trusted range, older than the one before (out of order), or
  a jump from the last trusted estimate larger than the commanded motion explains.  Recovers by
  itself when trusted estimates return, or when ``reanchor_after`` estimates of the still arm
  agree (a new reference, as two do after enable); convergence is counted afresh.  A jump
  that the two estimates' own variances cannot explain either (beyond ``JUMP_SIGMAS`` sigmas
  of both: two estimates each sure to a millimetre that disagree by centimetres) is never
  re-anchored on: one of them is wrong and nothing tells which, so the arm stays still until
  estimates return near the last trusted one, or until re-enable.
* ``fault``       -- latched: input lost, goal gone, the clock or the image stamps jumped back
  (image stamps by more than ``input_timeout``), or the estimate source restarted, after motion
  was commanded.  Stays until :meth:`set_enabled`.
* ``servoing``    -- commanding the P velocity.
* ``converged``   -- every |e_i| stayed below ``tolerances[i]`` for ``converge_cycles``
  consecutive estimates, or (``converge_on_mean``) the mean of those errors did, where the
  estimates' own variances say their mean resolves the tolerance (sqrt(mean variance /
  converge_cycles) < tolerance on every axis; zero variances, ROS's "unknown", do not) and
  the errors scatter about their mean no more than those variances allow
  (:func:`scatter_is_noise`): errors still running in, or through the goal and back as the
  arm overshoots, are motion, not noise.  The P velocity is still commanded; the state
  is left only when some |e_i| of the latest error (of the mean) exceeds
  ``hysteresis * tolerances[i]``.  The mean averages the frame-to-frame noise of a precise
  estimate at the goal (under sensor noise the fine stage's z, sigma 1 mm, moves by 1-2 mm
  while the arm stands within 0.3 mm), which five errors in a row within 0.5 mm rarely get
  through; an estimate that cannot resolve the tolerance (the CNN's alone, sigma ~5 mm in z)
  is not averaged into a claim it cannot make.  No rule tells a bias from the truth.

Every stop sends one zero command (``ServoOutput.command``) and then nothing.
"""
import bisect
import dataclasses
import enum
import functools
import math
from statistics import NormalDist

import numpy as np

from cnn_ibvs_ros.core.estimate import BASE_FRAME, CAMERA_FRAME, reference_to_optical
from cnn_ibvs_ros.core.pose import pose_error, wrap_angle

# Hard bounds (the MH5 simulator's own clamps): no configuration may command more than this.
MAX_LINEAR_SPEED = 0.25      # m/s per axis
MAX_ANGULAR_SPEED = 1.5      # rad/s
MAX_LINEAR_NORM = math.sqrt(3.0) * MAX_LINEAR_SPEED   # m/s, all three axes at their clamps
# Per-estimate gain gain/estimate_rate must stay below this: with a frame of delay the loop
# e[k+1] = e[k] - K e[k-1] is stable for K < 1; 0.5 leaves room for a second frame.
MAX_FRAME_GAIN = 0.5
MAX_INPUT_TIMEOUT = 1.0      # s; longer switches the input watchdog off in practice
MAX_JUMP_TOLERANCE = (0.05, 0.05, 0.05, math.radians(30.0))   # wider switches the gate off
COMMAND_FRAMES = (CAMERA_FRAME, BASE_FRAME)
CONFIRM_CANDIDATES = 5       # estimates kept while waiting for two that agree (after enable)
MAX_REANCHOR = 10            # reanchor_after above this is as good as off
# A refused jump beyond the commanded motion by more than this many sigmas of both estimates'
# variances (sqrt(var_trusted + var_new)) is a contradiction, never a new reference.  (The fine
# stage, sigma 1 mm in z: 5.7 mm beyond the allowance; a coarse estimate, sigma >= 5 mm in z:
# 20 mm and more, its hand-over to the fine stage.)
JUMP_SIGMAS = 4.0
# The mean of the last errors counts for convergence only where they scatter about it no more
# than their variances allow: per axis sum((e_i - mean)^2 / var_i) below the chi-square
# quantile of this tail probability.  Errors that still run in (or through the goal and back)
# are the arm moving, and their mean is not where it is.
STILL_TAIL = 1e-3
CONFIRMING = 'enabled, waiting for two current pose estimates that agree'


class ServoState(str, enum.Enum):
    """States of :class:`ServoController`; the value is the name shown in diagnostics."""

    DISABLED = 'disabled'
    IDLE = 'idle'
    STALE_INPUT = 'stale_input'
    NO_GOAL = 'no_goal'
    UNTRUSTED = 'untrusted'
    FAULT = 'fault'
    SERVOING = 'servoing'
    CONVERGED = 'converged'

    @property
    def moving(self):
        """True in the states that command the P velocity (all others command zero)."""
        return self in (ServoState.SERVOING, ServoState.CONVERGED)


def _vector4(name, value):
    try:
        vec = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f'{name} must be a list of 4 numbers (x, y, z, rz), got {value!r}') from None
    if len(vec) != 4:
        raise ValueError(f'{name} must have 4 values (x, y, z, rz), got {len(vec)}')
    if not all(math.isfinite(v) for v in vec):
        raise ValueError(f'{name} must be finite, got {list(vec)}')
    return vec


def _positive(name, value, upper=math.inf, unit=''):
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not 0.0 < value <= upper:
        bound = f' and <= {upper:g}{unit}' if math.isfinite(upper) else ''
        raise ValueError(f'{name} must be > 0{bound}, got {value!r}')


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """Tuning of the servo law; every vector is ordered (x, y, z, rz).

    gains: P gains lambda_i in 1/s, 0 <= gain <= MAX_FRAME_GAIN * estimate_rate.
    max_speed: per-axis speed limits, m/s for x, y, z and rad/s for rz (0 < s <= the hard
        bounds MAX_LINEAR_SPEED / MAX_ANGULAR_SPEED).
    max_linear_speed: limit on the norm of (vx, vy, vz), m/s (0 < s <= MAX_LINEAR_NORM); above
        it the three are scaled down together.
    tolerances: convergence tolerances on |e_i|, m and rad (> 0).
    converge_cycles: consecutive in-tolerance estimates needed to declare convergence (>= 1).
    converge_on_mean: converge on the mean of the last ``converge_cycles`` errors (Rz: their
        circular mean) instead of on each of them where the estimates' variances resolve the
        tolerances (module docstring).
    hysteresis: converged is kept while every |e_i| (of the mean, with converge_on_mean) <=
        hysteresis * tolerances[i] (>= 1).
    input_timeout: an estimate older than this (s, by arrival, on the node's clock; on wall time
        once that clock has stopped for as long) is stale; 2 / estimate_rate .. MAX_INPUT_TIMEOUT.
    estimate_rate: the rate estimates come at (Hz); bounds the gains and the timeout.
    jump_tolerance: the trust gate's allowance (m, rad) for a change between trusted
        estimates beyond the commanded motion (0 < tol <= MAX_JUMP_TOLERANCE).
    trusted_min, trusted_max: the poses the estimator is trusted on (its trained range, in the
        reference frame); rz is compared wrapped, min <= -pi and max >= pi = any heading.
    reference_frame: the frame estimates and goal must be in ('' = any, as long as they agree).
    command_frame: ``camera_optical_frame`` or ``base_link`` (needs reference_frame base_link).
    reanchor_after: after a refused jump, this many agreeing estimates of the still arm become
        the new reference (as two do after enable), unless the jump is beyond ``JUMP_SIGMAS``
        of both estimates' variances; 0 = never (a jump then holds the arm until estimates
        return near the old reference or until re-enable).  Use 0 with an estimator that
        cannot mark garbage invalid: such frames can agree with each other.
    delay_compensation: predict the pose forward from the image stamp with the commands sent
        since (see the module docstring).
    command_timeout: the robot's command watchdog (s): a command moves the arm until the next
        one or for this long, whichever ends first (mh5_sim's ``command_timeout``, MoveIt
        Servo's ``incoming_command_timeout``: set it to the robot's).  The delay predictor's
        and the trust gate's commanded motion ends there: where the commands paused (an
        estimate came late) the robot halted, and the estimates after the pause are not
        taken for a jump of motion it never made (before, such a jump between two sure
        estimates held the arm for good).  0: the robot holds a command until the next (0 or
        0.1 / estimate_rate .. MAX_INPUT_TIMEOUT).

    Default speed limits: after a node dies the command in flight still arrives and acts for
    the simulator's command_timeout (50 ms); at 0.17 m/s in any direction (the norm limit)
    that is 9 mm of travel, 14 mm with a frame of delivery delay, as with the earlier 0.1 m/s
    per axis (0.17 m/s diagonally, but 0.1 m/s along an axis; the simulator's 0.25 m/s clamps
    on every axis: 22 and 36 mm).  Rz runs at the simulator's 1.5 rad/s: a turn about the
    optical axis does not move the camera.  docs/safety.md has the measurements and the cost
    in convergence speed.

    Default gains, chosen by measurement (`cnn_ibvs demo`, README): at 30 Hz the per-frame gain
    is K = gain / 30 = 0.33; without delay e[k+1] = (1 - K) e[k], and the predictor keeps it so
    with a frame or two of latency.
    """

    gains: tuple = (10.0, 10.0, 10.0, 10.0)
    max_speed: tuple = (0.17, 0.17, 0.17, 1.5)
    max_linear_speed: float = 0.17
    tolerances: tuple = (0.0005, 0.0005, 0.0005, math.radians(0.2))
    converge_cycles: int = 5
    converge_on_mean: bool = True
    hysteresis: float = 2.0
    input_timeout: float = 0.3
    estimate_rate: float = 30.0
    jump_tolerance: tuple = (0.005, 0.005, 0.005, math.radians(3.0))
    trusted_min: tuple = (-0.06, -0.06, 0.20, -math.pi)
    trusted_max: tuple = (0.06, 0.06, 0.45, math.pi)
    reference_frame: str = 'part'
    command_frame: str = CAMERA_FRAME
    delay_compensation: bool = True
    reanchor_after: int = 3
    command_timeout: float = 0.05

    def __post_init__(self):
        """Normalise the vectors to float tuples; ValueError naming the field on a bad value."""
        for name in ('gains', 'max_speed', 'tolerances', 'jump_tolerance', 'trusted_min',
                     'trusted_max'):
            object.__setattr__(self, name, _vector4(name, getattr(self, name)))
        _positive('estimate_rate', self.estimate_rate, 1000.0, ' Hz')
        top_gain = MAX_FRAME_GAIN * self.estimate_rate
        if any(not 0.0 <= g <= top_gain for g in self.gains):
            raise ValueError(
                f'gains must be >= 0 and <= {MAX_FRAME_GAIN:g} * estimate_rate = {top_gain:g} '
                f'1/s (stability with a frame of delay), got {list(self.gains)}')
        limits = (MAX_LINEAR_SPEED,) * 3 + (MAX_ANGULAR_SPEED,)
        if any(not 0.0 < s <= top for s, top in zip(self.max_speed, limits)):
            raise ValueError(f'max_speed must be > 0 and <= {list(limits)} (m/s, rad/s: the '
                             f'simulator\'s clamps), got {list(self.max_speed)}')
        _positive('max_linear_speed', self.max_linear_speed, MAX_LINEAR_NORM, ' m/s')
        if any(t <= 0.0 for t in self.tolerances):
            raise ValueError(f'tolerances must be > 0 (m, rad), got {list(self.tolerances)}')
        cycles = self.converge_cycles
        if isinstance(cycles, bool) or int(cycles) != cycles or cycles < 1:
            raise ValueError(f'converge_cycles must be an integer >= 1, got {cycles!r}')
        object.__setattr__(self, 'converge_cycles', int(self.converge_cycles))
        if not (math.isfinite(self.hysteresis) and self.hysteresis >= 1.0):
            raise ValueError(f'hysteresis must be >= 1, got {self.hysteresis!r}')
        _positive('input_timeout', self.input_timeout, MAX_INPUT_TIMEOUT, ' s')
        if self.input_timeout < 2.0 / self.estimate_rate:
            raise ValueError(f'input_timeout must be >= 2 / estimate_rate = '
                             f'{2.0 / self.estimate_rate:g} s, got {self.input_timeout!r}')
        if any(not 0.0 < t <= top for t, top in zip(self.jump_tolerance, MAX_JUMP_TOLERANCE)):
            raise ValueError(f'jump_tolerance must be > 0 and <= {list(MAX_JUMP_TOLERANCE)} '
                             f'(m, rad), got {list(self.jump_tolerance)}')
        if any(lo >= hi for lo, hi in zip(self.trusted_min, self.trusted_max)):
            raise ValueError(f'trusted_min must be below trusted_max on every axis, got '
                             f'{list(self.trusted_min)} and {list(self.trusted_max)}')
        again = self.reanchor_after
        if isinstance(again, bool) or int(again) != again or not (again == 0 or 2 <= again <= MAX_REANCHOR):
            raise ValueError(f'reanchor_after must be 0 (off) or an integer 2..{MAX_REANCHOR}, '
                             f'got {again!r}')
        object.__setattr__(self, 'reanchor_after', int(again))
        watchdog = self.command_timeout
        if isinstance(watchdog, bool) or not isinstance(watchdog, (int, float)) or not (
                watchdog == 0.0 or 0.1 / self.estimate_rate <= watchdog <= MAX_INPUT_TIMEOUT):
            raise ValueError(f'command_timeout must be 0 (the robot holds a command until the '
                             f'next) or 0.1 / estimate_rate = {0.1 / self.estimate_rate:g} .. '
                             f'{MAX_INPUT_TIMEOUT:g} s, got {watchdog!r}')
        object.__setattr__(self, 'command_timeout', float(watchdog))
        if self.command_frame not in COMMAND_FRAMES:
            raise ValueError(f"command_frame must be one of {', '.join(COMMAND_FRAMES)}, "
                             f'got {self.command_frame!r}')
        if self.command_frame == BASE_FRAME and self.reference_frame != BASE_FRAME:
            raise ValueError(f"command_frame '{BASE_FRAME}' needs reference_frame "
                             f"'{BASE_FRAME}' (got {self.reference_frame!r}): a velocity in "
                             f"another reference frame's axes must go out in '{CAMERA_FRAME}'")


def proportional_velocity(error, gains, max_speed, max_linear_speed=math.inf):
    """v = -gains * error, each axis clamped to +-max_speed (paper eq. 9-12 with saturation),
    then the linear part (vx, vy, vz) scaled down as a whole, its direction kept, to a norm of
    at most ``max_linear_speed``."""
    limit = np.asarray(max_speed, dtype=float)
    velocity = np.clip(-np.asarray(gains, dtype=float) * np.asarray(error, dtype=float),
                       -limit, limit)
    norm = float(np.linalg.norm(velocity[:3]))
    if norm > max_linear_speed:
        velocity[:3] *= max_linear_speed / norm
    return velocity


def in_command_frame(velocity, heading, command_frame):
    """A reference-frame velocity as sent in ``command_frame`` (``heading``: the camera's Rz)."""
    if command_frame == BASE_FRAME:
        return np.asarray(velocity, dtype=float).copy()
    return reference_to_optical(velocity, heading)


def mean_error(errors):
    """Mean of errors (K, 4): x, y, z averaged, Rz as the circular mean (wrapped)."""
    errors = np.asarray(errors, dtype=float)
    mean = errors.mean(axis=0)
    mean[3] = math.atan2(np.sin(errors[:, 3]).mean(), np.cos(errors[:, 3]).mean())
    return mean


@functools.lru_cache(maxsize=None)
def _chi_square_quantile(dof, tail):
    """Upper ``tail`` quantile of the chi-square distribution (Wilson-Hilferty approximation)."""
    z = NormalDist().inv_cdf(1.0 - tail)
    return dof * (1.0 - 2.0 / (9.0 * dof) + z * math.sqrt(2.0 / (9.0 * dof))) ** 3


def scatter_is_noise(errors, mean, variances, tail=STILL_TAIL):
    """Whether errors (K, 4) scatter about their ``mean`` as their variances (K, 4) allow: on
    every axis sum((e_i - mean)^2 / var_i) (Rz wrapped) is below the chi-square quantile with
    K - 1 degrees of freedom for ``tail``."""
    dof = len(errors) - 1
    if dof < 1:
        return True
    deviation = np.asarray(errors, float) - mean
    deviation[:, 3] = [wrap_angle(d) for d in deviation[:, 3]]
    score = np.sum(deviation ** 2 / np.asarray(variances, float), axis=0)
    return bool(np.all(score < _chi_square_quantile(dof, tail)))


def format_error(error):
    """Human-readable 4-DOF error: x, y, z in mm and rz in degrees."""
    x, y, z, rz = (float(v) for v in error)
    return (f'x {x * 1e3:+.2f} mm, y {y * 1e3:+.2f} mm, z {z * 1e3:+.2f} mm, '
            f'rz {math.degrees(rz):+.2f} deg')


def format_pose(pose):
    """Human-readable 4-DOF pose: x, y, z in m and rz in degrees."""
    x, y, z, rz = (float(v) for v in pose)
    return f'x {x:.4f} m, y {y:.4f} m, z {z:.4f} m, rz {math.degrees(rz):.2f} deg'


def _known_variances(variances):
    """(4,) variances with every unknown one infinite: None, or a variance that is not finite
    and positive (ROS's zero covariance)."""
    if variances is None:
        return np.full(4, np.inf)
    variances = np.asarray(variances, float)
    return np.where(np.isfinite(variances) & (variances > 0.0), variances, np.inf)


def _joint_sigma(*variances):
    """sqrt of the summed per-axis variances of estimates; infinite where one is unknown."""
    return np.sqrt(np.sum([_known_variances(v) for v in variances], axis=0))


@dataclasses.dataclass(frozen=True)
class Sample:
    """One current estimate as the controller receives it.

    pose: (4,) in ``frame``; valid: the estimator's verdict (False = never act on it);
    image_time: its image's stamp on the node's clock (s), or None; reason: why invalid;
    variances: (4,) the estimator's variances of x, y, z, rz, or None (unknown).
    """

    pose: np.ndarray
    valid: bool = True
    frame: str = ''
    image_time: object = None
    reason: str = ''
    variances: object = None


@dataclasses.dataclass(frozen=True)
class ServoOutput:
    """Result of one :meth:`ServoController.update`.

    velocity: (4,) vx, vy, vz (m/s), wz (rad/s) in the reference frame's axes; zero unless
        ``state.moving``.
    command: (4,) to send now in ``config.command_frame``, or None (send nothing).
    error: (4,) e = r_c - r* (m, rad) of the latest estimate; None without goal or estimate.
    delay: age (s) of the latest estimate's image when it arrived, None if unknown.
    """

    velocity: np.ndarray
    command: object
    error: object
    state: ServoState
    reason: str
    converged: bool
    delay: object = None


class ServoController:
    """The P law with enable switch, trust gate, watchdog, fault latch and convergence detection.

    Call :meth:`update` with ``sample`` on every new estimate and without it from a watchdog
    timer; :meth:`fault` reports a source restart detected outside (e.g. by the node).
    """

    def __init__(self, config=None, enabled=False):
        self.config = config if config is not None else ServoConfig()
        self._enabled = bool(enabled)
        self._goal = None
        self._goal_frame = ''
        self._sample = None
        self._arrival = None            # (now, ros_now) of the latest sample
        self._last_ros_now = None
        self._clock_moved = None        # wall time the node's clock last advanced
        self._last_stamp = None         # image stamp of the latest sample
        self._untrusted = ''            # why the latest sample is refused ('' = trusted)
        self._trusted = None            # (pose, time, variances) of the last trusted sample
        self._candidates = []           # recent estimates while none is trusted yet
        self._jumped = []               # consecutive estimates refused as jumps, arm still
        self._commands = []             # (ros time, velocity) sent, oldest first
        self._fault = ''
        self._armed = False             # motion commanded since the last enable
        self._stopped = True            # the last command sent was zero (or none yet)
        self._in_tolerance = 0
        self._recent = []               # (error, variances) of the latest estimates since
                                        # convergence was reset, at most converge_cycles
        self._converged = False
        self._delay = None

    @property
    def enabled(self):
        """Whether servoing is switched on."""
        return self._enabled

    @property
    def goal(self):
        """The goal pose r* as a (4,) array, or None."""
        return None if self._goal is None else self._goal.copy()

    @property
    def trusted_pose(self):
        """The last estimate the trust gate accepted (since enable) as a (4,) array, or None."""
        return None if self._trusted is None else self._trusted[0].copy()

    @property
    def fault_reason(self):
        """Why the controller is latched in ``fault`` ('' when it is not)."""
        return self._fault

    def set_enabled(self, enabled):
        """Switch servoing on or off; clears a fault; the trust gate and convergence restart."""
        self._enabled = bool(enabled)
        self._fault = ''
        self._armed = False
        self._trusted = None
        self._candidates = []
        self._jumped = []
        self._untrusted = CONFIRMING if self._enabled else ''
        self._reset_convergence()

    def set_goal(self, goal, frame=''):
        """Set the goal r* (x, y, z, rz) in ``frame``, or clear it with None.

        A new goal resets convergence; clearing it after motion was commanded is a fault.
        """
        goal = None if goal is None else np.array(_vector4('goal pose', goal))
        if goal is None and self._goal is not None:
            self._latch('the goal disappeared (cleared, or its estimator restarted)')
        if goal is None or self._goal is None or not np.array_equal(goal, self._goal):
            self._reset_convergence()
        self._goal = goal
        self._goal_frame = frame

    def fault(self, reason):
        """Latch a fault (e.g. the estimator restarted) if motion was commanded since enable."""
        self._latch(reason)

    def update(self, now, sample=None, ros_now=None):
        """Advance to ``now`` (s, monotonic wall) / ``ros_now`` (s, node clock; default now).

        ``sample`` is a new :class:`Sample`; returns a ServoOutput.
        """
        now = float(now)
        ros_now = now if ros_now is None else float(ros_now)
        if self._last_ros_now is not None and ros_now < self._last_ros_now - 1e-9:
            self._latch(f'the clock jumped back {self._last_ros_now - ros_now:.3f} s '
                        f'(simulator restarted?)')
            self._trusted = None
            self._commands.clear()
        if self._last_ros_now is None or ros_now > self._last_ros_now:
            self._clock_moved = now
        self._last_ros_now = ros_now
        if sample is not None:
            self._take(sample, now, ros_now)
        error = None
        if self._sample is not None and self._goal is not None and \
                self._sample.frame == self._goal_frame and np.all(np.isfinite(self._sample.pose)):
            error = pose_error(self._sample.pose, self._goal)
        state, reason = self._blocking_state(now, ros_now)
        if state is not None:
            self._reset_convergence()
            return self._stop(error, state, reason, ros_now)
        cfg = self.config
        if sample is not None:
            self._track_convergence(error, sample.variances)
        predicted, note = self._predicted_pose(ros_now)
        velocity = proportional_velocity(pose_error(predicted, self._goal), cfg.gains,
                                         cfg.max_speed, cfg.max_linear_speed)
        if self._converged:
            state = ServoState.CONVERGED
            reason = f'holding within tolerance, e: {format_error(error)}{note}'
        else:
            state = ServoState.SERVOING
            reason = (f'e: {format_error(error)}; within tolerance for '
                      f'{self._in_tolerance}/{cfg.converge_cycles} estimates{note}')
        command = None
        if sample is not None:       # one command per estimate
            command = in_command_frame(velocity, predicted[3], cfg.command_frame)
            self._record(ros_now, velocity)
            self._armed = True
        return ServoOutput(velocity, command, error, state, reason, self._converged, self._delay)

    # --- internals --------------------------------------------------------------------------
    def _latch(self, reason):
        if self._enabled and self._armed and not self._fault:
            self._fault = reason

    def _stop(self, error, state, reason, ros_now):
        command = None
        if not self._stopped:
            command = np.zeros(4)
            self._record(ros_now, np.zeros(4))
        return ServoOutput(np.zeros(4), command, error, state, reason, False, self._delay)

    def _record(self, ros_now, velocity):
        self._stopped = not np.any(velocity)
        self._commands.append((ros_now, np.array(velocity, dtype=float)))
        horizon = ros_now - 2.0 * MAX_INPUT_TIMEOUT
        while len(self._commands) > 1 and self._commands[1][0] < horizon:
            self._commands.pop(0)

    def _image_time(self, sample, ros_now):
        """The sample's image time on the node clock, or its arrival when the stamp is unusable."""
        stamp = sample.image_time
        if stamp is None or not 0.0 <= ros_now - stamp <= self.config.input_timeout:
            self._delay = None
            return ros_now
        self._delay = ros_now - stamp
        return float(stamp)

    def _take(self, sample, now, ros_now):
        """Store a new sample and pass it through the trust gate."""
        pose = np.array(_vector4('current pose', sample.pose)) if sample.valid else \
            np.asarray(sample.pose, dtype=float)
        image_time = self._image_time(sample, ros_now)
        previous, out_of_order = self._last_stamp, ''
        if previous is not None and sample.image_time is not None:
            regression = previous - sample.image_time
            if regression > self.config.input_timeout:
                self._latch(f'image stamps went back {regression:.3f} s '
                            f'(camera or simulator restarted?)')
                self._trusted = None
                previous = None
            elif regression > 1e-9:
                out_of_order = (f'image {1e3 * regression:.0f} ms older than the previous one '
                                f'(two sources on the image topic?)')
        if sample.image_time is not None:
            self._last_stamp = sample.image_time if previous is None else \
                max(previous, sample.image_time)
        self._sample = dataclasses.replace(sample, pose=pose, image_time=image_time)
        self._arrival = (now, ros_now)
        self._untrusted = (out_of_order or self._distrust(self._sample)) if self._enabled else ''
        if not self._untrusted:
            self._trusted = (pose, image_time, sample.variances)
            self._jumped = []

    def _distrust(self, sample):
        """Why ``sample`` may not be acted on, or ''."""
        cfg = self.config
        if not sample.valid or not np.all(np.isfinite(sample.pose)):
            return 'estimate marked invalid' + (f': {sample.reason}' if sample.reason else '')
        if cfg.reference_frame and sample.frame != cfg.reference_frame:
            return f"estimate in frame '{sample.frame}', expected '{cfg.reference_frame}'"
        if self._goal is not None and sample.frame != self._goal_frame:
            return f"estimate in frame '{sample.frame}', the goal in '{self._goal_frame}'"
        low, high = np.array(cfg.trusted_min), np.array(cfg.trusted_max)
        pose = sample.pose.copy()
        if low[3] <= -math.pi and high[3] >= math.pi:
            low[3], high[3] = -math.inf, math.inf
        outside = (pose < low) | (pose > high)
        if np.any(outside):
            axis = int(np.argmax(outside))
            return (f'pose outside the trusted range on {"xyz"[axis] if axis < 3 else "rz"}: '
                    f'{format_pose(pose)}')
        if self._trusted is None:
            return self._confirm(pose)
        ref_pose, ref_time, ref_variances = self._trusted
        moved, peak = self._motion(ref_time, sample.image_time)
        deviation = np.abs(pose_error(pose, ref_pose + moved))
        allowed = np.array(cfg.jump_tolerance) + peak / cfg.estimate_rate
        if np.any(deviation > allowed):
            sigma = _joint_sigma(ref_variances, sample.variances)
            contradiction = bool(np.any(deviation - allowed > JUMP_SIGMAS * sigma))
            if contradiction:
                self._jumped = []
            elif self._reanchor(pose):
                return ''
            why = (f'estimate jumped {format_error(deviation)} from the last trusted one '
                   f'beyond the commanded motion (allowed {format_error(allowed)})')
            if contradiction:
                return (f'{why}, more than both estimates\' variances explain (sigma '
                        f'{format_error(sigma)}): one of them is wrong; waiting for estimates '
                        f'near the trusted one, or re-enable')
            return (f'{why}; waiting for estimates near it' + (
                f', or {self.config.reanchor_after} agreeing ones of the still arm'
                if self.config.reanchor_after else ', or re-enable'))
        return ''

    def _reanchor(self, pose):
        """After refused jumps: True once ``reanchor_after`` consecutive estimates, taken while
        no motion was commanded, agree within jump_tolerance (a new reference, as after enable).

        A noisy estimator's jump stops the arm for a few frames instead of for good; a single
        outlier or estimates that keep changing never become the reference.
        """
        if not self.config.reanchor_after:
            return False
        tolerance = np.array(self.config.jump_tolerance)
        if not self._stopped or (self._jumped and not np.all(
                np.abs(pose_error(pose, self._jumped[-1])) <= tolerance)):
            self._jumped = []
        self._jumped.append(pose)
        if len(self._jumped) >= self.config.reanchor_after:
            self._jumped = []
            return True
        return False

    def _confirm(self, pose):
        """With no trusted estimate yet (after enable): '' once two estimates agree, else why.

        A single frame is not trusted as the first reference: a garbage frame taken for it would
        make every real estimate look like a jump.  Nothing has moved yet, so the estimates must
        agree within jump_tolerance; the last few are kept, so interleaved garbage is skipped.
        """
        tolerance = np.array(self.config.jump_tolerance)
        if any(np.all(np.abs(pose_error(pose, other)) <= tolerance) for other in self._candidates):
            self._candidates.clear()
            return ''
        self._candidates = (self._candidates + [pose])[-CONFIRM_CANDIDATES:]
        return CONFIRMING

    def _motion(self, t0, t1):
        """(integral of the commanded velocity over [t0, t1], peak |v| in force), per axis;
        each command in force until the next or until the robot's watchdog halts it."""
        moved, peak = np.zeros(4), np.zeros(4)
        if t1 <= t0 or not self._commands:
            return moved, peak
        times = [t for t, _ in self._commands]
        start = max(bisect.bisect_right(times, t0) - 1, 0)
        watchdog = self.config.command_timeout or math.inf
        for i in range(start, len(self._commands)):
            t, v = self._commands[i]
            end = min(self._commands[i + 1][0] if i + 1 < len(self._commands) else t1,
                      t + watchdog)
            lo, hi = max(t, t0), min(end, t1)
            if hi > lo:
                moved += v * (hi - lo)
                peak = np.maximum(peak, np.abs(v))
        return moved, peak

    def _predicted_pose(self, ros_now):
        """The current pose moved on by the commands since its image, and a note for the reason."""
        pose = self._sample.pose
        if not self.config.delay_compensation:
            return pose, ''
        moved, _ = self._motion(self._sample.image_time, ros_now)
        predicted = pose + moved
        predicted[3] = wrap_angle(predicted[3])
        if self._delay is None:
            return predicted, '; image stamp not on this clock: delay not compensated'
        return predicted, ''

    def _blocking_state(self, now, ros_now):
        """(state, reason) when no velocity may be commanded, else (None, None)."""
        cfg = self.config
        if not self._enabled:
            return ServoState.DISABLED, 'servoing is switched off'
        if self._fault:
            return ServoState.FAULT, f'{self._fault}; call ~/enable to resume'
        if self._sample is None:
            return ServoState.IDLE, 'enabled, waiting for the first current pose estimate'
        age, stalled = ros_now - self._arrival[1], now - self._clock_moved
        if stalled > cfg.input_timeout:      # the clock stopped (/clock gone): wall time counts
            age = max(age, now - self._arrival[0])
        if age > cfg.input_timeout:
            clock = f', the clock stopped {stalled:.2f} s ago' if stalled > cfg.input_timeout \
                else ''
            reason = (f'no current pose estimate for {age:.2f} s{clock} '
                      f'(input_timeout {cfg.input_timeout:.2f} s)')
            if self._armed:
                self._latch('input lost: ' + reason)
                return ServoState.FAULT, f'{self._fault}; call ~/enable to resume'
            return ServoState.STALE_INPUT, reason
        if self._goal is None:
            return ServoState.NO_GOAL, 'no goal pose: capture or publish a goal first'
        if self._untrusted == CONFIRMING:
            return ServoState.IDLE, CONFIRMING
        if self._untrusted:
            return ServoState.UNTRUSTED, self._untrusted
        return None, None

    def _track_convergence(self, error, variances):
        cfg = self.config
        tolerance = np.asarray(cfg.tolerances)
        self._recent = (self._recent + [(np.asarray(error, float),
                                         _known_variances(variances))])[-cfg.converge_cycles:]
        errors = np.array([e for e, _ in self._recent])
        recent_variances = np.array([v for _, v in self._recent])
        on_mean = cfg.converge_on_mean and np.all(np.sqrt(
            recent_variances.mean(axis=0) / cfg.converge_cycles) < tolerance)
        mean = mean_error(errors) if on_mean else None
        magnitude = np.abs(mean if on_mean else error)
        if self._converged:
            if np.any(magnitude > cfg.hysteresis * tolerance):
                self._reset_convergence()
            return
        inside = np.all(magnitude < tolerance)
        if on_mean:     # the mean of the last k (up to converge_cycles) errors, the arm still
            inside = inside and scatter_is_noise(errors, mean, recent_variances)
            self._in_tolerance = len(self._recent) if inside else 0
        else:
            self._in_tolerance = self._in_tolerance + 1 if inside else 0
        self._converged = self._in_tolerance >= cfg.converge_cycles

    def _reset_convergence(self):
        self._in_tolerance = 0
        self._recent = []
        self._converged = False
