"""Unit tests of the ROS-free servo law (cnn_ibvs_ros.control.servo_law)."""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.core.estimate import reference_to_optical
from cnn_ibvs_ros.control.servo_law import (Sample, ServoConfig, ServoController, ServoState,
                                    format_error, in_command_frame, mean_error,
                                    proportional_velocity, scatter_is_noise)

GOAL = (0.40, 0.00, 0.35, 0.0)
FRAME = 'part'
WIDE = dict(trusted_min=(-10.0, -10.0, -10.0, -math.pi), trusted_max=(10.0, 10.0, 10.0, math.pi))


def make(**overrides):
    """An enabled controller with a goal; gains 2 (1/s) unless overridden."""
    fields = dict(gains=(2.0, 2.0, 2.0, 2.0), max_speed=(0.25, 0.25, 0.25, 1.0),
                  tolerances=(0.001, 0.001, 0.001, 0.01), converge_cycles=3, input_timeout=0.5,
                  jump_tolerance=(0.05, 0.05, 0.05, 0.5), **WIDE)
    fields.update(overrides)
    ctrl = ServoController(ServoConfig(**fields), enabled=True)
    ctrl.set_goal(GOAL, FRAME)
    return ctrl


def offset(dx=0.0, dy=0.0, dz=0.0, drz=0.0):
    return np.add(GOAL, (dx, dy, dz, drz))


PRECISE = np.array([0.2e-3, 0.2e-3, 0.2e-3, 0.002]) ** 2    # variances that resolve 1 mm / 0.01


def est(pose, t=None, valid=True, frame=FRAME, variances=None):
    return Sample(np.asarray(pose, dtype=float), valid, frame, t, variances=variances)


def feed(ctrl, t, pose, **kw):
    """One estimate arriving at time t (wall = node clock), its image taken at t.

    Right after enable the first one is preceded by an equal one 1 ms earlier, as the trust gate
    needs two that agree before anything moves (tested on its own below).
    """
    if ctrl.enabled and ctrl.trusted_pose is None and kw.get('valid', True):
        ctrl.update(t - 1e-3, est(pose, t - 1e-3, **kw))
    return ctrl.update(t, est(pose, t, **kw))


def test_velocity_is_minus_gain_times_error_per_dof():
    ctrl = make(gains=(1.0, 2.0, 3.0, 4.0))
    out = feed(ctrl, 0.0, offset(0.01, -0.02, 0.03, 0.1))
    assert out.state is ServoState.SERVOING
    np.testing.assert_allclose(out.error, [0.01, -0.02, 0.03, 0.1], atol=1e-12)
    np.testing.assert_allclose(out.velocity, [-0.01, 0.04, -0.09, -0.4], atol=1e-12)


def test_each_axis_is_clamped_to_its_own_limit():
    v = proportional_velocity([1.0, -1.0, 0.001, -2.0], gains=[10.0] * 4,
                              max_speed=[0.1, 0.2, 0.1, 0.6])
    np.testing.assert_allclose(v, [-0.1, 0.2, -0.01, 0.6])


def test_the_linear_velocity_is_scaled_down_to_its_norm_limit_with_its_direction_kept():
    v = proportional_velocity([0.01, 0.0, -0.02, 0.05], gains=[10.0] * 4,
                              max_speed=[0.25, 0.25, 0.25, 1.0], max_linear_speed=0.17)
    assert np.linalg.norm(v[:3]) == pytest.approx(0.17)
    np.testing.assert_allclose(v[:3] / np.linalg.norm(v[:3]), [-1.0, 0.0, 2.0] / np.sqrt(5.0))
    assert v[3] == pytest.approx(-0.5)                 # the yaw rate keeps its own limit
    slow = proportional_velocity([0.01, 0.0, -0.01, 0.0], [10.0] * 4, [0.25] * 4, 0.17)
    np.testing.assert_allclose(slow, [-0.1, 0.0, 0.1, 0.0])   # under the limit: untouched


