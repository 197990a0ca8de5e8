"""Decoupled proportional servo law (paper sec. 3.3, eq. 8-12) with the safety logic around it.

ROS-free core of the ``servo_controller`` node.  For the 4-DOF error e = r_c - r* (x, y, z in m,
Rz in rad, Rz wrapped to (-pi, pi]) the commanded camera velocity in ``base_link`` is

    v_i = clip(-gain_i * e_i, -max_speed_i, +max_speed_i),   i in (x, y, z, rz)

with gains in 1/s, so v is in m/s and rad/s.  Each axis is clamped on its own, which keeps the
four loops decoupled as in the paper (while saturated the path is not a straight line).

:class:`ServoController` adds a state machine around the law; time is passed in explicitly:

* ``disabled``    -- not enabled; zero velocity.
* ``idle``        -- enabled, no current estimate has arrived yet; zero velocity.
* ``stale_input`` -- the last current estimate is older than ``input_timeout``; zero velocity.
* ``no_goal``     -- no goal pose; zero velocity.
* ``servoing``    -- commanding the P velocity.
* ``converged``   -- every |e_i| stayed below ``tolerances[i]`` for ``converge_cycles`` consecutive
  estimates.  The P velocity is still commanded (it is tiny there and holds the pose against
  drift); the state is left only when some |e_i| exceeds ``hysteresis * tolerances[i]``.
"""
import dataclasses
import enum
import math

import numpy as np

from cnn_ibvs_ros.pose import pose_error


class ServoState(str, enum.Enum):
    """States of :class:`ServoController`; the value is the name shown in diagnostics."""

    DISABLED = 'disabled'
    IDLE = 'idle'
    STALE_INPUT = 'stale_input'
    NO_GOAL = 'no_goal'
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


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """Tuning of the servo law; every vector is ordered (x, y, z, rz).

    gains: P gains lambda_i in 1/s (>= 0; 0 leaves that DOF alone).
    max_speed: per-axis speed limits, m/s for x, y, z and rad/s for rz (> 0).
    tolerances: convergence tolerances on |e_i|, m and rad (> 0).
    converge_cycles: consecutive in-tolerance estimates needed to declare convergence (>= 1).
    hysteresis: converged is kept while every |e_i| <= hysteresis * tolerances[i] (>= 1).
    input_timeout: a current estimate older than this (s, by arrival time) is stale (> 0).

    Default gains, chosen by measurement (`cnn_ibvs demo`, README): with estimates at 30 Hz the
    per-frame gain is K = gain / 30.  When image-to-command latency stays under a frame the loop
    is e[k+1] = (1 - K) e[k]; a full frame of delay makes it e[k+1] = e[k] - K e[k-1] (stable for
    K < 1, no overshoot for K <= 0.25).  10 1/s (K = 0.33) converged with no visible overshoot in
    the closed loop on an idle 2-core machine and a mild one under load; lower it on a slower
    loop (keep gain <= 0.25 * estimate rate for no overshoot with a frame of delay).
    """

    gains: tuple = (10.0, 10.0, 10.0, 10.0)
    max_speed: tuple = (0.25, 0.25, 0.25, 1.5)
    tolerances: tuple = (0.0005, 0.0005, 0.0005, math.radians(0.2))
    converge_cycles: int = 5
    hysteresis: float = 2.0
    input_timeout: float = 0.3

    def __post_init__(self):
        """Normalise the vectors to float tuples; ValueError naming the field on a bad value."""
        for name in ('gains', 'max_speed', 'tolerances'):
            object.__setattr__(self, name, _vector4(name, getattr(self, name)))
        if any(g < 0.0 for g in self.gains):
            raise ValueError(f'gains must be >= 0 (1/s), got {list(self.gains)}')
        if any(s <= 0.0 for s in self.max_speed):
            raise ValueError(f'max_speed must be > 0 (m/s, rad/s), got {list(self.max_speed)}')
        if any(t <= 0.0 for t in self.tolerances):
            raise ValueError(f'tolerances must be > 0 (m, rad), got {list(self.tolerances)}')
        cycles = self.converge_cycles
        if isinstance(cycles, bool) or int(cycles) != cycles or cycles < 1:
            raise ValueError(f'converge_cycles must be an integer >= 1, got {cycles!r}')
        object.__setattr__(self, 'converge_cycles', int(self.converge_cycles))
        if not (math.isfinite(self.hysteresis) and self.hysteresis >= 1.0):
            raise ValueError(f'hysteresis must be >= 1, got {self.hysteresis!r}')
        if not (math.isfinite(self.input_timeout) and self.input_timeout > 0.0):
            raise ValueError(f'input_timeout must be > 0 s, got {self.input_timeout!r}')


def proportional_velocity(error, gains, max_speed):
    """v = -gains * error, each axis clamped to +-max_speed (paper eq. 9-12 with saturation)."""
    limit = np.asarray(max_speed, dtype=float)
    return np.clip(-np.asarray(gains, dtype=float) * np.asarray(error, dtype=float), -limit, limit)


