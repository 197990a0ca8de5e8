"""Geometric augmentation: a half turn and a zoom-in are the camera poses the labels say.

Checked against the simulator itself: the augmented image of one camera pose is compared
with a fresh render at the pose the augmentation claims.
"""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.learning.geometric_augment import (half_turn_images, half_turn_poses,
                                                      project_part_corners, zoom_factors,
                                                      zoom_image, zoom_poses)
from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig, pose_from_part_relative

START = np.array([0.006, -0.004, 0.27, 0.4])     # part-frame camera pose: x, y, z above the top, rz


@pytest.fixture(scope='module')
def sim():
    s = MH5Sim(SimConfig(width=240, height=180))
    yield s
    s.close()


def render_at(sim, part_pose):
    sim.place(pose_from_part_relative(part_pose, sim.part_pose(), sim.block_top_z))
    return sim.render().astype(float), sim.part_relative_camera_pose()


def test_a_half_turn_is_the_camera_turned_by_180_degrees(sim):
    image, pose = render_at(sim, START)
    turned_pose = half_turn_poses(pose[None])[0]
    expected, _ = render_at(sim, turned_pose)
    turned = half_turn_images(image[None])[0]
    assert np.abs(turned - expected).mean() < 2.0            # grey levels of 255
    assert np.abs(image - expected).mean() > 10.0            # the test can tell them apart


def test_a_zoom_in_is_the_camera_moved_down_its_axis(sim):
    image, pose = render_at(sim, START)
    factor = 1.12
    zoomed_pose = zoom_poses(pose[None], [factor])[0]
    assert zoomed_pose[2] == pytest.approx(pose[2] / factor) and np.allclose(zoomed_pose[[0, 1, 3]], pose[[0, 1, 3]])
    expected, _ = render_at(sim, zoomed_pose)
    zoomed = zoom_image(image.astype(np.uint8), factor, sim.intrinsics()).astype(float)
    error = np.abs(zoomed - expected).mean()
    assert error < 3.0
    assert np.abs(image - expected).mean() > 2.0 * error     # nearer than the unzoomed image


def test_projected_corners_agree_with_the_simulators_visibility(sim):
    rng = np.random.default_rng(0)
    bx, by, byaw = sim.block_xy_yaw
    render_at(sim, START)
    k = sim.intrinsics()
    seen = set()
    try:
        for _ in range(60):       # the part slid about under the still camera, some of it cut
            sim.set_part_pose(bx + rng.uniform(-0.12, 0.12), by + rng.uniform(-0.09, 0.09),
                              rng.uniform(-math.pi, math.pi))
            uv = project_part_corners(sim.part_relative_camera_pose()[None], k)[0]
            inside = bool(np.all((uv >= 0) & (uv <= [k['width'] - 1, k['height'] - 1])))
            assert inside == (sim.part_visibility() == 1.0)
            seen.add(inside)
    finally:
        sim.set_part_pose(bx, by, byaw)
    assert seen == {True, False}


def test_zoom_factors_never_cut_a_valid_part_nor_leave_the_range(sim):
    k = sim.intrinsics()
    near_edge = np.array([[0.0, 0.05, 0.24, 0.0], [0.0, 0.0, 0.30, 0.0], [0.0, 0.0, 0.235, 0.0]])
    factors = zoom_factors(near_edge, [True, True, True], k, z_min=0.23,
                           rng=np.random.default_rng(0), max_zoom=1.15)
    for pose, factor in zip(near_edge, factors):
        assert 1.0 <= factor <= 1.15 and pose[2] / factor >= 0.23 - 1e-12
        uv = project_part_corners(pose[None], k)[0]
        centre = np.array([k['cx'], k['cy']])
        zoomed = centre + factor * (uv - centre)
        assert np.all((zoomed >= 0) & (zoomed <= [k['width'] - 1, k['height'] - 1]))
    assert factors[1] > 1.0            # a central part is zoomed


def test_a_training_batch_mixes_the_variants_with_their_own_targets():
    from cnn_ibvs_ros.learning.training import geometric_batch

    class Encoder:
        @staticmethod
        def encode(poses):
            return np.asarray(poses)

    n = 64
    images = np.zeros((n, 4, 6, 3), np.uint8)
    images[:, 0, 0] = 10                                   # marks the top-left corner
    zoomed = images + 100
    poses = np.tile(START, (n, 1))
    zoomed_poses = zoom_poses(poses, np.full(n, 1.1))
    batch, targets = geometric_batch(Encoder, np.arange(n), images, zoomed, poses, zoomed_poses,
                                     np.random.default_rng(0))
    targets = targets.numpy()
    is_zoomed = batch.max(axis=(1, 2, 3)) >= 100
    is_turned = batch[:, -1, -1, 0] % 100 == 10             # the mark went to the far corner
    assert 10 < is_zoomed.sum() < n - 10 and 10 < is_turned.sum() < n - 10
    np.testing.assert_allclose(targets[:, 2], np.where(is_zoomed, START[2] / 1.1, START[2]), rtol=1e-6)
    np.testing.assert_allclose(np.cos(targets[:, 3]),
                               np.where(is_turned, -1.0, 1.0) * math.cos(START[3]), rtol=1e-5)