def test_no_command_of_the_default_law_is_faster_than_its_linear_limit_in_any_direction():
    # What bounds the travel after a node dies (docs/safety.md) is the speed, whichever way
    # the camera goes: a diagonal start is no faster than one along an axis.
    cfg = ServoConfig()
    rng = np.random.default_rng(3)
    speeds = []
    for error in rng.uniform(-0.06, 0.06, (200, 3)):
        ctrl = ServoController(cfg, enabled=True)
        ctrl.set_goal((0.0, 0.0, 0.3, 0.0), FRAME)
        pose = (error[0], error[1], 0.3 + error[2], 0.2)
        ctrl.update(0.0, est(pose, 0.0))
        out = ctrl.update(0.03, est(pose, 0.03))
        assert out.state is ServoState.SERVOING
        speeds.append(np.linalg.norm(out.command[:3]))
    assert max(speeds) == pytest.approx(cfg.max_linear_speed)
    assert max(speeds) <= cfg.max_linear_speed + 1e-12


def test_rz_error_wraps_across_pi():
    ctrl = make()
    ctrl.set_goal((0.4, 0.0, 0.35, math.radians(179.0)), FRAME)
    out = feed(ctrl, 0.0, (0.4, 0.0, 0.35, math.radians(-179.0)))
    assert out.error[3] == pytest.approx(math.radians(2.0))
    assert out.velocity[3] == pytest.approx(-2.0 * math.radians(2.0))


def test_command_goes_out_in_the_optical_frame_turned_by_the_heading():
    ctrl = make()
    ctrl.set_goal((0.4, 0.0, 0.35, 1.0), FRAME)
    out = feed(ctrl, 0.0, (0.41, 0.0, 0.35, 1.1))
    np.testing.assert_allclose(out.command, reference_to_optical(out.velocity, 1.1))
    # heading 0: reference +x is the image's up (optical -y); heading 90 deg: the image's right
    for heading, expected in ((0.0, [0.0, -0.1, 0.0, 0.0]), (math.pi / 2, [0.1, 0.0, 0.0, 0.0])):
        np.testing.assert_allclose(
            in_command_frame([0.1, 0, 0, 0], heading, 'camera_optical_frame'), expected,
            atol=1e-12)


def test_base_link_commands_only_with_base_link_estimates():
    with pytest.raises(ValueError, match="needs reference_frame 'base_link'"):
        ServoConfig(command_frame='base_link')
    ctrl = make(command_frame='base_link', reference_frame='base_link')
    ctrl.set_goal(GOAL, 'base_link')
    out = feed(ctrl, 0.0, offset(0.01, drz=0.5), frame='base_link')
    np.testing.assert_allclose(out.command, out.velocity)


def test_one_command_per_estimate_and_one_zero_on_stop():
    ctrl = make()
    assert feed(ctrl, 0.0, offset(0.01)).command is not None
    assert ctrl.update(0.1).command is None          # watchdog tick: nothing to send
    ctrl.set_enabled(False)
    out = ctrl.update(0.2)
    assert out.state is ServoState.DISABLED and not out.command.any()
    assert ctrl.update(0.3).command is None          # the zero goes out once


def test_no_goal_gives_zero_velocity_and_reason():
    ctrl = ServoController(ServoConfig(**WIDE, reference_frame=''), enabled=True)
    out = feed(ctrl, 0.0, GOAL)
    assert out.state is ServoState.NO_GOAL and out.error is None
    assert not out.velocity.any() and 'goal' in out.reason and out.command is None
    ctrl.set_goal(offset(0.01), FRAME)
    assert feed(ctrl, 0.1, GOAL).state is ServoState.SERVOING


def test_idle_until_the_first_estimate():
    out = make().update(10.0)
    assert out.state is ServoState.IDLE and not out.velocity.any()


def test_nothing_moves_until_two_estimates_agree():
    ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05))
    garbage, real = offset(0.04, 0.03), offset(0.01)
    states = [ctrl.update(0.03 * k, est(pose, 0.03 * k)).state
              for k, pose in enumerate((garbage, real, offset(-0.03), real))]
    assert states == [ServoState.IDLE] * 3 + [ServoState.SERVOING]
    assert ctrl.trusted_pose == pytest.approx(real)
    ctrl.set_enabled(True)                       # again after every enable
    assert ctrl.update(0.2).state is ServoState.IDLE
    assert ctrl.update(0.23, est(real, 0.23)).state is ServoState.IDLE


