"""The CNN's estimate refined by aligning the goal's part region (learning.part_alignment)."""
import math

import numpy as np
import pytest

from cnn_ibvs_ros.core.estimate import PART_FRAME, Estimate
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning.classical import default_intrinsics
from cnn_ibvs_ros.learning import part_alignment
from cnn_ibvs_ros.learning.geometric_augment import project_part_corners
from cnn_ibvs_ros.learning.part_alignment import (ALIGNED_SIGMA, LOW_CONTRAST, PartAlignedEstimator,
                                                  compose_motion, motion_from_warp,
                                                  outline_contrast, outline_shift, part_place,
                                                  part_turned, relative_motion, warp_from_motion)
from cnn_ibvs_ros.simulation.sim import PART_OUTLINE, add_camera_noise

GOAL = np.array([0.004, -0.006, 0.30, 0.3])      # camera in the part frame (m, rad)


def motions(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 4)) * [0.02, 0.02, 0.05, math.radians(30)]


def test_motion_and_pose_are_inverse():
    for m in motions(20):
        pose = compose_motion(GOAL, m)
        np.testing.assert_allclose(relative_motion(pose, GOAL), m, atol=1e-12)


def test_warp_and_motion_are_inverse():
    f = default_intrinsics()['fx']
    for m in motions(20, seed=1):
        np.testing.assert_allclose(motion_from_warp(warp_from_motion(m, GOAL[2], f), GOAL[2], f),
                                   m, atol=1e-9)


def test_the_warp_moves_the_part_top_as_the_camera_sees_it():
    """Against the projection the training labels use: the top face's corners seen from the
    goal and from the moved camera are related by the warp."""
    k = default_intrinsics()
    c = np.array([k['cx'], k['cy']])
    for m in motions(10, seed=2):
        goal_px, cur_px = (project_part_corners(p[None], k)[0][1::2]     # the top corners
                           for p in (GOAL, compose_motion(GOAL, m)))
        warp = warp_from_motion(m, GOAL[2], k['fx'])
        np.testing.assert_allclose((goal_px - c) @ warp[:, :2].T + warp[:, 2] + c, cur_px,
                                   atol=1e-6)


class StubCNN:
    """A part-relative 'CNN' that returns the poses it is given."""

    reference_frame = PART_FRAME
    min_confidence = 0.5

    def __init__(self):
        self.poses = []

    def estimate(self, image):
        pose, valid = self.poses.pop(0)
        return Estimate(np.asarray(pose, float), valid, 0.9 if valid else 0.1, PART_FRAME,
                        np.full(4, 1e-4), '' if valid else 'part not in view')

    estimate_goal = estimate


@pytest.fixture(scope='module')
def renders():
    """Goal and current renders of the nominal scene, and the current camera's true pose."""
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    sim = MH5Sim()
    try:
        images, truth = [], []
        for rel in (GOAL, compose_motion(GOAL, [0.002, -0.0015, 0.006, math.radians(2.0)])):
            sim.place(pose_from_part_relative(rel, sim.part_pose(), sim.block_top_z))
            images.append(sim.render().copy())
            truth.append(sim.part_relative_camera_pose())
        return images, truth
    finally:
        sim.close()


def _motion_error(estimate, goal, cur_true, goal_true):
    return relative_motion(estimate.pose, goal.pose) - relative_motion(cur_true, goal_true)


def test_alignment_recovers_the_motion_the_cnn_gets_wrong(renders):
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    cnn_error = np.array([0.003, -0.002, 0.012, math.radians(2.0)])   # typical CNN errors
    cnn.poses = [(goal_true, True), (cur_true + cnn_error, True), (cur_true + cnn_error, True)]
    goal = estimator.estimate_goal(goal_img)
    assert goal.valid
    for _ in range(2):      # from the CNN's motion, then from the tracked warp
        estimate = estimator.estimate(cur_img)
        assert estimator.last_stats['aligned'] and estimator.last_stats['inliers'] > 0.9
        # what the servo acts on: r_c - r*, the motion from the goal
        error = _motion_error(estimate, goal, cur_true, goal_true)
        assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
        assert abs(math.degrees(error[3])) < 0.3, error
        assert estimate.valid and estimate.frame == PART_FRAME


