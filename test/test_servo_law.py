"""Unit tests of the ROS-free servo law (cnn_ibvs_ros.servo_law)."""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.servo_law import (ServoConfig, ServoController, ServoState, format_error,
                                    proportional_velocity)

GOAL = (0.40, 0.00, 0.35, 0.0)


def make(**overrides):
    """An enabled controller with a goal; gains 2 (1/s) unless overridden."""
    fields = dict(gains=(2.0, 2.0, 2.0, 2.0), max_speed=(1.0, 1.0, 1.0, 1.0),
                  tolerances=(0.001, 0.001, 0.001, 0.01), converge_cycles=3, input_timeout=0.5)
    fields.update(overrides)
    ctrl = ServoController(ServoConfig(**fields), enabled=True)
    ctrl.set_goal(GOAL)
    return ctrl


def offset(dx=0.0, dy=0.0, dz=0.0, drz=0.0):
    return np.add(GOAL, (dx, dy, dz, drz))


def test_velocity_is_minus_gain_times_error_per_dof():
    ctrl = make(gains=(1.0, 2.0, 3.0, 4.0))
    out = ctrl.update(0.0, current=offset(0.01, -0.02, 0.03, 0.1))
    assert out.state is ServoState.SERVOING
    np.testing.assert_allclose(out.error, [0.01, -0.02, 0.03, 0.1], atol=1e-12)
    np.testing.assert_allclose(out.velocity, [-0.01, 0.04, -0.09, -0.4], atol=1e-12)


def test_each_axis_is_clamped_to_its_own_limit():
    v = proportional_velocity([1.0, -1.0, 0.001, -2.0], gains=[10.0] * 4,
                              max_speed=[0.1, 0.2, 0.1, 0.6])
    np.testing.assert_allclose(v, [-0.1, 0.2, -0.01, 0.6])


def test_rz_error_wraps_across_pi():
    ctrl = make()
    ctrl.set_goal((0.4, 0.0, 0.35, math.radians(179.0)))
    out = ctrl.update(0.0, current=(0.4, 0.0, 0.35, math.radians(-179.0)))
    assert out.error[3] == pytest.approx(math.radians(2.0))
    assert out.velocity[3] == pytest.approx(-2.0 * math.radians(2.0))


def test_no_goal_gives_zero_velocity_and_reason():
    ctrl = ServoController(ServoConfig(), enabled=True)
    out = ctrl.update(0.0, current=GOAL)
    assert out.state is ServoState.NO_GOAL and out.error is None
    assert not out.velocity.any() and 'goal' in out.reason
    ctrl.set_goal(offset(0.01))
    assert ctrl.update(0.1, current=GOAL).state is ServoState.SERVOING
    ctrl.set_goal(None)
    assert ctrl.update(0.2, current=GOAL).state is ServoState.NO_GOAL


def test_idle_until_the_first_estimate():
    ctrl = make()
    out = ctrl.update(10.0)
    assert out.state is ServoState.IDLE and not out.velocity.any()


def test_watchdog_zeroes_velocity_on_stale_input_and_recovers():
    ctrl = make(input_timeout=0.5)
    assert ctrl.update(1.0, current=offset(0.01)).velocity[0] < 0
    assert ctrl.update(1.5).state is ServoState.SERVOING  # exactly at the timeout: still fresh
    out = ctrl.update(1.6)
    assert out.state is ServoState.STALE_INPUT and not out.velocity.any()
    assert '0.60 s' in out.reason and 'input_timeout 0.50 s' in out.reason
    assert ctrl.update(1.7, current=offset(0.01)).state is ServoState.SERVOING


def test_clock_jumping_back_counts_as_stale():
    ctrl = make()
    ctrl.update(5.0, current=offset(0.01))
    out = ctrl.update(1.0)
    assert out.state is ServoState.STALE_INPUT and not out.velocity.any()
    assert 'clock jumped back' in out.reason


def test_disable_and_enable():
    ctrl = make()
    ctrl.update(0.0, current=offset(0.01))
    ctrl.set_enabled(False)
    out = ctrl.update(0.1, current=offset(0.01))
    assert out.state is ServoState.DISABLED and not out.velocity.any()
    np.testing.assert_allclose(out.error, [0.01, 0, 0, 0], atol=1e-12)  # still reported
    ctrl.set_enabled(True)
    assert ctrl.update(0.2, current=offset(0.01)).state is ServoState.SERVOING


def test_disabled_by_default():
    assert ServoController().update(0.0, current=GOAL).state is ServoState.DISABLED


def test_convergence_needs_consecutive_cycles():
    ctrl = make(converge_cycles=3)
    small = offset(0.0005, -0.0005, 0.0002, 0.005)
    states = [ctrl.update(0.1 * k, current=small).state for k in range(2)]
    ctrl.update(0.2, current=offset(0.0015))  # one outlier resets the count
    states += [ctrl.update(0.3 + 0.1 * k, current=small).state for k in range(3)]
    assert states == [ServoState.SERVOING] * 4 + [ServoState.CONVERGED]
    # a watchdog tick (no new estimate) neither counts nor drops convergence
    assert ctrl.update(0.6).converged