def test_stale_before_any_motion_is_not_latched():
    ctrl = ServoController(ServoConfig(**WIDE, input_timeout=0.5), enabled=True)
    feed(ctrl, 1.0, offset(0.01))                    # no goal yet: nothing commanded
    ctrl.set_goal(GOAL, FRAME)
    out = ctrl.update(1.6)
    assert out.state is ServoState.STALE_INPUT and '0.60 s' in out.reason
    assert feed(ctrl, 1.7, offset(0.01)).state is ServoState.SERVOING


def test_input_lost_during_motion_latches_a_fault_until_enable():
    ctrl = make(input_timeout=0.5)
    assert feed(ctrl, 1.0, offset(0.01)).velocity[0] < 0
    assert ctrl.update(1.5).state is ServoState.SERVOING  # exactly at the timeout: still fresh
    out = ctrl.update(1.6)
    assert out.state is ServoState.FAULT and not out.command.any()
    assert 'input lost' in out.reason and 'input_timeout 0.50 s' in out.reason
    out = feed(ctrl, 1.7, offset(0.01))              # the source is back: still stopped
    assert out.state is ServoState.FAULT and out.command is None
    ctrl.set_enabled(True)
    assert feed(ctrl, 1.8, offset(0.01)).state is ServoState.SERVOING


def test_a_stopped_node_clock_is_caught_on_wall_time():
    ctrl = make(input_timeout=0.3)
    ctrl.update(9.99, est(offset(0.01), 4.99), ros_now=4.99)
    ctrl.update(10.0, est(offset(0.01), 5.0), ros_now=5.0)
    assert ctrl.update(10.2, ros_now=5.0).state is ServoState.SERVOING
    out = ctrl.update(10.4, ros_now=5.0)             # /clock stopped, wall time goes on
    assert out.state is ServoState.FAULT and 'input lost' in out.reason
    assert 'the clock stopped' in out.reason


def test_a_simulator_slower_than_real_time_is_not_lost_input():
    ctrl = make(input_timeout=0.3)
    ctrl.update(10.0, est(offset(0.01), 5.0), ros_now=5.0)
    for k in range(1, 9):                            # 0.1 s of sim time per 0.4 s of wall
        out = ctrl.update(10.0 + 0.4 * k, est(offset(0.01), 5.0 + 0.1 * k), ros_now=5.0 + 0.1 * k)
        assert out.state is ServoState.SERVOING, out.reason
    out = ctrl.update(14.0, ros_now=5.0 + 0.1 * 8 + 0.31)  # sim time goes on, estimates not
    assert out.state is ServoState.FAULT and 'the clock stopped' not in out.reason


@pytest.mark.parametrize('event, words', [
    (lambda c: c.update(1.2, ros_now=0.05), 'clock jumped back'),
    (lambda c: c.update(1.2, est(offset(0.01), 0.3), ros_now=1.2), 'image stamps went back'),
    (lambda c: c.set_goal(None), 'goal disappeared'),
    (lambda c: c.fault('pose estimator restarted'), 'pose estimator restarted'),
])
def test_source_restarts_latch_a_fault(event, words):
    ctrl = make()
    feed(ctrl, 1.0, offset(0.01))
    event(ctrl)
    out = ctrl.update(1.25, est(offset(0.01), 1.25), ros_now=1.25)
    assert out.state is ServoState.FAULT and words in out.reason
    assert 'call ~/enable' in out.reason and not out.velocity.any()
    assert ctrl.fault_reason
    ctrl.set_enabled(True)
    assert ctrl.fault_reason == ''


def test_an_image_older_than_the_previous_one_is_refused_not_latched():
    ctrl = make()
    ctrl.update(1.0, est(offset(0.01), 1.0), ros_now=1.0)
    out = ctrl.update(1.05, est(offset(0.01), 0.97), ros_now=1.05)
    assert out.state is ServoState.UNTRUSTED and 'older than the previous one' in out.reason
    assert ctrl.update(1.1, est(offset(0.01), 1.1), ros_now=1.1).state is ServoState.SERVOING


def test_faults_before_any_motion_do_not_latch():
    ctrl = make()
    ctrl.fault('pose estimator restarted')
    ctrl.set_goal(None)
    assert feed(ctrl, 0.0, offset(0.01)).state is ServoState.NO_GOAL