def test_the_arms_height_decides_z(renders):
    """Given the arm's height change since the goal, a registration that changes the standoff
    otherwise does not count, the coarse stage's z is replaced by the arm's, and a coarse
    estimate further off than COARSE_HEIGHT_SIGMAS of its z variance goes out invalid."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    true_change = cur_true[2] - goal_true[2]
    cnn_error = np.array([0.001, -0.001, 0.012, math.radians(1.0)])      # sigma_z 10 mm
    cnn = StubCNN()
    cnn.poses = [(goal_true, True)] + [(cur_true + cnn_error, True)] * 3
    estimator = PartAlignedEstimator(cnn)
    goal = estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(cur_img, true_change)       # the arm agrees: aligned,
    assert estimate.valid and estimator.last_stats['aligned']   # and z is the arm's
    assert estimate.pose[2] == pytest.approx(goal.pose[2] + true_change, abs=1e-12)
    assert np.all(np.abs(_motion_error(estimate, goal, cur_true, goal_true)[:2]) < 0.5e-3)
    estimator._track = None
    estimate = estimator.estimate(cur_img, true_change + 0.008)   # the arm says 8 mm more
    assert not estimator.last_stats['aligned']                # the part's true scale refused
    assert estimate.pose[2] == pytest.approx(goal.pose[2] + true_change + 0.008)
    estimator.max_height_error = 0.0                          # off: the arm is not used
    estimate = estimator.estimate(cur_img, true_change + 0.008)
    assert estimator.last_stats['aligned']
    cnn.poses = [(cur_true + [0.0, 0.0, 0.07, 0.0], True)]    # 7 sigmas off the arm's
    estimator.max_height_error, estimator._track = 0.005, None
    estimate = estimator.estimate(cur_img, true_change)
    assert not estimate.valid and "off the arm's" in estimate.reason, estimate.reason


PLACE = np.array([0.45, -0.12, 2.5])      # where the part lies in the arm's base (x, y, yaw)


def _in_base(camera_in_part, place=PLACE):
    """The camera's 4-DOF pose in the arm's base, for a part at ``place``."""
    c, s = math.cos(place[2]), math.sin(place[2])
    x, y = place[:2] + np.array([[c, -s], [s, c]]) @ np.asarray(camera_in_part[:2])
    return np.array([x, y, 0.062 + camera_in_part[2], wrap_angle(place[2] + camera_in_part[3])])


def test_the_parts_place_in_the_base_and_how_far_its_outline_moves():
    for camera in motions(5, seed=4) + GOAL:
        np.testing.assert_allclose(part_place(_in_base(camera), camera), PLACE, atol=1e-12)
    assert outline_shift(PLACE, PLACE + [0.003, -0.004, 0.0]) == pytest.approx(0.005)
    turn = math.radians(1.0)         # about the part's origin: its furthest corner moves most
    radius = np.max(np.linalg.norm(PART_OUTLINE, axis=1))
    assert outline_shift(PLACE, PLACE + [0, 0, turn]) == pytest.approx(2 * radius * math.sin(turn / 2))


@pytest.mark.parametrize('max_part_shift', [0.003, 0.0], ids=['checked', 'off'])
def test_a_tracked_frame_that_moves_the_part_in_the_base_is_acquired_afresh(renders,
                                                                         max_part_shift):
    """The part lies still: a tracked registration that puts it 5 mm from where the lock's
    acquisition put it in the arm's base has slid, and the frame is acquired afresh."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    cnn.poses = [(goal_true, True)] + [(cur_true, True)] * 5
    estimator = PartAlignedEstimator(cnn, max_part_shift=max_part_shift)
    estimator.estimate_goal(goal_img)
    arm = _in_base(cur_true)
    assert estimator.estimate(cur_img, arm_pose=arm).valid
    assert estimator.last_stats['aligned'] and not estimator.last_stats.get('tracked')
    estimate = estimator.estimate(cur_img, arm_pose=arm)         # the part where it was
    assert estimate.valid and estimator.last_stats['tracked']
    assert estimator.last_stats.get('part_shift', 0.0) < 0.5e-3
    moved = arm + [0.005, 0.0, 0.0, 0.0]     # the arm moved 5 mm, the image did not: slid
    estimate = estimator.estimate(cur_img, arm_pose=moved)
    assert estimate.valid and estimator.last_stats['aligned']
    assert estimator.last_stats['tracked'] == (not max_part_shift)
    if max_part_shift:
        assert estimator.last_stats['slid']
        assert estimator.last_stats['part_shift'] == pytest.approx(0.005, abs=0.5e-3)
        estimate = estimator.estimate(cur_img, arm_pose=moved)   # the new acquisition's place
        assert estimate.valid and estimator.last_stats['tracked']
    with pytest.raises(ValueError):
        PartAlignedEstimator(cnn, max_part_shift=-0.001)


def test_the_images_may_disagree_with_the_arms_height_more_the_further_aside(renders,
                                                                           monkeypatch):
    """max_height_error grows by HEIGHT_ERROR_GROWTH of the camera's distance aside from the
    goal's view for an acquired registration checked as one not bound to the CNN: with the arm
    7 mm off the images' standoff, a view 2.5 mm aside is refused (5.5 mm allowed) and one
    25 mm aside counts (10 mm), its z the arm's, x and y the images'; with the unbound check
    made impossible (101 % of the outline) it is refused, while where the arm agrees it counts."""
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    (goal_img, near_img), (goal_true, near_true) = renders
    sim = MH5Sim()
    try:
        sim.place(pose_from_part_relative(compose_motion(goal_true, [0.02, -0.015, 0.01, 0.1]),
                                          sim.part_pose(), sim.block_top_z))
        far_img, far_true = sim.render().copy(), sim.part_relative_camera_pose()
    finally:
        sim.close()
    assert part_alignment.HEIGHT_ERROR_GROWTH == pytest.approx(0.2)
    cnn = StubCNN()
    cnn.poses = [(goal_true, True), (near_true, True)] + [(far_true, True)] * 3
    estimator = PartAlignedEstimator(cnn)
    goal = estimator.estimate_goal(goal_img)
    for image, truth, counts in ((near_img, near_true, False), (far_img, far_true, True)):
        estimator._track = None
        change = truth[2] - goal_true[2] + 0.007
        estimate = estimator.estimate(image, change)
        assert estimator.last_stats['aligned'] == counts, estimator.last_stats
        assert estimate.pose[2] == pytest.approx(goal.pose[2] + change, abs=1e-12)
    assert np.all(np.abs(_motion_error(estimate, goal, far_true, goal_true)[:2]) < 0.5e-3)
    monkeypatch.setattr(part_alignment, 'UNBOUND_MARGIN', 0.36)     # (101 % of the outline)
    for extra, counts in ((0.007, False), (0.0, True)):
        estimator._track = None
        estimator.estimate(far_img, far_true[2] - goal_true[2] + extra)
        assert estimator.last_stats['aligned'] == counts, (extra, estimator.last_stats)


