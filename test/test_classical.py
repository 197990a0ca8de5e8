"""Classical baseline (ORB + RANSAC similarity): conventions, accuracy, closed loop, robustness.

Rendered by the simulator at 480x360 (MUJOCO_GL=egl); images are cached per module so the
whole file renders about 60 frames (40 of them in the servo loop).
"""
import math

import cv2
import numpy as np
import pytest

from cnn_ibvs_ros.learning.classical import (ClassicalEstimator, default_intrinsics, fit_similarity,
                                    scale_intrinsics)
from cnn_ibvs_ros.core.estimate import GOAL_CAMERA_FRAME, reference_to_optical
from cnn_ibvs_ros.simulation.sim import PLATFORM_TOP_Z, MH5Sim, SimConfig

# Goal: over the part, 0.31 m above the platform top, turned by 8 deg (so the goal heading
# frame differs from base_link and a wrong rotation of the xy difference would show).
GOAL = np.array([0.395, 0.005, PLATFORM_TOP_Z + 0.31, math.radians(8.0)])
DEG = math.pi / 180.0


@pytest.fixture(scope='module')
def sim():
    s = MH5Sim(SimConfig())
    yield s
    s.close()


def _in_goal_frame(goal, offset):
    """Base-frame pose of the camera displaced by ``offset`` (goal heading frame) from ``goal``."""
    c, s = math.cos(goal[3]), math.sin(goal[3])
    dx, dy, dz, drz = offset
    return goal + np.array([c * dx - s * dy, s * dx + c * dy, dz, drz])


def true_relative(goal_pose, pose):
    """Ground truth: ``pose`` relative to ``goal_pose`` in the goal's 4-DOF heading frame."""
    dxy = np.asarray(pose[:2]) - goal_pose[:2]
    c, s = math.cos(-goal_pose[3]), math.sin(-goal_pose[3])
    drz = (pose[3] - goal_pose[3] + math.pi) % (2 * math.pi) - math.pi
    return np.array([c * dxy[0] - s * dxy[1], s * dxy[0] + c * dxy[1], pose[2] - goal_pose[2], drz])


class _Renders:
    """Renders at poses relative to the goal, cached; ground truth from sim.camera_pose()."""

    def __init__(self, sim):
        self.sim = sim
        self.cache = {}
        sim.place(GOAL)
        self.goal_image = sim.render().copy()
        self.goal_pose = sim.camera_pose()

    def at(self, offset):
        key = tuple(np.round(offset, 9))
        if key not in self.cache:
            self.sim.place(_in_goal_frame(GOAL, offset))
            self.cache[key] = (self.sim.render().copy(),
                               true_relative(self.goal_pose, self.sim.camera_pose()))
        return self.cache[key]


@pytest.fixture(scope='module')
def renders(sim):
    return _Renders(sim)


@pytest.fixture
def estimator(renders):
    est = ClassicalEstimator(goal_depth=renders.goal_pose[2] - PLATFORM_TOP_Z)
    goal = est.estimate_goal(renders.goal_image)
    assert goal.valid, goal.reason
    return est


def _errors(estimate, truth):
    err = estimate.pose - truth
    return np.abs(err[:3]) * 1e3, abs(math.degrees(err[3]))   # mm, deg


def test_default_intrinsics_are_the_simulators(sim):
    ours = default_intrinsics()
    for key, value in sim.intrinsics().items():
        assert ours[key] == pytest.approx(value)
    small = scale_intrinsics(ours, 320, 240)
    assert small['fx'] == pytest.approx(0.5 * 240 / math.tan(math.radians(22.5)))
    assert (small['cx'], small['cy']) == pytest.approx((159.5, 119.5))


def test_goal_estimate_is_the_valid_zero_pose(renders):
    est = ClassicalEstimator()
    assert est.reference_frame == GOAL_CAMERA_FRAME
    goal = est.estimate_goal(renders.goal_image)
    assert goal.valid and goal.frame == GOAL_CAMERA_FRAME and goal.confidence == 1.0
    np.testing.assert_array_equal(goal.pose, np.zeros(4))
    assert est.has_goal and est.last_stats['goal_features'] >= est.min_inliers


def test_identical_images_give_the_zero_pose(estimator, renders):
    e = estimator.estimate(renders.goal_image)
    assert e.valid and e.frame == GOAL_CAMERA_FRAME and e.confidence > 0.9
    np.testing.assert_allclose(e.pose, np.zeros(4), atol=1e-5)
    assert np.all(np.isfinite(e.covariance_diagonal()))