def test_invalid_estimates_stop_once_and_recover_with_the_convergence_rule():
    ctrl = make(converge_cycles=2, delay_compensation=False)
    assert feed(ctrl, 0.0, offset(0.002)).state is ServoState.SERVOING
    out = feed(ctrl, 0.03, (math.nan,) * 4, valid=False)
    assert out.state is ServoState.UNTRUSTED and 'marked invalid' in out.reason
    assert not out.command.any() and out.error is None
    assert feed(ctrl, 0.06, GOAL, valid=False).command is None   # zero once
    states = [feed(ctrl, 0.09 + 0.03 * k, GOAL).state for k in range(2)]
    assert states == [ServoState.SERVOING, ServoState.CONVERGED]  # counted afresh


def test_estimates_outside_the_trusted_range_are_refused():
    ctrl = make(trusted_min=(0.3, -0.1, 0.2, -0.5), trusted_max=(0.5, 0.1, 0.5, 0.5))
    out = feed(ctrl, 0.0, offset(drz=0.6))
    assert out.state is ServoState.UNTRUSTED and 'outside the trusted range on rz' in out.reason
    assert feed(ctrl, 0.03, offset(drz=0.4)).state is ServoState.SERVOING


def test_estimates_in_another_frame_are_refused():
    out = feed(make(), 0.0, offset(0.01), frame='base_link')
    assert out.state is ServoState.UNTRUSTED and "frame 'base_link'" in out.reason


def test_a_jump_beyond_the_commanded_motion_is_refused_until_estimates_return():
    ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(0.0, 0.0, 0.0, 0.0))
    feed(ctrl, 0.0, offset(0.01))
    for k, jump in enumerate((0.03, 0.05, 0.03, 0.05), 1):   # outliers that keep changing
        out = feed(ctrl, 0.03 * k, offset(jump))
        assert out.state is ServoState.UNTRUSTED and 'jumped' in out.reason
    assert feed(ctrl, 0.15, offset(0.012)).state is ServoState.SERVOING   # back near it
    ctrl.set_enabled(True)                           # re-enable accepts a new pose
    assert feed(ctrl, 0.18, offset(0.03)).state is ServoState.SERVOING


def test_agreeing_estimates_of_the_still_arm_become_the_new_reference_after_a_jump():
    ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(10.0, 10.0, 10.0, 10.0))
    feed(ctrl, 0.0, offset(0.01))
    feed(ctrl, 0.03, offset(0.01))
    states = [feed(ctrl, 0.06 + 0.03 * k, offset(0.03)).state for k in range(3)]
    assert states[:2] == [ServoState.UNTRUSTED] * 2     # the arm stands still (zero sent) ...
    assert states[2] is ServoState.SERVOING              # ... and 3 agreeing estimates re-anchor
    out = feed(ctrl, 0.16, offset(0.0299))
    assert out.state is ServoState.SERVOING and out.velocity.any()


def test_a_jump_between_two_sure_estimates_is_never_the_new_reference():
    """Two estimates each sure to a millimetre that disagree by 25 mm: one of them is wrong.
    Agreeing estimates of the still arm do not re-anchor (they do where the trusted one was
    a coarse estimate, sigma 10 mm: its hand-over to a precise one, or of unknown variances:
    None, or ROS's zero covariance); the arm moves again once estimates return near the
    trusted one."""
    sure = np.array([0.3e-3, 0.3e-3, 1e-3, 0.003]) ** 2
    coarse = np.array([5e-3, 5e-3, 10e-3, 0.05]) ** 2
    for reference, reanchors in ((sure, False), (coarse, True), (None, True),
                                 (np.zeros(4), True)):
        ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(10.0, 10.0, 10.0, 10.0))
        feed(ctrl, 0.0, offset(dz=0.01), variances=reference)
        feed(ctrl, 0.03, offset(dz=0.01), variances=reference)
        outs = [feed(ctrl, 0.06 + 0.03 * k, offset(dz=0.035), variances=sure) for k in range(6)]
        if reanchors:
            assert outs[2].state is ServoState.SERVOING and outs[2].velocity.any()
            continue
        assert {out.state for out in outs} == {ServoState.UNTRUSTED}
        assert not any(out.velocity.any() for out in outs)
        assert "one of them is wrong" in outs[-1].reason
        out = feed(ctrl, 0.3, offset(dz=0.0102), variances=sure)    # back near the trusted one
        assert out.state is ServoState.SERVOING and out.velocity.any()