def test_the_goal_is_refined_by_the_part_outline(renders):
    """The CNN's goal pose, typically wrong by mm, comes back fitted to the part's outline."""
    (goal_img, _), (goal_true, _) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    cnn.poses = [(goal_true + [-0.002, 0.003, -0.015, math.radians(-2.5)], True)]
    goal = estimator.estimate_goal(goal_img)
    assert goal.valid and estimator.last_stats['goal_outline']
    assert estimator.goal_contrast == outline_contrast(goal_img, goal.pose, default_intrinsics())
    assert estimator.goal_contrast > LOW_CONTRAST         # (the nominal light: ~41)
    error = goal.pose - goal_true       # (z: ~0.02 mm, the CNN's 15 mm; ~2 mm with the
    assert np.all(np.abs(error[:3]) < 0.5e-3), error    # outline at one height for all sides)
    assert abs(math.degrees(error[3])) < 0.3, error
    np.testing.assert_allclose(goal.variances, ALIGNED_SIGMA ** 2)
    cnn.poses = [(goal_true + [0.0, 0.0, 0.0, math.radians(90.0)], True)]  # outline misses
    goal = estimator.estimate_goal(goal_img)
    assert goal.valid and estimator._goal is None              # the CNN's goal, no alignment
    assert not estimator.last_stats['goal_outline']            # (what evaluate counts)
    assert estimator.goal_contrast is None                     # (nothing measured it)
    np.testing.assert_allclose(goal.pose, goal_true + [0.0, 0.0, 0.0, math.radians(90.0)])


def test_outline_contrast_is_the_parts_step_across_its_outline(renders):
    """Grey levels between the two sides of the outline: a tenth of every step gives a tenth
    of it, a flat image none, sensor noise little; another image size is the same camera
    resized."""
    (goal_img, _), (goal_true, _) = renders
    k = default_intrinsics()
    full = outline_contrast(goal_img, goal_true, k)
    assert full > 2 * LOW_CONTRAST                             # (40 in the nominal light)
    mean = goal_img.mean(axis=(0, 1))
    dim = np.clip(mean + 0.1 * (goal_img - mean), 0, 255).round().astype(np.uint8)
    assert outline_contrast(dim, goal_true, k) == pytest.approx(0.1 * full, abs=1.0)
    assert outline_contrast(np.full_like(goal_img, 128), goal_true, k) == 0.0
    # Sensor noise (std 8) adds little: the colours are blurred first (3.8 and 8.1 here;
    # unblurred, the same frames read 9.2 and 12.4).
    rng = np.random.default_rng(0)
    flat = add_camera_noise(np.full_like(goal_img, 128), rng, 8.0)
    assert outline_contrast(flat, goal_true, k) < 0.5 * LOW_CONTRAST
    noisy = add_camera_noise(dim, rng, 8.0)
    assert outline_contrast(noisy, goal_true, k) < LOW_CONTRAST
    import cv2
    half = cv2.resize(goal_img, (goal_img.shape[1] // 2, goal_img.shape[0] // 2),
                      interpolation=cv2.INTER_AREA)
    assert outline_contrast(half, goal_true, k) == pytest.approx(full, rel=0.3)


def test_a_goal_the_cnn_sees_end_for_end_is_turned_back_by_the_outline(renders):
    """The CNN's flips (heading half a turn off, x and y mirrored through the part's centre):
    the outline fitted from the turned pose too, the better fit wins, and the goal (and the
    part on /tf with it) comes back the right way round."""
    (goal_img, _), (goal_true, _) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    flipped = part_turned(goal_true + [0.001, -0.001, 0.008, math.radians(1.5)])
    np.testing.assert_allclose(part_turned(part_turned(goal_true)), goal_true, atol=1e-12)
    cnn.poses = [(flipped, True)]
    goal = estimator.estimate_goal(goal_img)
    assert estimator.last_stats['goal_outline']
    error = goal.pose - goal_true
    assert np.all(np.abs(error[:3]) < 0.5e-3) and abs(math.degrees(error[3])) < 0.3, error


def test_the_cnn_decides_validity_and_disagreement_keeps_its_estimate(renders):
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn, max_correction=(0.001, 0.001, 0.001, 0.01))
    far = cur_true + [0.012, 0.0, 0.0, 0.0]
    cnn.poses = [(goal_true, True), (far, True), (cur_true, False), (GOAL * 2, False)]
    estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(cur_img)          # alignment disagrees: the CNN's pose,
    assert not estimator.last_stats['aligned']      # where the part's outline does not fit
    np.testing.assert_array_equal(estimate.pose, far)
    assert not estimate.valid and "outline does not fit" in estimate.reason
    estimate = estimator.estimate(cur_img)          # invalid: passed on, not aligned
    assert not estimate.valid and estimate.reason == 'part not in view'
    assert not estimator.last_stats['aligned']
    goal_before = estimator._goal
    assert not estimator.estimate_goal(cur_img).valid   # a refused goal keeps the old one
    assert estimator._goal is goal_before and not estimator.last_stats['goal_outline']