# (offset in the goal heading frame: x, y, z (m), rz (rad)), tolerance (mm, deg)
CASES = {
    'near':       ((0.001, -0.0005, 0.0005, 0.2 * DEG), (0.5, 0.1)),
    'x+30':       ((0.03, 0.0, 0.0, 0.0), (1.0, 0.2)),
    'y-30':       ((0.0, -0.03, 0.0, 0.0), (1.0, 0.2)),
    'z+50':       ((0.0, 0.0, 0.05, 0.0), (1.5, 0.2)),
    'z-50':       ((0.0, 0.0, -0.05, 0.0), (1.5, 0.2)),
    'rz+20':      ((0.0, 0.0, 0.0, 20 * DEG), (1.0, 0.2)),
    'combined':   ((0.03, -0.03, 0.04, -20 * DEG), (1.5, 0.3)),
    'combined2':  ((-0.025, 0.02, -0.05, 18 * DEG), (1.5, 0.3)),
}


@pytest.mark.parametrize('name', list(CASES))
def test_known_displacement_is_recovered(name, estimator, renders):
    offset, (tol_mm, tol_deg) = CASES[name]
    image, truth = renders.at(offset)
    e = estimator.estimate(image)
    assert e.valid, e.reason
    err_mm, err_deg = _errors(e, truth)
    assert np.all(err_mm < tol_mm), (name, e.pose, truth, err_mm)
    assert err_deg < tol_deg, (name, e.pose, truth, err_deg)
    # The sign convention, spelled out: moving along the goal's image "up" is +x, left is +y,
    # up is +z, counter-clockwise (seen from above) is +rz.
    big = np.abs(np.asarray(offset)[:3]) > 0.01
    assert np.all(np.sign(e.pose[:3][big]) == np.sign(np.asarray(offset)[:3][big]))


def test_light_change_keeps_the_estimate(sim, estimator, renders):
    m = sim.model
    saved = m.light_diffuse.copy(), m.light_dir.copy(), m.vis.headlight.ambient.copy()
    try:
        m.light_diffuse[:] *= 0.75
        key = m.light('key').id
        direction = m.light_dir[key] + np.array([0.2, -0.15, 0.0])
        m.light_dir[key] = direction / np.linalg.norm(direction)
        m.vis.headlight.ambient[:] *= 1.25
        offset = (0.015, 0.01, -0.02, 10 * DEG)
        sim.place(_in_goal_frame(GOAL, offset))
        image = sim.render().copy()
        truth = true_relative(renders.goal_pose, sim.camera_pose())
    finally:
        m.light_diffuse[:], m.light_dir[:], m.vis.headlight.ambient[:] = saved
    assert np.abs(image.astype(float).mean() - renders.goal_image.astype(float).mean()) > 3
    e = estimator.estimate(image)
    assert e.valid, e.reason
    err_mm, err_deg = _errors(e, truth)
    assert np.all(err_mm < 1.0) and err_deg < 0.2, (e.pose, truth)


def test_sensor_noise_on_both_images(renders):
    rng = np.random.default_rng(5)

    def noisy(image):   # Gaussian noise, std 8 grey levels (the 'noise' scenario)
        return np.clip(image + rng.normal(0.0, 8.0, image.shape), 0, 255).astype(np.uint8)

    image, truth = renders.at(CASES['combined'][0])
    est = ClassicalEstimator(goal_depth=renders.goal_pose[2] - PLATFORM_TOP_Z)
    assert est.estimate_goal(noisy(renders.goal_image)).valid
    e = est.estimate(noisy(image))
    assert e.valid, e.reason
    err_mm, err_deg = _errors(e, truth)     # measured over 6 noise seeds: <= 1.1 mm, 0.14 deg
    assert np.all(err_mm < 2.5) and err_deg < 0.5, (e.pose, truth)


def test_a_moved_part_is_ignored_the_world_pose_is_returned(sim, estimator, renders):
    """The documented limit: the platform's texture outvotes the part."""
    if not hasattr(sim, 'set_part_pose'):
        pytest.skip('this MH5Sim cannot move the part')
    bx, by, byaw = sim.block_xy_yaw
    offset = (0.01, -0.01, 0.02, 5 * DEG)
    try:
        sim.set_part_pose(bx + 0.015, by - 0.01, byaw + 0.3)
        sim.place(_in_goal_frame(GOAL, offset))
        image = sim.render().copy()
        truth = true_relative(renders.goal_pose, sim.camera_pose())
    finally:
        sim.set_part_pose(bx, by, byaw)
    e = estimator.estimate(image)
    assert e.valid, e.reason
    err_mm, err_deg = _errors(e, truth)     # the camera's motion in the world, not to the part
    assert np.all(err_mm < 1.0) and err_deg < 0.2, (e.pose, truth)


def test_resized_images_use_scaled_intrinsics(estimator, renders):
    image, truth = renders.at(CASES['combined'][0])
    small = ClassicalEstimator(goal_depth=estimator.goal_depth)
    size = (320, 240)
    goal = cv2.resize(renders.goal_image, size, interpolation=cv2.INTER_AREA)
    assert small.estimate_goal(goal).valid
    e = small.estimate(cv2.resize(image, size, interpolation=cv2.INTER_AREA))
    assert e.valid, e.reason
    err_mm, err_deg = _errors(e, truth)
    assert np.all(err_mm < 2.5) and err_deg < 0.5, (e.pose, truth)