def test_the_commanded_motion_ends_at_the_robots_command_watchdog():
    """An estimate that comes 0.2 s late (the estimator searched): the robot halted 50 ms
    after the last command (its command_timeout).  Modelled, the next estimate of the halted
    arm is where the commands put it: trusted.  A command held until the next (0) predicts
    four times the motion: 15 mm beyond the allowance between two sure estimates, a
    contradiction that holds the arm still for good."""
    sure = np.array([0.3e-3, 0.3e-3, 1e-3, 0.003]) ** 2
    for watchdog, trusted in ((0.05, True), (0.0, False)):
        ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(10.0, 10.0, 10.0, 10.0),
                    command_timeout=watchdog)
        out = feed(ctrl, 0.0, offset(dz=0.02), variances=sure)
        assert out.velocity[2] == pytest.approx(-0.17)   # halted after 50 ms: 8.5 mm moved
        outs = [feed(ctrl, 0.2 + 0.03 * k, offset(dz=0.0115), variances=sure) for k in range(5)]
        if trusted:
            assert outs[0].state is ServoState.SERVOING and outs[0].velocity[2] < 0.0
            continue
        assert {o.state for o in outs} == {ServoState.UNTRUSTED}
        assert 'one of them is wrong' in outs[-1].reason
    # Within the allowance (5 mm + a period at 0.17 m/s: 10.7 mm) of the halted arm, and not
    # beyond it either way.
    for dz, trusted in ((0.0115 - 0.010, True), (0.0115 + 0.010, True), (0.0115 - 0.011, False),
                        (0.0115 + 0.011, False)):
        ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(10.0, 10.0, 10.0, 10.0))
        feed(ctrl, 0.0, offset(dz=0.02), variances=sure)
        out = feed(ctrl, 0.2, offset(dz=dz), variances=sure)
        assert (out.state is ServoState.SERVOING) == trusted, (dz, out.reason)


def test_motion_the_commands_explain_is_trusted():
    ctrl = make(jump_tolerance=(0.002, 0.002, 0.002, 0.05), gains=(10.0, 10.0, 10.0, 10.0))
    pose, t = offset(0.05), 0.0
    for _ in range(10):                              # an ideal plant: the pose follows v
        out = feed(ctrl, t, pose)
        assert out.state is ServoState.SERVOING, out.reason
        pose, t = pose + out.velocity * 0.033, t + 0.033
    assert abs(out.error[0]) < 0.02


def test_disable_and_enable():
    ctrl = make()
    feed(ctrl, 0.0, offset(0.01))
    ctrl.set_enabled(False)
    out = feed(ctrl, 0.1, offset(0.01))
    assert out.state is ServoState.DISABLED and not out.velocity.any()
    np.testing.assert_allclose(out.error, [0.01, 0, 0, 0], atol=1e-12)  # still reported
    ctrl.set_enabled(True)
    assert feed(ctrl, 0.2, offset(0.01)).state is ServoState.SERVOING


def test_disabled_by_default():
    assert ServoController().update(0.0, est(GOAL)).state is ServoState.DISABLED


@pytest.mark.parametrize('on_mean, outlier', [(False, 0.0015), (True, 0.006)])
def test_convergence_needs_consecutive_cycles(on_mean, outlier):
    """Each error within tolerance (or their mean: then an outlier that puts the mean out)."""
    ctrl = make(converge_cycles=3, converge_on_mean=on_mean)
    small = offset(0.0005, -0.0005, 0.0002, 0.005)
    states = [feed(ctrl, 0.1 * k, small, variances=PRECISE).state for k in range(2)]
    feed(ctrl, 0.2, offset(outlier), variances=PRECISE)  # one outlier resets the count
    states += [feed(ctrl, 0.3 + 0.1 * k, small, variances=PRECISE).state for k in range(3)]
    assert states == [ServoState.SERVOING] * 4 + [ServoState.CONVERGED]
    # a watchdog tick (no new estimate) neither counts nor drops convergence
    assert ctrl.update(0.6).converged