def test_an_estimate_the_part_outline_does_not_fit_goes_out_invalid(renders, monkeypatch):
    """Every valid estimate is checked against the part's model: at a pose a quarter turn or
    49 mm off (a CNN gone wild in a new light) the outline misses the part's edges, and at
    the pose half a turn off it fits (the body's rectangle), but worse than turned back."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)           # no goal: the CNN's poses, checked
    wrong = {'a quarter turn': cur_true + [0.0, 0.0, 0.0, math.pi / 2],
             '49 mm in z': cur_true + [0.0, 0.0, 0.049, 0.0],
             '10 mm in x and y': cur_true + [0.01, 0.01, 0.0, 0.0],
             'half a turn': part_turned(cur_true)}
    cnn.poses = [(cur_true, True)] + [(pose, True) for pose in wrong.values()]
    assert estimator.estimate(cur_img).valid
    assert estimator.last_stats['pose_outline'] > 0.95
    for name, pose in wrong.items():
        estimate = estimator.estimate(cur_img)
        assert not estimate.valid, name
        assert "outline does not fit" in estimate.reason, (name, estimate.reason)
        np.testing.assert_array_equal(estimate.pose, pose)
    assert 'turned end for end' in estimate.reason      # (the half turn's: it fits 80 %)
    assert estimator.last_stats['pose_outline'] > 0.65
    # A tracked frame refused by the check ends the lock, and is not counted as aligned.
    cnn.poses = [(goal_true, True), (cur_true, True), (cur_true, True)]
    estimator.estimate_goal(goal_img)
    assert estimator.estimate(cur_img).valid and estimator._track is not None
    monkeypatch.setattr(part_alignment, 'on_edge', lambda points, *_: np.zeros(len(points), bool))
    estimate = estimator.estimate(cur_img)      # (as if the frame had no edge at the outline)
    assert not estimate.valid and estimator._track is None
    assert not estimator.last_stats['aligned']
    with pytest.raises(ValueError, match='min_pose_outline'):
        PartAlignedEstimator(cnn, min_pose_outline=1.0)


def test_a_track_outlives_a_wild_cnn_but_not_an_invalid_one(renders, monkeypatch):
    """Once locked, the part's edges are followed frame to frame at full resolution: a CNN
    gone wild (a new light) no longer breaks the lock, but an invalid CNN still ends it."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    wild = cur_true + WILD
    cnn.poses = [(goal_true, True), (cur_true, True), (wild, True), (cur_true, False),
                 (cur_true, True)]
    goal = estimator.estimate_goal(goal_img)
    estimator.estimate(cur_img)                     # acquired from the CNN's pose
    assert estimator.last_stats['aligned']
    calls = []
    real_register = part_alignment.register

    def spy(points, normals, pyramid, warp, *settle):
        calls.append([level[0] for level in pyramid])       # the levels' reduction factors
        return real_register(points, normals, pyramid, warp, *settle)

    monkeypatch.setattr(part_alignment, 'register', spy)
    estimate = estimator.estimate(cur_img)          # tracked, the wild CNN ignored
    # Full resolution, once, then the refinement of the pose that goes out (there too).
    assert estimator.last_stats['aligned'] and calls == [[1], [1]]
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    calls.clear()
    estimate = estimator.estimate(cur_img)          # invalid: passed on, nothing registered
    assert not estimate.valid and not estimator.last_stats['aligned'] and not calls
    estimate = estimator.estimate(cur_img)          # the lock ended: acquired afresh
    assert estimator.last_stats['aligned'] and calls[0] == [2, 1]   # coarse to fine first
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error


class StubCropStage(StubCNN):
    """A coarse stage that can also check a known pose (as the crop stage): records the
    poses it was asked about and answers with the validity it is given."""

    def __init__(self):
        super().__init__()
        self.near_valid, self.asked = [], []

    def estimate_near(self, image, pose):
        self.asked.append(np.array(pose))
        valid = self.near_valid.pop(0)
        return Estimate(np.asarray(pose, float), valid, 0.95 if valid else 0.2, PART_FRAME,
                        np.full(4, 1e-4), '' if valid else 'crop: part not in view')


def test_a_tracked_frame_is_checked_at_the_predicted_pose_alone(renders):
    """With a coarse stage that checks a known pose, tracking runs no first network: the
    crop stage looks at the predicted pose (while the registration runs beside it) and its
    validity decides; invalid ends the lock."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    coarse = StubCropStage()
    estimator = PartAlignedEstimator(coarse)
    coarse.poses = [(goal_true, True), (cur_true, True), (cur_true, True)]
    coarse.near_valid = [True, False]
    goal = estimator.estimate_goal(goal_img)
    estimator.estimate(cur_img)                      # acquired: the coarse estimate, no check
    assert estimator.last_stats['aligned'] and not coarse.asked and len(coarse.poses) == 1
    predicted = compose_motion(goal.pose, motion_from_warp(
        estimator._predicted_warp(), goal.pose[2], estimator.intrinsics['fx']))
    estimate = estimator.estimate(cur_img)           # tracked: checked where it was predicted
    assert estimate.valid and estimator.last_stats['aligned'] and estimate.confidence == 0.95
    assert len(coarse.poses) == 1 and len(coarse.asked) == 1     # the first stage not run
    np.testing.assert_allclose(coarse.asked[0], predicted)
    np.testing.assert_allclose(coarse.asked[0], estimate.pose, atol=1e-3)
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    estimate = estimator.estimate(cur_img)           # the check says no: invalid, lock ended
    assert not estimate.valid and estimate.reason == 'crop: part not in view'
    assert estimator._track is None and len(coarse.poses) == 1
    estimate = estimator.estimate(cur_img)           # acquired afresh from the coarse stage
    assert estimator.last_stats['aligned'] and not coarse.poses


def test_a_lost_track_is_acquired_again(renders):
    """A track that no longer fits (here: a start 15 px off) falls back to the acquisition."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    cnn.poses = [(goal_true, True), (cur_true, True), (cur_true, True)]
    goal = estimator.estimate_goal(goal_img)
    estimator.estimate(cur_img)
    warp = estimator._track[1].copy()
    warp[:, 2] += [15.0, -10.0]
    estimator._track = (None, warp)
    estimate = estimator.estimate(cur_img)
    assert estimator.last_stats['aligned'] and estimator.last_stats['inliers'] > 0.9
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error