def test_goal_depth_scales_the_translation(estimator, renders):
    image, _ = renders.at(CASES['combined'][0])
    base = estimator.estimate(image).pose
    estimator.set_goal_depth(estimator.goal_depth * 1.1)
    scaled = estimator.estimate(image).pose
    np.testing.assert_allclose(scaled[:3], base[:3] * 1.1, rtol=1e-6, atol=1e-9)
    assert scaled[3] == pytest.approx(base[3], abs=1e-9)
    with pytest.raises(ValueError):
        estimator.set_goal_depth(0.0)


def _optical_to_base(sim, v_optical):
    """(vx, vy, vz, wz) in camera_optical_frame -> the sim's base_link command."""
    rot = sim.data.site_xmat[sim.model.site('camera_optical_frame').id].reshape(3, 3)
    linear = rot @ v_optical[:3]
    angular = rot @ np.array([0.0, 0.0, v_optical[3]])
    return np.array([linear[0], linear[1], linear[2], angular[2]])


def test_servo_loop_closes_with_the_sign_conventions(sim, estimator, renders):
    """e = r_c - r* (= the estimate), v_ref = -gain e, reference_to_optical -> optical twist."""
    gain, dt = 6.0, 1.0 / 30.0
    sim.place(_in_goal_frame(GOAL, (0.02, -0.015, 0.03, 12 * DEG)))
    for step in range(40):
        truth = true_relative(renders.goal_pose, sim.camera_pose())
        if np.all(np.abs(truth[:3]) < 1e-3) and abs(truth[3]) < 0.2 * DEG:
            break
        e = estimator.estimate(sim.render())
        assert e.valid, (step, e.reason)
        v_optical = reference_to_optical(-gain * e.pose, e.pose[3])
        sim.set_command(_optical_to_base(sim, v_optical))
        sim.advance(dt)
    else:
        pytest.fail(f'no convergence in 40 steps: true error {truth}')
    sim.set_command(np.zeros(4))
    assert step < 40


@pytest.mark.parametrize('kind', ['black', 'white', 'grey', 'noise', 'smooth_noise', 'mirrored'])
def test_featureless_or_foreign_frames_are_invalid(kind, estimator, renders):
    rng = np.random.default_rng(3)
    shape = renders.goal_image.shape
    frame = {
        'black': lambda: np.zeros(shape, np.uint8),
        'white': lambda: np.full(shape, 255, np.uint8),
        'grey': lambda: np.full(shape, 128, np.uint8),
        'noise': lambda: rng.integers(0, 256, shape, dtype=np.uint8),
        'smooth_noise': lambda: cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8),
                                                 (0, 0), 2.0),
        'mirrored': lambda: renders.goal_image[:, ::-1].copy(),  # no rotation makes a mirror
    }[kind]()
    e = estimator.estimate(frame)
    assert not e.valid and e.confidence == 0.0 and e.reason
    assert e.frame == GOAL_CAMERA_FRAME
    assert np.all(np.isinf(e.covariance_diagonal()))


def test_without_a_goal_estimates_are_invalid(renders):
    est = ClassicalEstimator()
    e = est.estimate(renders.goal_image)
    assert not e.valid and e.reason == 'no goal'
    assert est.estimate_goal(renders.goal_image).valid
    bad = est.estimate_goal(np.zeros_like(renders.goal_image))
    assert not bad.valid and 'too few features' in bad.reason
    assert not est.has_goal                      # a failed goal drops the old one
    assert est.estimate(renders.goal_image).reason == 'no goal'


def test_grey_and_rgba_inputs(renders):
    est = ClassicalEstimator()
    grey = cv2.cvtColor(renders.goal_image, cv2.COLOR_RGB2GRAY)
    assert est.estimate_goal(grey).valid
    rgba = np.dstack([renders.goal_image, np.full(grey.shape, 255, np.uint8)])
    e = est.estimate(rgba)
    assert e.valid
    np.testing.assert_allclose(e.pose, np.zeros(4), atol=1e-4)
    with pytest.raises(ValueError):
        est.estimate(np.zeros((4, 4, 3), np.uint8))


def test_fit_similarity_is_exact_on_exact_data():
    rng = np.random.default_rng(0)
    src = rng.uniform(-100, 100, (20, 2))
    s, phi, t = 1.1, 0.3, np.array([5.0, -7.0])
    rot = s * np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    model = fit_similarity(src, src @ rot.T + t)
    np.testing.assert_allclose(model, np.hstack([rot, t[:, None]]), atol=1e-9)


def test_constructor_checks():
    with pytest.raises(ValueError):
        ClassicalEstimator(goal_depth=-0.3)
    with pytest.raises(ValueError):
        ClassicalEstimator(intrinsics={'fx': 400.0, 'fy': 400.0})
    with pytest.raises(ValueError):
        ClassicalEstimator(scale_range=(1.2, 2.0))