NOISY = np.array([1.5e-3, 1.5e-3, 1.5e-3, 0.01]) ** 2     # a mean of 4 resolves 1 mm / 0.01


@pytest.mark.parametrize('on_mean, variances, converges', [
    (True, NOISY, True), (False, NOISY, False),
    (True, PRECISE, False),           # 1.5 mm either side is not the noise of 0.2 mm estimates
    (True, np.array([5e-3, 5e-3, 5e-3, 0.05]) ** 2, False),    # the mean cannot resolve 1 mm
    (True, np.zeros(4), False),                                 # ROS's zero: unknown
    (True, None, False)])                                       # (variances unknown)
def test_the_mean_of_noisy_errors_converges_where_each_of_them_does_not(on_mean, variances,
                                                                       converges):
    """Errors alternating 1.5 mm either side of the goal (tolerance 1 mm): their mean is in,
    where the estimates' variances say a mean of 4 resolves the tolerance and they scatter as
    those variances say."""
    ctrl = make(converge_cycles=4, converge_on_mean=on_mean, gains=(0.0,) * 4)
    outs = [feed(ctrl, 0.03 * k, offset(0.0015 * (-1) ** k, 0.0003, -0.0002, 0.002),
                 variances=variances) for k in range(12)]
    assert [o.converged for o in outs] == [k >= 3 and converges for k in range(12)]
    assert all(o.velocity[0] == 0.0 for o in outs)      # (the law is unchanged: gain 0)


def test_errors_through_the_goal_and_back_do_not_converge_on_their_mean():
    """An arm that overshoots in Rz (errors -1.8, -0.1, +0.55, +0.6, +0.45 deg, their mean
    -0.06 deg, within 0.2 deg) is moving, not noisy: no convergence until the errors settle."""
    sigma = np.array([0.3e-3, 0.3e-3, 1e-3, math.radians(0.2)])
    ctrl = make(converge_cycles=5, converge_on_mean=True, gains=(0.0,) * 4,
                tolerances=(0.5e-3, 0.5e-3, 0.5e-3, math.radians(0.2)))
    overshoot = [-1.8, -0.1, 0.55, 0.6, 0.45]
    assert abs(np.mean(overshoot)) < 0.2
    settled = [0.1, -0.05, 0.05, 0.0, 0.05]
    outs = [feed(ctrl, 0.03 * k, offset(drz=math.radians(rz)), variances=sigma ** 2)
            for k, rz in enumerate(overshoot + settled)]
    assert not any(o.converged for o in outs[:7])   # while the window holds the overshoot
    assert outs[-1].converged


def test_noise_scatter_passes_the_stillness_test_and_motion_does_not():
    rng = np.random.default_rng(4)
    sigma = np.array([0.3e-3, 0.3e-3, 1e-3, math.radians(0.2)])
    variances = np.tile(sigma ** 2, (5, 1))
    still = [scatter_is_noise(e, mean_error(e), variances)
             for e in (rng.normal(0.0, 1.0, (5, 4)) * sigma for _ in range(2000))]
    assert 0.99 < np.mean(still) < 1.0      # 4 axes at 1e-3 each: ~0.4 % refused
    ramp = np.outer(np.linspace(4.0, -4.0, 5), sigma)     # 8 sigmas of motion in 5 frames
    assert not scatter_is_noise(ramp, mean_error(ramp), variances)
    assert scatter_is_noise(ramp[:1], ramp[0], variances[:1])   # one error: nothing to test


def test_the_mean_of_headings_is_circular():
    turned = np.array([[0.0, 0.0, 0.0, math.pi - 0.01], [0.0, 0.0, 0.0, -math.pi + 0.01]])
    assert abs(mean_error(turned)[3]) == pytest.approx(math.pi)
    ctrl = make(converge_cycles=2, converge_on_mean=True, gains=(0.0,) * 4)
    ctrl.set_goal((0.4, 0.0, 0.35, 0.0), FRAME)
    for k, rz in enumerate((math.pi - 0.01, -math.pi + 0.01, math.pi - 0.01)):
        assert not feed(ctrl, 0.03 * k, (0.4, 0.0, 0.35, rz), variances=PRECISE).converged