WILD = np.array([0.015, -0.01, 0.05, math.radians(25.0)])   # a CNN beyond max_correction


def _locked_then(renders, *poses):
    """A fine stage on a StubCNN, its goal set and the current render aligned from the CNN's
    true pose; the CNN then says the valid ``poses`` -> (estimator, goal estimate)."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    cnn.poses = [(goal_true, True), (cur_true, True)] + [(pose, True) for pose in poses]
    goal = estimator.estimate_goal(goal_img)
    assert estimator.estimate(cur_img).valid and estimator._last_good is not None
    return estimator, goal


def test_a_lost_track_is_found_again_where_it_was_checked_last_whatever_the_cnn_says(renders):
    """The lock lost while the CNN is wild (a new light: beyond max_correction, and its own
    pose refused by the outline check): acquired again from the last warp that passed the
    check, the arm's last view of the part, not bound to the CNN."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    wild = cur_true + WILD
    estimator, goal = _locked_then(renders, wild, wild)
    estimator._track = None                          # the lock lost
    estimate = estimator.estimate(cur_img)
    assert estimate.valid and estimator.last_stats['aligned']
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    estimator._track, estimator.min_pose_outline = None, 0.0   # without the check: the CNN's
    estimate = estimator.estimate(cur_img)
    assert not estimator.last_stats['aligned']
    np.testing.assert_array_equal(estimate.pose, wild)


@pytest.mark.parametrize('fits', [(0.72, 0.3), (0.86, 0.88)])
def test_a_registration_not_bound_to_the_cnn_must_fit_the_outline_better(renders, monkeypatch,
                                                                          fits):
    """An acquisition that agrees with the CNN counts at min_pose_outline, and where the part
    turned end for end fits up to TURNED_MARGIN better; one found from the last checked warp,
    not bound to the CNN (here: the CNN wild), needs UNBOUND_MARGIN more (false locks a few mm
    off in z still have 67-78 % of the outline on an edge), and must fit no worse than the part
    turned end for end (nothing else vouches for its heading: a registration half a turn off
    fitted 0.81 against 0.85 turned)."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    wild = cur_true + WILD
    estimator, _ = _locked_then(renders, cur_true, wild)
    monkeypatch.setattr(PartAlignedEstimator, '_outline_fits', lambda self, *_: fits)
    fraction, turned = fits
    assert (0.65 < fraction < 0.65 + part_alignment.UNBOUND_MARGIN
            or turned - part_alignment.TURNED_MARGIN < fraction < turned)
    estimator._track = None
    estimate = estimator.estimate(cur_img)           # bound to the CNN: 72 % will do
    assert estimate.valid and estimator.last_stats['aligned']
    estimator._track = None
    estimate = estimator.estimate(cur_img)           # from the last warp alone: it will not
    assert not estimator.last_stats['aligned']       # (the CNN's own pose goes out instead)
    np.testing.assert_array_equal(estimate.pose, wild)


@pytest.mark.parametrize('turned_fit, counts', [(0.92, False), (0.85, True)])
def test_a_registration_not_bound_to_the_cnn_must_beat_the_part_turned_and_registered(
        renders, monkeypatch, turned_fit, counts):
    """A registration not bound to the CNN (from the last checked warp, the CNN wild) counts
    only where the part turned end for end at its place, registered there itself, fits less
    of its outline (a dim part under sensor noise: the turned outline left where it was fitted
    0.05 worse than the turned part registered, and a lock half a turn off passed); one bound
    to the CNN is not asked.  Here the outline fits 90 % near the true heading, and
    ``turned_fit`` near the heading half a turn off."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    wild = cur_true + WILD
    estimator, goal = _locked_then(renders, cur_true, wild)

    def fits(self, image, pose, level=None):
        near_truth = abs(wrap_angle(pose[3] - cur_true[3])) < math.pi / 2
        return (0.9 if near_truth else turned_fit), 0.5
    monkeypatch.setattr(PartAlignedEstimator, '_outline_fits', fits)
    estimator._track = None
    assert estimator.estimate(cur_img).valid and estimator.last_stats['aligned']   # bound
    estimator._track = None
    estimate = estimator.estimate(cur_img)           # from the last warp alone
    assert estimator.last_stats['aligned'] is counts
    if counts:
        error = _motion_error(estimate, goal, cur_true, goal_true)
        assert np.all(np.abs(error[:2]) < 0.5e-3), error
    else:
        np.testing.assert_array_equal(estimate.pose, wild)


