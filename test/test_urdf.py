"""The URDF (urdf/mh5_camera.urdf) against the MuJoCo model: same kinematics, same limits."""
import math

import mujoco
import numpy as np
import pytest

from cnn_ibvs_ros.simulation.kinematics import JOINT_NAMES, MH5_JOINT_SPEED
from cnn_ibvs_ros.simulation.sim import MH5Sim
from cnn_ibvs_ros.simulation.urdf_kinematics import (UrdfModel, axis_angle_to_matrix, matrix_to_quaternion,
                                          quaternion_to_matrix, rpy_to_matrix, urdf_path)


@pytest.fixture(scope='module')
def urdf():
    return UrdfModel.from_file()


@pytest.fixture(scope='module')
def sim():
    s = MH5Sim(render=False)
    yield s
    s.close()


def _mujoco_frames(sim, q):
    """World poses (4x4) of the MJCF's sites and link bodies at joint positions q."""
    m, d = sim.model, sim.kin.data
    sim.kin.site_frame(q)                       # runs mj_kinematics on the kinematics data
    out = {}
    for name in ('flange', 'camera_optical_frame'):
        sid = m.site(name).id
        out[name] = (d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy())
    for i in range(1, 7):
        bid = m.body(f'link_{i}').id
        out[f'link_{i}'] = (d.xpos[bid].copy(), d.xmat[bid].reshape(3, 3).copy())
    return out


def _rotation_angle(a, b):
    return math.acos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))


def test_joint_names_are_the_simulators_joint_states(urdf, sim):
    assert urdf.moving_joints == JOINT_NAMES == tuple(sim.joint_names)
    assert urdf.root == 'base_link'
    for frame in ('base', 'flange', 'tool0', 'camera_link', 'camera_optical_frame'):
        assert frame in urdf.links


def test_limits_equal_the_mjcf_and_the_datasheet(urdf, sim):
    for i, name in enumerate(JOINT_NAMES):
        joint = urdf.joints[name]
        lo, hi = sim.model.joint(name).range
        assert (joint.lower, joint.upper) == pytest.approx((lo, hi), abs=1e-9), name
        assert joint.velocity == pytest.approx(MH5_JOINT_SPEED[i]), name
        assert joint.effort == pytest.approx(sim.model.jnt_actfrcrange[sim.model.joint(name).id][1])


def test_forward_kinematics_equals_mujoco_for_random_joint_angles(urdf, sim):
    rng = np.random.default_rng(7)
    lower = np.array([urdf.joints[n].lower for n in JOINT_NAMES])
    upper = np.array([urdf.joints[n].upper for n in JOINT_NAMES])
    worst_pos = worst_rot = 0.0
    for _ in range(200):
        q = rng.uniform(lower, upper)
        poses = urdf.forward_kinematics(dict(zip(JOINT_NAMES, q)))
        for name, (pos, rot) in _mujoco_frames(sim, q).items():
            worst_pos = max(worst_pos, np.abs(poses[name][:3, 3] - pos).max())
            worst_rot = max(worst_rot, _rotation_angle(poses[name][:3, :3], rot))
    assert worst_pos < 1e-4          # 0.1 mm
    assert worst_rot < 1e-4          # rad


def test_frames_follow_rep_103_and_ros_industrial(urdf):
    poses = urdf.forward_kinematics(dict.fromkeys(JOINT_NAMES, 0.0))
    flange, tool0 = poses['flange'], poses['tool0']
    np.testing.assert_allclose(flange[:3, 3], [0.473, 0.0, 0.680], atol=1e-12)
    np.testing.assert_allclose(poses['base'][:3, 3], [0.0, 0.0, 0.330], atol=1e-12)
    # tool0: z out of the flange (the flange's x), as every ROS-Industrial arm
    np.testing.assert_allclose(tool0[:3, 2], flange[:3, 0], atol=1e-12)
    cam, opt = poses['camera_link'], poses['camera_optical_frame']
    np.testing.assert_allclose(cam[:3, 3], flange[:3, 3] + 0.06 * flange[:3, 0], atol=1e-12)
    # REP 103 optical frame: z = body x (forward), x = -body y (right), y = -body z (down)
    np.testing.assert_allclose(opt[:3, 3], cam[:3, 3], atol=1e-12)
    np.testing.assert_allclose(opt[:3, :3], cam[:3, :3] @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]),
                               atol=1e-12)


def test_home_pose_looks_straight_down_from_the_simulated_height(urdf, sim):
    q = dict(zip(JOINT_NAMES, sim.home_q))
    opt = urdf.link_pose('camera_optical_frame', q)
    np.testing.assert_allclose(opt[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(opt[:3, 3], sim.camera_pose()[:3], atol=1e-4)


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(100):
        rot = rpy_to_matrix(*rng.uniform(-math.pi, math.pi, 3))
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        q = matrix_to_quaternion(rot)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0.0
        np.testing.assert_allclose(quaternion_to_matrix(q), rot, atol=1e-12)
        mq = np.empty(4)
        mujoco.mju_mat2Quat(mq, rot.flatten())            # (w, x, y, z)
        np.testing.assert_allclose(np.abs(q @ np.r_[mq[1:], mq[0]]), 1.0, atol=1e-12)
    # 180 degree turns (trace -1) take the other branch
    for axis in np.eye(3):
        np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(
            axis_angle_to_matrix(axis, math.pi))), axis_angle_to_matrix(axis, math.pi), atol=1e-12)


def test_malformed_descriptions_are_refused(tmp_path):
    with pytest.raises(ValueError, match='root element'):
        UrdfModel('<mujoco/>')
    two_roots = '<robot name="r"><link name="a"/><link name="b"/></robot>'
    with pytest.raises(ValueError, match='one root'):
        UrdfModel(two_roots)
    assert urdf_path().is_file()
