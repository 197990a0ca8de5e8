"""Simulator core commands: the optical-frame conversion and the expiry of a command."""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.core.estimate import reference_to_optical
from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig

START = np.array([0.41, 0.02, 0.36, 0.6])


@pytest.fixture(scope='module')
def sim():
    s = MH5Sim(SimConfig(width=64, height=48), render=False)
    yield s
    s.close()


def _motion(sim, twist, frame, seconds=0.3):
    sim.place(START)
    sim.set_command(twist, frame=frame)
    sim.advance(seconds)
    sim.set_command(np.zeros(4))
    sim.advance(0.1)
    return sim.camera_pose() - START


def test_an_optical_frame_command_moves_as_the_rotated_base_command(sim):
    base = np.array([0.03, -0.02, 0.01, 0.4])
    optical = reference_to_optical(base, START[3])     # base_link as the reference frame
    moved_optical = _motion(sim, optical, 'camera_optical_frame')
    moved_base = _motion(sim, base, 'base_link')
    np.testing.assert_allclose(moved_optical, moved_base, atol=2e-4)
    np.testing.assert_allclose(moved_base, base * 0.3, rtol=0.05, atol=5e-4)


def test_optical_axes_at_a_heading(sim):
    sim.place(START)
    sim.set_command([0.1, 0.0, 0.0, 0.0], frame='camera_optical_frame')
    rz = START[3]
    right = np.array([math.sin(rz), -math.cos(rz)])     # image x: up turned by -90 deg
    np.testing.assert_allclose(sim.command[:2], 0.1 * right, atol=1e-6)
    assert abs(sim.command[2]) < 1e-6
    sim.set_command([0.0, 0.0, 0.1, 0.5], frame='camera_optical_frame')
    np.testing.assert_allclose(sim.command, [0.0, 0.0, -0.1, -0.5], atol=1e-6)   # looks down


def test_a_command_expires_at_its_deadline(sim):
    sim.place(START)
    sim.set_command([0.2, 0.0, 0.0, 0.0], expires_at=sim.time + 0.05)
    sim.advance(0.3)
    assert not sim.command.any()
    moved = sim.camera_pose() - START
    assert moved[0] == pytest.approx(0.2 * 0.05, abs=1.5e-3)


def test_unknown_command_frame_is_refused(sim):
    with pytest.raises(ValueError, match='command frame'):
        sim.set_command([0.1, 0, 0, 0], frame='tool0')