def test_a_lock_lost_where_the_coarse_stage_refuses_is_found_where_the_part_was_seen(renders):
    """The lock lost while the coarse stage refuses the frame (a new light: the crop stage's
    crop centred centimetres off): the search from the last warp that passed the outline check
    (the arm has moved on since: 9 px), not bound to the coarse stage, and the crop stage's
    own check at the pose found decides; where it says no the frame stays refused, and with
    no such check (a plain CNN) nothing is searched."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    coarse = StubCropStage()
    estimator = PartAlignedEstimator(coarse)
    coarse.poses = [(goal_true, True), (cur_true, True), (cur_true, False), (cur_true, False)]
    coarse.near_valid = [True, False]
    goal = estimator.estimate_goal(goal_img)
    assert estimator.estimate(cur_img).valid and estimator._last_good is not None
    estimator._track = None                          # the lock lost
    estimator._last_good = estimator._last_good + [[0.0, 0.0, 7.0], [0.0, 0.0, -5.5]]
    estimate = estimator.estimate(cur_img)
    assert estimate.valid and estimator.last_stats['recovered'] and estimate.confidence == 0.95
    found = estimator._warp_pose(estimator._track[1])
    np.testing.assert_allclose(coarse.asked[-1], found)   # checked where it was found
    np.testing.assert_allclose(estimate.pose, found, atol=3e-4)   # (out refined: a fraction of a px)
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    estimator._track = None
    estimate = estimator.estimate(cur_img)           # the crop stage says no there
    assert not estimate.valid and estimate.reason == 'part not in view'
    assert estimator._track is None and not estimator.last_stats['aligned']
    cnn = StubCNN()                                  # a plain CNN: its refusal stands
    estimator = PartAlignedEstimator(cnn)
    cnn.poses = [(goal_true, True), (cur_true, True), (cur_true, False)]
    estimator.estimate_goal(goal_img)
    assert estimator.estimate(cur_img).valid
    estimator._track = None
    assert not estimator.estimate(cur_img).valid and not estimator.last_stats['aligned']


def test_a_cnn_centimetres_off_in_z_is_found_by_the_wide_search(renders):
    """Nothing near the CNN passes the outline check and the part was not seen before (a new
    light: the CNN 80 mm off in z, beyond max_correction): the wide search around the CNN's
    motion, on its own thread while frames go on refused, finds the part; the next frame is
    registered from there, and the crop stage's check at the pose found decides.  A plain
    CNN (no such check) leaves its own pose, refused by the outline check.  (max_correction
    30 mm in z here: with the default 60 mm, OpenCV 4.6's gradients let the registration
    bound to this CNN lock 39 mm off in z with 71 % of the outline on an edge, which counts
    where no arm height is given; docs/learning.md, "The arm's height".)"""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    wild = cur_true + [0.006, -0.004, 0.08, math.radians(4.0)]
    coarse = StubCropStage()
    bound = (0.02, 0.02, 0.03, math.radians(15.0))
    estimator = PartAlignedEstimator(coarse, max_correction=bound)
    coarse.poses = [(goal_true, True), (wild, True), (wild, True)]
    coarse.near_valid = [True]
    goal = estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(cur_img)       # refused while the search runs beside
    assert not estimate.valid and estimator._wide is not None
    estimator._wide.result()
    estimate = estimator.estimate(cur_img)       # its warp, registered on this frame
    assert estimate.valid and estimator.last_stats['recovered'], estimator.last_stats
    assert estimator._wide is None
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn, max_correction=bound)
    cnn.poses = [(goal_true, True), (wild, True)]
    estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(cur_img)
    assert not estimate.valid and "outline does not fit" in estimate.reason


class ScanningCropStage(StubCropStage):
    """A coarse stage that can also scan the whole image at a standoff (as the crop stage):
    records the standoffs and answers with the estimates it is given."""

    def __init__(self):
        super().__init__()
        self.scans, self.scanned = [], []

    def scan(self, image, depth):
        self.scanned.append(depth)
        return [Estimate(np.asarray(pose, float), True, 0.99, PART_FRAME, np.full(4, 1e-4))
                for pose in self.scans.pop(0)]


def test_a_part_the_coarse_stage_misplaces_is_found_by_its_scan_at_the_arms_standoff(renders):
    """The coarse stage refuses a frame that shows the part (a new light: the first network
    centimetres off, so the crop shows no part) and the part was not seen before: with the
    arm's height known, the search thread scans the whole image at the arm's standoff and
    searches around what the scan finds (its z replaced by the arm's), not bound to the
    coarse stage; the next frame is registered from there and the crop stage's check there
    decides.  A scan that finds only what fails the outline check leaves the frame refused,
    and without the arm's height nothing is scanned."""
    (goal_img, cur_img), (goal_true, cur_true) = renders
    change = cur_true[2] - goal_true[2]
    coarse = ScanningCropStage()
    estimator = PartAlignedEstimator(coarse)
    refused = cur_true + [0.03, -0.02, 0.0, 0.0]
    coarse.poses = [(goal_true, True)] + [(refused, False)] * 5
    coarse.scans = [[cur_true + [0.025, 0.02, 0.0, 0.0],          # beside the part: fails
                     cur_true + [0.003, -0.002, 0.015, math.radians(3.0)]], [refused]]
    coarse.near_valid = [True]
    goal = estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(cur_img, change)      # refused while the search runs beside
    assert not estimate.valid and estimator._wide is not None
    estimator._wide.result()
    estimate = estimator.estimate(cur_img, change)      # its warp, registered on this frame
    assert estimate.valid and estimator.last_stats['recovered'], estimator.last_stats
    assert coarse.scanned == [pytest.approx(goal.pose[2] + change)]
    np.testing.assert_allclose(coarse.asked[-1], estimate.pose, atol=1e-3)   # checked there
    error = _motion_error(estimate, goal, cur_true, goal_true)
    assert np.all(np.abs(error[:2]) < 0.5e-3) and abs(error[2]) < 1.5e-3, error
    estimator._track = estimator._last_good = None      # lost; the scan finds only the wrong
    assert not estimator.estimate(cur_img, change).valid
    estimator._wide.result()
    assert not estimator.estimate(cur_img, change).valid and not estimator.last_stats['aligned']
    assert estimator._wide is None and len(coarse.scanned) == 2
    estimator._wide = None
    assert not estimator.estimate(cur_img).valid        # the arm's height unknown: no scan
    assert estimator._wide is None and len(coarse.scanned) == 2


def test_the_fine_stage_follows_z_where_the_part_is_square_to_the_pixels():
    """The goal taught with the part's edges square to the pixel grid, the part then moved
    and turned (part_moved, seed 17, trial 15): from the goal down by 1, 2 and 3 mm, the fine
    stage's z follows the camera, to 1 mm.  Without the simulator's anti-aliasing
    (msaa_samples 0) those edges jump from pixel to pixel, and its z stuck within 0.3 mm of
    the goal's over those 3 mm (2.8 mm wrong at the end): the arm stopped 3.3 mm off
    (docs/benchmarks.md, fifteenth round)."""
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    goal_rel = np.array([-0.00056, -0.00013, 0.33625, 0.00798])
    sim = MH5Sim()
    try:
        sim.place(pose_from_part_relative(goal_rel, sim.part_pose(), sim.block_top_z))
        goal_img, goal_true = sim.render().copy(), sim.part_relative_camera_pose()
        sim.set_part_pose(0.37643, -0.01323, 2.88893)
        frames = []
        for dz in (0.0, -0.001, -0.002, -0.003):
            sim.place(pose_from_part_relative(goal_true + [0.0, 0.0, dz, 0.0], sim.part_pose(),
                                              sim.block_top_z))
            frames.append((sim.render().copy(), sim.part_relative_camera_pose()))
    finally:
        sim.close()
    read = []
    for image, truth in frames:        # each frame acquired afresh, from a CNN 2 mm off in z
        cnn = StubCNN()
        estimator = PartAlignedEstimator(cnn)
        cnn.poses = [(goal_true, True), (truth + [0.001, -0.001, 0.002, 0.01], True)]
        goal = estimator.estimate_goal(goal_img)
        estimate = estimator.estimate(image)
        assert estimate.valid and estimator.last_stats['aligned']
        read.append(relative_motion(estimate.pose, goal.pose)[2] - (truth[2] - goal_true[2]))
    # (the shadow, on other sides of the part now, biases every frame alike: read[0])
    assert np.all(np.abs(np.array(read[1:]) - read[0]) < 1e-3), np.round(np.array(read) * 1e3, 2)


@pytest.mark.parametrize('height_change', [None, 0.01], ids=['no arm', 'arm height'])
def test_frames_without_the_part_stay_refused_after_a_lock(height_change):
    """The shipped models, locked on the part, then the lock lost: garbage frames (noise,
    black, white, flat colours, gradients) and the platform without the part stay invalid
    through the search where the part was last seen and, with the arm's height known,
    through the crop stage's scan of the whole frame and the searches from what it found."""
    from cnn_ibvs_ros.learning.checkpoint import load_estimator
    from cnn_ibvs_ros.learning.crop_stage import load_crop_stage
    from cnn_ibvs_ros.learning.dataset_collect import synthetic_garbage
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    estimator = PartAlignedEstimator(load_crop_stage(load_estimator(None, device='cpu'), None,
                                                     device='cpu'))
    sim = MH5Sim()
    try:
        for rel in (GOAL, compose_motion(GOAL, [0.004, -0.003, 0.01, 0.05])):
            sim.place(pose_from_part_relative(rel, sim.part_pose(), sim.block_top_z))
            image = sim.render().copy()
            if rel is GOAL:
                assert estimator.estimate_goal(image).valid
        sim.remove_part()
        frames = [sim.render().copy()] + list(synthetic_garbage(10, (480, 360),
                                                                np.random.default_rng(0)))
    finally:
        sim.close()
    for frame in frames:
        assert estimator.estimate(image, height_change).valid
        assert estimator.last_stats['aligned']
        estimator._track = None                      # the lock lost
        assert not estimator.estimate(frame, height_change).valid
        if height_change is not None:                # the searches' outcome, on this frame
            assert estimator._wide is not None
            estimator._wide.result()
            assert not estimator.estimate(frame, height_change).valid
        assert estimator._track is None and not estimator.last_stats['aligned']


def test_a_base_frame_model_is_refused():
    cnn = StubCNN()
    cnn.reference_frame = 'base_link'
    with pytest.raises(ValueError, match='part-relative'):
        PartAlignedEstimator(cnn)


def test_bench_align_reports_both_stages():
    """``cnn_ibvs bench-align`` on two nominal pairs: the fine stage counts and beats the CNN."""
    from cnn_ibvs_ros.tools.bench_align import measure
    offset = np.array([0.003, 0.003, 0.008, math.radians(3.0)])
    result = measure(['nominal'], trials=2, seed=3, offset=offset, progress=False)['nominal']
    assert result['pairs'] == 2 and result['counted'] == 2
    assert max(result['aligned_error']['max'][:2]) < 0.5          # mm
    assert result['aligned_error']['median'][2] < result['cnn_error']['median'][2]


@pytest.mark.parametrize('min_fit_margin', [0.1, 0.0], ids=['checked', 'off'])
def test_a_frame_whose_edges_fit_two_places_goes_out_invalid(renders, min_fit_margin):
    """Where the frame shows the part's edges at two places 5 mm apart (two views of it
    blended), the acquisition from the CNN's pose at one of them finds both, each with about as
    many of the goal's points on an edge, and the frame goes out invalid, saying so; the frame
    of one view, from the same CNN pose, has no such rival; with min_fit_margin 0 the blend
    goes out valid, at one of the two places."""
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    (goal_img, cur_img), (goal_true, cur_true) = renders
    sim = MH5Sim()
    try:
        sim.place(pose_from_part_relative(compose_motion(cur_true, [0.0, 0.005, 0.0, 0.0]),
                                          sim.part_pose(), sim.block_top_z))
        aside_img, aside = sim.render().copy(), sim.part_relative_camera_pose()
    finally:
        sim.close()
    blend = ((cur_img.astype(np.uint16) + aside_img) // 2).astype(np.uint8)
    cnn = StubCNN()
    cnn.poses = [(goal_true, True)] + [(aside, True)] * 2
    estimator = PartAlignedEstimator(cnn, min_fit_margin=min_fit_margin)
    estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(aside_img)
    assert estimate.valid and estimator.last_stats['aligned']
    assert estimator.last_stats['fit_margin'] > 0.3, estimator.last_stats
    estimator._track = None
    estimate = estimator.estimate(blend)
    assert estimator.last_stats['fit_margin'] < 0.1, estimator.last_stats
    if min_fit_margin:
        assert not estimate.valid and estimator.last_stats['ambiguous']
        assert 'another place' in estimate.reason and estimator._track is None
    else:
        assert estimate.valid and estimator.last_stats['aligned']
        assert min(np.abs(estimate.pose[1] - [cur_true[1], aside[1]])) < 1e-3
    with pytest.raises(ValueError, match='min_fit_margin'):
        PartAlignedEstimator(cnn, min_fit_margin=1.0)


def test_the_pose_that_goes_out_is_refined_away_from_the_grooves_shadows(monkeypatch):
    """Under new lights the edges of the shadows in the top face's grooves move, and the goal's
    points on them turn the fit: the pose that goes out is refined with them weighing
    INTERIOR_WEIGHT (8 lights: 0.16 deg mean |Rz| error, 0.37 at most, without; 0.08 and 0.16
    with); the track keeps the fit of every point, and a refinement that would move a point by
    more than REFINE_PX is not taken; interior_weight 1 refines nothing, above 1 is refused."""
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    sim = MH5Sim()
    try:
        sim.place(pose_from_part_relative(GOAL, sim.part_pose(), sim.block_top_z))
        goal_img, goal_true = sim.render().copy(), sim.part_relative_camera_pose()
        rel = compose_motion(GOAL, [0.001, -0.001, 0.003, math.radians(1.0)])
        lit = []
        for seed in range(8):
            sim.reset_scene()
            sim.change_scene(np.random.default_rng(seed), True, (0, 0), 'eval')
            sim.place(pose_from_part_relative(rel, sim.part_pose(), sim.block_top_z))
            lit.append((sim.render().copy(), sim.part_relative_camera_pose()))
    finally:
        sim.close()
    errors = {True: [], False: []}
    for refine in errors:
        for cur_img, cur_true in lit:
            cnn = StubCNN()
            estimator = PartAlignedEstimator(cnn, interior_weight=0.25 if refine else 1.0)
            cnn.poses = [(goal_true, True), (cur_true, True)]
            goal = estimator.estimate_goal(goal_img)
            estimate = estimator.estimate(cur_img)
            assert estimate.valid and estimator.last_stats['aligned']
            error = _motion_error(estimate, goal, cur_true, goal_true)
            errors[refine].append(abs(math.degrees(wrap_angle(error[3]))))
            found = estimator._warp_pose(estimator._track[1])     # (the plain fit)
            if refine:
                assert 0.0 < estimator.last_stats['refined_px'] <= part_alignment.REFINE_PX
                assert not np.allclose(estimate.pose, found)
            else:       # (interior_weight 1: no refinement)
                assert 'refined_px' not in estimator.last_stats
                np.testing.assert_allclose(estimate.pose, found)
    assert max(errors[False]) > 0.3 and max(errors[True]) < 0.2, errors
    assert np.mean(errors[True]) < 0.6 * np.mean(errors[False]), errors
    # A refinement that would move the points 2 px is not taken: the fit of every point goes out.
    real_register = part_alignment.register

    def far(points, normals, pyramid, warp, *settle):
        result = real_register(points, normals, pyramid, warp, *settle)
        if len(settle) == 3 and result is not None:     # (the refinement: with the prior)
            result = (result[0] + [[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]],) + result[1:]
        return result

    monkeypatch.setattr(part_alignment, 'register', far)
    cnn = StubCNN()
    estimator = PartAlignedEstimator(cnn)
    cnn.poses = [(goal_true, True), (lit[3][1], True)]
    estimator.estimate_goal(goal_img)
    estimate = estimator.estimate(lit[3][0])
    assert estimate.valid and estimator.last_stats['refined_px'] > part_alignment.REFINE_PX
    np.testing.assert_allclose(estimate.pose, estimator._warp_pose(estimator._track[1]))
    with pytest.raises(ValueError, match='interior_weight'):
        PartAlignedEstimator(cnn, interior_weight=1.5)