def format_error(error):
    """Human-readable 4-DOF error: x, y, z in mm and rz in degrees."""
    x, y, z, rz = (float(v) for v in error)
    return (f'x {x * 1e3:+.2f} mm, y {y * 1e3:+.2f} mm, z {z * 1e3:+.2f} mm, '
            f'rz {math.degrees(rz):+.2f} deg')


def format_pose(pose):
    """Human-readable 4-DOF pose: x, y, z in m and rz in degrees."""
    x, y, z, rz = (float(v) for v in pose)
    return f'x {x:.4f} m, y {y:.4f} m, z {z:.4f} m, rz {math.degrees(rz):.2f} deg'


@dataclasses.dataclass(frozen=True)
class ServoOutput:
    """Result of one :meth:`ServoController.update`.

    velocity: (4,) command vx, vy, vz (m/s), wz (rad/s) in base_link; zero unless ``state.moving``.
    error: (4,) e = r_c - r* (m, rad) of the latest estimate; None without goal or estimate.
    """

    velocity: np.ndarray
    error: object
    state: ServoState
    reason: str
    converged: bool


class ServoController:
    """Decoupled P servo law with enable switch, stale-input watchdog and convergence detection.

    Call :meth:`update` with ``current`` on every new pose estimate and without it from a
    watchdog timer; ``now`` is the caller's clock in seconds (sim time works).
    """

    def __init__(self, config=None, enabled=False):
        self.config = config if config is not None else ServoConfig()
        self._enabled = bool(enabled)
        self._goal = None
        self._current = None
        self._current_time = None
        self._in_tolerance = 0
        self._converged = False

    @property
    def enabled(self):
        """Whether servoing is switched on."""
        return self._enabled

    @property
    def goal(self):
        """The goal pose r* as a (4,) array, or None."""
        return None if self._goal is None else self._goal.copy()

    def set_enabled(self, enabled):
        """Switch servoing on or off; either way convergence is detected afresh."""
        self._enabled = bool(enabled)
        self._reset_convergence()

    def set_goal(self, goal):
        """Set the goal r* (x, y, z, rz), or clear it with None; a new goal resets convergence."""
        goal = None if goal is None else np.array(_vector4('goal pose', goal))
        if goal is None or self._goal is None or not np.array_equal(goal, self._goal):
            self._reset_convergence()
        self._goal = goal

    def update(self, now, current=None):
        """Advance to ``now`` (s), taking a new estimate r_c if given; return a ServoOutput."""
        if current is not None:
            self._current = np.array(_vector4('current pose', current))
            self._current_time = float(now)
        error = None
        if self._current is not None and self._goal is not None:
            error = pose_error(self._current, self._goal)
        state, reason = self._blocking_state(float(now))
        if state is not None:
            self._reset_convergence()
            return ServoOutput(np.zeros(4), error, state, reason, False)
        if current is not None:
            self._track_convergence(error)
        cfg = self.config
        if self._converged:
            state = ServoState.CONVERGED
            reason = f'holding within tolerance, e: {format_error(error)}'
        else:
            state = ServoState.SERVOING
            reason = (f'e: {format_error(error)}; within tolerance for '
                      f'{self._in_tolerance}/{cfg.converge_cycles} estimates')
        velocity = proportional_velocity(error, cfg.gains, cfg.max_speed)
        return ServoOutput(velocity, error, state, reason, self._converged)

    def _blocking_state(self, now):
        """(state, reason) when no velocity may be commanded, else (None, None)."""
        if not self._enabled:
            return ServoState.DISABLED, 'servoing is switched off'
        if self._current is None:
            return ServoState.IDLE, 'enabled, waiting for the first current pose estimate'
        age = now - self._current_time
        if age < 0.0:
            return ServoState.STALE_INPUT, ('clock jumped back since the last current pose '
                                            'estimate (simulation reset?); waiting for a new one')
        if age > self.config.input_timeout:
            return ServoState.STALE_INPUT, (f'no current pose estimate for {age:.2f} s '
                                            f'(input_timeout {self.config.input_timeout:.2f} s)')
        if self._goal is None:
            return ServoState.NO_GOAL, 'no goal pose: capture or publish a goal first'
        return None, None

    def _track_convergence(self, error):
        cfg = self.config
        magnitude = np.abs(error)
        tolerance = np.asarray(cfg.tolerances)
        if self._converged:
            if np.any(magnitude > cfg.hysteresis * tolerance):
                self._reset_convergence()
            return
        self._in_tolerance = self._in_tolerance + 1 if np.all(magnitude < tolerance) else 0
        self._converged = self._in_tolerance >= cfg.converge_cycles

    def _reset_convergence(self):
        self._in_tolerance = 0
        self._converged = False