def test_noisy_estimates_converge_on_their_mean():
    """In the simulated loop, 0.4 mm / 0.15 deg of estimate noise against 0.5 mm / 0.2 deg:
    converged most of the time on the mean of 5, rarely on each of 5 in a row."""
    noise = np.array([0.4e-3, 0.4e-3, 0.4e-3, math.radians(0.15)])
    converged = {}
    for on_mean in (True, False):
        _, outputs, _ = _simulate_loop(1, compensate=True, frames=300, noise=noise,
                                       converge_on_mean=on_mean, converge_cycles=5,
                                       tolerances=(0.5e-3, 0.5e-3, 0.5e-3, math.radians(0.2)))
        converged[on_mean] = np.mean([o.converged for o in outputs[100:]])
    assert converged[True] > 0.8 and converged[False] < 0.2, converged


def test_converged_keeps_commanding_the_small_p_velocity():
    ctrl = make(converge_cycles=1)
    out = feed(ctrl, 0.0, offset(0.0008))
    assert out.converged and out.velocity[0] == pytest.approx(-2.0 * 0.0008)


def test_hysteresis_keeps_converged_until_twice_the_tolerance():
    ctrl = make(converge_cycles=1, hysteresis=2.0, delay_compensation=False)
    assert feed(ctrl, 0.0, offset(0.0005)).converged
    assert feed(ctrl, 0.1, offset(0.0019)).state is ServoState.CONVERGED
    assert feed(ctrl, 0.2, offset(drz=0.019)).converged
    out = feed(ctrl, 0.3, offset(0.0021))
    assert out.state is ServoState.SERVOING and not out.converged


@pytest.mark.parametrize('leave', [
    lambda c, t: c.set_enabled(False),
    lambda c, t: c.set_goal(offset(0.05), FRAME),
    lambda c, t: c.update(t + 1.0),  # stale
])
def test_convergence_is_lost_when_servoing_is_interrupted(leave):
    ctrl = make(converge_cycles=1)
    assert feed(ctrl, 0.0, GOAL).converged
    leave(ctrl, 0.0)
    assert not ctrl.update(2.0).converged


def test_same_goal_again_keeps_convergence():
    ctrl = make(converge_cycles=1)
    feed(ctrl, 0.0, GOAL)
    ctrl.set_goal(GOAL, FRAME)
    assert ctrl.update(0.1).converged


def test_config_changes_apply_on_the_next_update():
    ctrl = make()
    ctrl.config = ServoConfig(gains=(0.0, 1.0, 1.0, 1.0), reference_frame='', **WIDE)
    assert feed(ctrl, 0.0, offset(0.01)).velocity[0] == 0.0


@pytest.mark.parametrize('field, value, message', [
    ('gains', (1.0, -1.0, 1.0, 1.0), 'gains must be >= 0'),
    ('gains', (16.0, 1.0, 1.0, 1.0), r'<= 0.5 \* estimate_rate = 15'),
    ('gains', (1.0, 1.0, 1.0), '4 values'),
    ('gains', 'abcd', 'list of 4 numbers'),
    ('max_speed', (0.1, 0.1, 0.0, 0.6), 'max_speed must be > 0'),
    ('max_speed', (0.3, 0.1, 0.1, 0.6), "simulator's clamps"),
    ('max_linear_speed', 0.0, 'max_linear_speed must be > 0'),
    ('max_linear_speed', 0.5, r'max_linear_speed must be > 0 and <= 0.433'),
    ('max_linear_speed', math.inf, 'max_linear_speed'),
    ('tolerances', (0.001, 0.001, math.nan, 0.01), 'finite'),
    ('converge_cycles', 0, 'converge_cycles'),
    ('converge_cycles', 2.5, 'converge_cycles'),
    ('hysteresis', 0.5, 'hysteresis'),
    ('input_timeout', 0.0, 'input_timeout'),
    ('input_timeout', 1e9, 'input_timeout must be > 0 and <= 1'),
    ('input_timeout', 0.05, r'>= 2 / estimate_rate'),
    ('estimate_rate', 0.0, 'estimate_rate'),
    ('jump_tolerance', (0.1, 0.005, 0.005, 0.05), 'jump_tolerance'),
    ('trusted_max', (0.06, 0.06, 0.10, math.pi), 'trusted_min must be below'),
    ('command_frame', 'tool0', 'command_frame must be one of'),
    ('command_timeout', -0.05, 'command_timeout must be 0'),
    ('command_timeout', 0.001, r'0.1 / estimate_rate'),
    ('command_timeout', 2.0, 'command_timeout'),
    ('command_timeout', math.nan, 'command_timeout'),
    ('command_timeout', True, 'command_timeout'),
])
def test_bad_config_is_rejected_with_the_field_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(**{field: value})


