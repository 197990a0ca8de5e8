"""The camera's pose at an image's stamp, from the arm's joint states (core.arm_pose_history)."""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.core.arm_pose_history import ArmPoseHistory


def _pose(t):       # rising at 0.1 m/s, moving along x at 0.2 m/s, turning at 0.5 rad/s
    return (0.4 + 0.2 * (t - 1.0), -0.1, 0.3 + 0.1 * (t - 1.0), 0.5 * (t - 1.0))


def test_the_pose_is_interpolated_between_samples_and_extrapolated_a_little():
    h = ArmPoseHistory(max_ahead=0.1)
    assert h.newest == float('-inf') and h.at(1.0) is None
    for t in (1.0, 1.1, 1.2):
        h.add(t, _pose(t))
    assert h.at(1.0) == pytest.approx(_pose(1.0)) and h.newest == 1.2
    assert h.at(1.15) == pytest.approx(_pose(1.15))
    assert h.at(1.25) == pytest.approx(_pose(1.25))    # past the newest: the last two's rate
    assert h.at(1.31) is None                          # beyond max_ahead
    assert h.at(0.99) is None                          # before the oldest


def test_the_yaw_is_blended_the_short_way_round():
    h = ArmPoseHistory()
    h.add(1.0, (0.0, 0.0, 0.3, math.pi - 0.1))
    h.add(1.1, (0.0, 0.0, 0.3, -math.pi + 0.1))        # 0.2 rad on, across +-pi
    assert h.at(1.05)[3] == pytest.approx(math.pi)
    assert h.at(1.15)[3] == pytest.approx(-math.pi + 0.2)   # extrapolated, wrapped


def test_a_gap_an_old_stamp_and_the_span_leave_the_pose_unknown():
    h = ArmPoseHistory(span=1.0, max_gap=0.2)
    h.add(1.0, _pose(1.0))
    assert h.at(1.05) is None                    # one sample: no rate to extrapolate with
    h.add(1.5, _pose(1.5))
    assert h.at(1.2) is None                     # across a gap of 0.5 s
    assert h.at(1.55) is None                    # extrapolated from two 0.5 s apart
    h.add(1.6, _pose(1.6))
    assert h.at(1.55) == pytest.approx(_pose(1.55))
    h.add(2.7, _pose(2.7))                       # the span drops what is 1 s older
    assert len(h) == 1 and h.at(1.6) is None
    h.add(0.5, _pose(0.5))                       # the clock went back: afresh
    assert len(h) == 1 and h.at(0.5) == pytest.approx(_pose(0.5))
    h.add(0.5, _pose(0.6))                       # the same stamp again: replaced
    assert len(h) == 1 and h.at(0.5) == pytest.approx(_pose(0.6))
    h.add(float('nan'), _pose(0.7))              # ignored
    assert len(h) == 1
    h.add(0.6, (0.4, float('nan'), 0.3, 0.0))    # no pose: unknown there
    assert h.at(0.6) is None and h.at(0.55) is None


def test_a_lookup_returns_a_copy():
    h = ArmPoseHistory()
    h.add(1.0, _pose(1.0))
    h.at(1.0)[2] = 9.0
    assert h.at(1.0)[2] == pytest.approx(0.3)


def test_the_pose_function_runs_only_for_the_samples_a_lookup_uses():
    calls = []

    def pose(joints):
        calls.append(joints)
        return np.array([0.0, 0.0, 0.3 + joints[0], 0.0])

    h = ArmPoseHistory(pose=pose)
    for i in range(100):                         # a 1 kHz driver: 0.1 s of joint states
        h.add(1.0 + i * 0.001, (i * 0.001,))
    assert h.at(1.0505)[2] == pytest.approx(0.3505)
    assert [round(j[0], 6) for j in calls] == [0.05, 0.051]
    assert h.at(1.0502)[2] == pytest.approx(0.3502) and len(calls) == 2      # (cached)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        ArmPoseHistory(span=0.0)
    with pytest.raises(ValueError):
        ArmPoseHistory(max_ahead=-1.0)