def test_converged_keeps_commanding_the_small_p_velocity():
    ctrl = make(converge_cycles=1)
    out = ctrl.update(0.0, current=offset(0.0008))
    assert out.converged and out.velocity[0] == pytest.approx(-2.0 * 0.0008)


def test_hysteresis_keeps_converged_until_twice_the_tolerance():
    ctrl = make(converge_cycles=1, hysteresis=2.0)
    assert ctrl.update(0.0, current=offset(0.0005)).converged
    assert ctrl.update(0.1, current=offset(0.0019)).state is ServoState.CONVERGED
    assert ctrl.update(0.2, current=offset(drz=0.019)).converged
    out = ctrl.update(0.3, current=offset(0.0021))
    assert out.state is ServoState.SERVOING and not out.converged


@pytest.mark.parametrize('leave', [
    lambda c, t: c.set_enabled(False),
    lambda c, t: c.set_goal(offset(0.05)),
    lambda c, t: c.update(t + 1.0),  # stale
])
def test_convergence_is_lost_when_servoing_is_interrupted(leave):
    ctrl = make(converge_cycles=1)
    assert ctrl.update(0.0, current=GOAL).converged
    leave(ctrl, 0.0)
    assert not ctrl.update(2.0).converged


def test_same_goal_again_keeps_convergence():
    ctrl = make(converge_cycles=1)
    ctrl.update(0.0, current=GOAL)
    ctrl.set_goal(GOAL)
    assert ctrl.update(0.1).converged


def test_config_changes_apply_on_the_next_update():
    ctrl = make()
    ctrl.config = ServoConfig(gains=(0.0, 1.0, 1.0, 1.0))
    assert ctrl.update(0.0, current=offset(0.01)).velocity[0] == 0.0


@pytest.mark.parametrize('field, value, message', [
    ('gains', (1.0, -1.0, 1.0, 1.0), 'gains must be >= 0'),
    ('gains', (1.0, 1.0, 1.0), '4 values'),
    ('gains', 'abcd', 'list of 4 numbers'),
    ('max_speed', (0.1, 0.1, 0.0, 0.6), 'max_speed must be > 0'),
    ('tolerances', (0.001, 0.001, math.nan, 0.01), 'finite'),
    ('converge_cycles', 0, 'converge_cycles'),
    ('converge_cycles', 2.5, 'converge_cycles'),
    ('hysteresis', 0.5, 'hysteresis'),
    ('input_timeout', 0.0, 'input_timeout'),
])
def test_bad_config_is_rejected_with_the_field_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(**{field: value})


def test_non_finite_estimate_is_rejected():
    ctrl = make()
    with pytest.raises(ValueError, match='current pose'):
        ctrl.update(0.0, current=(math.nan, 0.0, 0.3, 0.0))


def test_format_error_uses_mm_and_degrees():
    assert format_error([0.001, -0.002, 0.0, math.radians(1.5)]) == \
        'x +1.00 mm, y -2.00 mm, z +0.00 mm, rz +1.50 deg'


def _simulate_loop(delay_frames, frames=40):
    """Default law at 30 Hz on an integrator plant, commands applied ``delay_frames`` late."""
    cfg = ServoConfig(max_speed=(10.0,) * 4)
    ctrl = ServoController(cfg, enabled=True)
    ctrl.set_goal((0.0, 0.0, 0.0, 0.0))
    dt, pose = 1.0 / 30.0, np.array([0.01, -0.01, 0.02, 0.3])
    pending = [np.zeros(4)] * delay_frames
    history = []
    for k in range(frames):
        out = ctrl.update(k * dt, current=pose)
        history.append(out.error)
        pending.append(out.velocity)
        pose = pose + pending.pop(0) * dt
    return np.array(history), out


def test_default_gains_converge_without_overshoot_within_a_frame():
    """Latency under a frame: e[k+1] = (1 - K) e[k], no overshoot, converged fast."""
    history, out = _simulate_loop(delay_frames=0)
    assert np.all(history * np.sign(history[0]) >= -1e-12)  # never crosses the goal
    assert out.converged


@pytest.mark.parametrize('delay', [1, 2])
def test_default_gains_stay_stable_with_frames_of_delay(delay):
    """A frame or two of extra latency (busy machine): overshoot stays small, still converges."""
    history, out = _simulate_loop(delay_frames=delay, frames=60)
    overshoot = np.max(-history * np.sign(history[0]), axis=0) / np.abs(history[0])
    assert np.all(overshoot < (0.1 if delay == 1 else 0.45)), overshoot
    assert out.converged