def test_non_finite_valid_estimate_is_rejected():
    with pytest.raises(ValueError, match='current pose'):
        make().update(0.0, est((math.nan, 0.0, 0.3, 0.0)))


def test_format_error_uses_mm_and_degrees():
    assert format_error([0.001, -0.002, 0.0, math.radians(1.5)]) == \
        'x +1.00 mm, y -2.00 mm, z +0.00 mm, rz +1.50 deg'


def _simulate_loop(delay_frames, compensate, frames=60, noise=0.0, **config):
    """Default law at 30 Hz on an integrator plant; the command from image k acts from frame
    k + delay_frames (the node's clock then reads that frame's time).  ``noise``: std (m, rad)
    of seeded Gaussian noise on each estimate.  Returns (errors, outputs, true poses)."""
    cfg = ServoConfig(delay_compensation=compensate, jump_tolerance=(0.05, 0.05, 0.05, 0.5),
                      input_timeout=0.3, **WIDE, **config)
    ctrl = ServoController(cfg, enabled=True)
    ctrl.set_goal((0.0, 0.0, 0.0, 0.0), FRAME)
    dt, poses = 1.0 / 30.0, [np.array([0.01, -0.01, 0.02, 0.3])]
    rng = np.random.default_rng(7)
    seen = [p + rng.normal(0.0, 1.0, 4) * noise for p in poses]
    history, outputs = [], []
    for j in range(frames):
        k = j - delay_frames                 # the image the controller has now
        velocity = np.zeros(4)
        if k >= 0:
            sample = est(seen[k], k * dt, variances=np.square(noise) * np.ones(4))
            out = ctrl.update(j * dt, sample, ros_now=j * dt)
            history.append(out.error)
            outputs.append(out)
            velocity = out.velocity
        poses.append(poses[-1] + velocity * dt)
        seen.append(poses[-1] + rng.normal(0.0, 1.0, 4) * noise)
    return np.array(history), outputs, np.array(poses)


@pytest.mark.parametrize('delay', [0, 1, 2])
def test_delay_compensation_converges_without_overshoot(delay):
    """The predictor keeps e[k+1] = (1 - K) e[k] with 0, 1 or 2 frames of latency."""
    history, outputs, _ = _simulate_loop(delay, compensate=True)
    assert np.all(history * np.sign(history[0]) >= -1e-9)  # never crosses the goal
    assert outputs[-1].converged
    assert outputs[-1].delay == pytest.approx(delay / 30.0)


def test_without_compensation_two_frames_of_delay_overshoot():
    history, _, _ = _simulate_loop(2, compensate=False)
    overshoot = np.max(-history * np.sign(history[0]), axis=0) / np.abs(history[0])
    assert np.all(overshoot > 0.1), overshoot


def test_reanchoring_can_be_switched_off_and_is_bounded():
    ctrl = make(jump_tolerance=(0.005, 0.005, 0.005, 0.05), gains=(10.0, 10.0, 10.0, 10.0),
                reanchor_after=0)
    feed(ctrl, 0.0, offset(0.01))
    feed(ctrl, 0.03, offset(0.01))
    states = {feed(ctrl, 0.06 + 0.03 * k, offset(0.03)).state for k in range(6)}
    assert states == {ServoState.UNTRUSTED}            # constant garbage never becomes the reference
    for bad in (1, 11, True):
        with pytest.raises(ValueError, match='reanchor_after'):
            ServoConfig(reanchor_after=bad)
