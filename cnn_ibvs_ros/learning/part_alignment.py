"""The CNN's estimate refined by registering the part's edges in the goal and current images.

The network is good to a few millimetres from anywhere in its range, but no better: the part
is ~27 px wide at its 160x120 input, so z (the part's apparent size) is the weakest axis.
:class:`PartAlignedEstimator` keeps the CNN as the coarse stage and for validity, and adds a
fine stage at full resolution, on edges (where they are, not their contrast or polarity, so a
new light or colour changes little; :mod:`~cnn_ibvs_ros.learning.edge_registration`):

- Goal: the part's outline (:data:`~cnn_ibvs_ros.simulation.sim.PART_OUTLINE`, its top face)
  is fitted to the goal image's edges from the CNN's goal pose.  That refines the goal pose,
  and the fitted outline (plus ``pad_px``) is where the goal's edge points are taken: the
  part's outline and its own features, not the platform or the shadows around it.
- Each frame: those points are registered onto the current image by a 2-D similarity.
  Looking straight down at the part's top face, a 4-DOF camera motion is a 2-D similarity of
  the image (scale = depth ratio, rotation = Rz, shift = x, y at the goal's depth), so the
  warp is the motion m of the current camera from the goal camera, and the estimate is the
  goal pose composed with m: e = r_c - r* is then m, measured on the part itself.
- Acquiring (no lock yet, or the lock lost): from where the part's outline fits the current
  image from the CNN's pose, from the CNN's motion, and from the best poses of a chamfer
  search around that motion; the first start searched coarse to fine, every start at full
  resolution alone (a wide search can lock onto the part's shadow or base, a few % larger);
  the registration with the most of the goal's points on an edge wins, if it agrees with the
  CNN within ``max_correction`` (what the CNN's own errors can explain) and passes the outline
  check below.  Also from the last warp that passed the check, not bound to the CNN: where
  the lock was lost while the CNN went wild, the part is still near where it was last seen.
- Tracking (locked): from the last two warps' motion continued, at full resolution only and
  in a few passes (a third of the acquisition's cost), and no longer bound to the CNN, which
  may go wild in a new light while the part's edges are still followed; the lock holds while
  its inlier fraction stays within ``TRACK_INLIER_DROP`` of the acquisition's.  With a coarse
  stage that can check a known pose (``estimate_near``: the crop stage of
  :mod:`~cnn_ibvs_ros.learning.crop_stage`), a tracked frame is checked by it alone, at the
  pose the track predicts (a frame's motion from the tracked one, well inside the crop's
  margin), on the calling thread while a helper thread registers: the first network does not
  run, and the frame costs the longer of the two rather than their sum.

An alignment counts only when at least ``min_inliers`` of the goal's points lie on an edge
(within 1 px); otherwise the CNN's estimate goes out unchanged.  The coarse stage's validity
decides validity either way: an invalid frame goes out invalid and ends the lock.

Recovering: where nothing near the CNN passes the outline check below (the coarse stage
refuses the frame, or it is centimetres off: both seen under new lights), the search is not
bound to the CNN: around the last warp that passed the check (where the arm last saw the
part: it stopped there when its estimates were refused), then on a thread of its own while
the frames go on refused: with the arm's height known, around what the coarse stage's scan of
the whole frame at the arm's standoff finds (``scan``: the crop stage), and with a coarse pose,
over a wide grid around it (scales 0.6-1.6, shifts of +-48 px).  What it finds counts only
after the outline check and the coarse stage's own check at the pose found
(``estimate_near``), as a tracked frame does; a coarse stage without such a check (a plain
CNN) is never searched beyond.

Last, every estimate that would go out valid is verified against the part's model: its
outline, projected at the estimated pose, must lie on the frame's edges (``min_pose_outline``
of its points within 1 px of one, and no worse than the part turned end for end by more than
``TURNED_MARGIN``; for a registration not bound to the CNN ``UNBOUND_MARGIN`` more, since false
locks a few mm off in z still fit 0.67-0.78, no worse than turned at all, and better than the
part turned end for end and registered there itself).  A new light can
send the CNN wild and the registration with it, onto the part turned half or a quarter turn or
onto a scale 16 % off, where the goal's points still find edges enough; the part's outline does
not (it fits at the truth).
Such a frame goes out invalid, saying why, and ends the lock: the arm does not move on it.

The arm's height: given the change of the camera's height since the goal image from the arm's
own kinematics (``height_change``; the part rests on the platform it was taught on, so that is
the change of the standoff), z is known, the axis the images see worst: every valid estimate's
z is the arm's (the goal's plus the change), and the images must agree with it.  A
registration whose z differs from it by more than ``max_height_error`` does not count, tracked
or acquired: a false lock a few per cent off in scale, which the outline check hardly sees,
never forms.  Far aside from the goal's view what the goal image did not show (side faces,
steps, shadows) biases the images' scale, so an acquired registration may differ by
:data:`HEIGHT_ERROR_GROWTH` of that distance more, if it passes the outline check as one not
bound to the CNN.  The coarse stage's z is replaced by the arm's before the searches start
from it, and a coarse estimate further off the arm's than :data:`COARSE_HEIGHT_SIGMAS` of its
own z variance goes out invalid: it has not seen the part (under a new light the coarse stages
can be confidently centimetres off in z, x, y and heading at once).

One place only: an acquisition (or a recovery) tries several starts, and where another of its
registrations that agrees with the arm's height fits the goal's points (:data:`RIVAL_PX` or
more away) within ``min_fit_margin`` as well as the one that passed the outline check, the
frame goes out invalid: in a dim part under sensor noise a third to a half of the points find
an edge wherever they are put, the true place fits ~0.6 and so does a place 6 mm aside where a
seam of the platform and a groove of the part stand in for the part's faint sides, and the
outline check passes both.  (A place that every start finds is not seen so.)

The part lies still: given the camera's pose in the arm's base (``arm_pose``, the arm's
kinematics), each acquisition tells where the part lies in the base (:func:`part_place`), and a
tracked frame whose registration puts the part's outline further than ``max_part_shift`` from
there (:func:`outline_shift`) has slid along an edge of the part or the platform: it does not
count, and the frame is acquired afresh.  (A lock acquired wrong slides undetected.)

The heading: the edges of the grooves in the part's top face are those of the shadows in them,
which move with the light's direction relative to the part and turn the fit a few tenths of a
degree.  Everything that decides (the registrations, the checks, the track, the part's place)
uses every goal point alike; only the pose that goes out is refined, by one more registration
from the accepted warp in which the points inside the top face weigh ``interior_weight``, and
only where that moves no point by more than :data:`REFINE_PX` (weighed so inside the fit, the
outline check would measure what the fit was made to match, and a dim false place got through).
"""
import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from cnn_ibvs_ros.core.estimate import PART_FRAME, Estimate
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.core.realtime import set_background_policy
from cnn_ibvs_ros.learning.classical import default_intrinsics, fit_similarity, scale_intrinsics
from cnn_ibvs_ros.learning.edge_registration import (
    LEVELS, MAX_SETTLE, SETTLED_PX, TRACK_LEVELS, TRACK_SETTLE, TRACK_SETTLED_PX,
    chamfer_starts, edge_points, gradient_pyramid, on_edge,
    orientation_distances, register)
from cnn_ibvs_ros.learning.geometric_augment import project_part_points
from cnn_ibvs_ros.simulation.sim import (
    BLOCK_HEIGHT, PART_OUTLINE, PART_OUTLINE_HEIGHTS, PART_OUTLINE_Z)

# Points on the part's plane (m, heading frame) through which motions and warps are converted.
_PLANE_POINTS = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03], [0.0, 0.0]])


def _sample_outline(corners, heights, spacing):
    """Points every ~``spacing`` along the closed counter-clockwise polygon ``corners`` (side
    i, from corner i to i + 1, at height ``heights[i]``) and their outward normals, (P, 3)."""
    points, normals = [], []
    for start, edge, z in zip(corners, np.roll(corners, -1, axis=0) - corners, heights):
        length = float(np.linalg.norm(edge))
        n = max(int(length / spacing), 1)
        along = start + ((np.arange(n) + 0.5) / n)[:, None] * edge
        points.append(np.hstack([along, np.full((n, 1), z)]))
        normals.append(np.repeat([[edge[1] / length, -edge[0] / length, 0.0]], n, axis=0))
    return np.vstack(points), np.vstack(normals)


# The part's outline, sampled once: the goal's and each frame's outline fit project it.
_OUTLINE_POINTS, _OUTLINE_NORMALS = _sample_outline(PART_OUTLINE, PART_OUTLINE_HEIGHTS, 0.0005)
# The outline check of every valid estimate (PartAlignedEstimator.checked): every this many
# of the outline's points (~1.5 mm apart), and the most by which the outline turned end for end
# may fit better than the estimate's.
CHECK_EVERY, TURNED_MARGIN = 3, 0.05
# How much more of the outline must fit (above min_pose_outline) where a registration is not
# bound to the CNN (the searches where the part was last seen and the wide one; one that only
# HEIGHT_ERROR_GROWTH lets agree with the arm's height is checked so too): along
# approaches under new lights (seed 17, 50 + 50), 4 of 230 right acquisitions (3 mm / 3 deg)
# fitted less than 0.8, and 9 of the 12 wrong ones (most 5-10 mm off in z) 0.67-0.78.
UNBOUND_MARGIN = 0.15
# A coarse estimate further off the arm's height than this many sigmas of its own z variance is
# invalid (the crop stage: sigma 5 mm, 30 mm; its z errors on evaluate's renders: p95 14 mm).
COARSE_HEIGHT_SIGMAS = 6.0
# An acquired registration may differ from the arm's standoff by more than max_height_error,
# by this much more per m of the camera's distance aside from the goal's view, if it passes the
# outline check as one not bound to the CNN: seen from 20-37 mm aside under a new light, what
# the goal image did not show (side faces, steps, shadows) biased the registration's scale by
# 5-9 mm at 0.3 m (its x, y and Rz within 1.7 mm and 0.7 deg); at the goal's view a false
# lock (most 5-10 mm off in z) is refused as before, and false locks a quarter turn off in a dim
# part (66-77 %) fail the stricter check.
HEIGHT_ERROR_GROWTH = 0.2
# A registration's rival puts the goal's points this far (px) or more from where it does: nearer
# ones are the same fit (3 px is ~2 mm at 0.3 m).
RIVAL_PX = 3.0
# Expected error of an aligned estimate (m, m, m, rad): its published variances.
ALIGNED_SIGMA = np.array([0.3e-3, 0.3e-3, 1.0e-3, math.radians(0.2)])
# Largest drop of the inlier fraction from the last acquisition that a tracked frame may show
# (a track that drifts onto a wrong branch loses inliers; the acquisition then starts afresh).
TRACK_INLIER_DROP = 0.1
# The acquisition's search at full resolution alone (radii, px; most extra passes).
FINE_RADII, FINE_SETTLE = (4.0, 3.0, 2.0, 1.5), 12
# The refinement of an aligned estimate's pose (PartAlignedEstimator._refined_warp): the goal's
# points further than OUTLINE_BAND_PX from the part's fitted outline (the grooves and steps in
# its top face, whose edges are those of the shadows in them and move with the light) weigh
# interior_weight (by default INTERIOR_WEIGHT); at full resolution, searched REFINE_RADII px
# wide; kept where it moves no point by more than REFINE_PX.
OUTLINE_BAND_PX, INTERIOR_WEIGHT, REFINE_PX, REFINE_RADII = 4.0, 0.25, 1.0, (1.5,)
# The chamfer search around the CNN's motion: rotations (rad), scales (the CNN's z is its
# weakest axis: 12 % is ~35 mm at 0.3 m), shifts (px), points scored, starts kept; the margin
# (px) of the image searched around the starts.
_SHIFTS = np.arange(-12.0, 12.5, 4.0)
SEARCH_GRID = (np.radians(np.arange(-10.0, 10.5, 2.5)), np.arange(0.88, 1.125, 0.04),
               np.stack(np.meshgrid(_SHIFTS, _SHIFTS), -1).reshape(-1, 2), 100, 2)
SEARCH_MARGIN = 32
# The wide search where nothing near the CNN passes the outline check and the part was not
# seen before (under a new light the CNN can be 10 cm off in z): rotations, scales, shifts,
# points, starts kept around the CNN's motion, and the margin searched (px).
_WIDE_SHIFTS = np.arange(-48.0, 48.5, 8.0)
WIDE_GRID = (np.radians(np.arange(-15.0, 15.5, 5.0)), np.arange(0.6, 1.65, 0.1),
             np.stack(np.meshgrid(_WIDE_SHIFTS, _WIDE_SHIFTS), -1).reshape(-1, 2), 100, 3)
WIDE_MARGIN = 96


def _rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def relative_motion(pose, goal_pose):
    """Part-frame poses -> (4,) motion of ``pose`` from ``goal_pose`` in the goal's heading
    frame (x = the goal image's up, y = left; z up; rz)."""
    d = _rotation(-goal_pose[3]) @ (np.asarray(pose[:2], float) - goal_pose[:2])
    return np.array([d[0], d[1], pose[2] - goal_pose[2], wrap_angle(pose[3] - goal_pose[3])])


def part_turned(pose):
    """The camera's pose in the frame of the part turned end for end about its origin (the
    same image: x, y -> -x, -y, heading + pi)."""
    return np.array([-pose[0], -pose[1], pose[2], wrap_angle(pose[3] + math.pi)])


def compose_motion(goal_pose, motion):
    """Inverse of :func:`relative_motion`: the part-frame pose reached by ``motion``."""
    xy = np.asarray(goal_pose[:2], float) + _rotation(goal_pose[3]) @ motion[:2]
    return np.array([xy[0], xy[1], goal_pose[2] + motion[2], wrap_angle(goal_pose[3] + motion[3])])


def part_place(camera_in_base, camera_in_part):
    """Where the part lies in the arm's base, (x, y, yaw), given the camera's 4-DOF pose in
    the base (the arm's kinematics) and in the part's frame (an estimate)."""
    yaw = wrap_angle(camera_in_base[3] - camera_in_part[3])
    xy = np.asarray(camera_in_base[:2], float) - _rotation(yaw) @ np.asarray(camera_in_part[:2])
    return np.array([xy[0], xy[1], yaw])


def outline_shift(place, other):
    """The furthest (m) any point of the part's outline lies from itself between two of its
    places (:func:`part_place`)."""
    moved = [PART_OUTLINE @ _rotation(p[2]).T + p[:2] for p in (place, other)]
    return float(np.max(np.linalg.norm(moved[1] - moved[0], axis=1)))


def _project(h, depth, f):      # heading-frame offsets (N, 2) at ``depth`` -> centred pixels
    return f / depth * np.stack([-h[:, 1], -h[:, 0]], axis=1)


def _back_project(p, depth, f):
    return depth / f * np.stack([-p[:, 1], -p[:, 0]], axis=1)


def warp_from_motion(motion, goal_depth, f):
    """2x3 similarity taking the goal image's centred pixels to the current image's, for a
    camera ``motion`` (as :func:`relative_motion`) over a plane ``goal_depth`` below the goal."""
    h = _PLANE_POINTS
    moved = (_rotation(-motion[3]) @ (h - motion[:2]).T).T
    return fit_similarity(_project(h, goal_depth, f), _project(moved, goal_depth + motion[2], f))


def motion_from_warp(warp, goal_depth, f):
    """Inverse of :func:`warp_from_motion`."""
    scale = math.hypot(warp[0, 0], warp[1, 0])
    depth = goal_depth / scale
    goal_px = _project(_PLANE_POINTS, goal_depth, f)
    seen = _back_project(goal_px @ warp[:, :2].T + warp[:, 2], depth, f)
    rigid = fit_similarity(_PLANE_POINTS, seen)          # seen = R(-rz) (h - m)
    rz = -math.atan2(rigid[1, 0], rigid[0, 0])
    m_xy = -(_rotation(rz) @ rigid[:, 2])
    return np.array([m_xy[0], m_xy[1], depth - goal_depth, wrap_angle(rz)])


class PartAlignedEstimator:
    """A part-relative CNN estimator (``estimate`` / ``estimate_goal``) refined by alignment.

    cnn: a :class:`~cnn_ibvs_ros.learning.checkpoint.PoseEstimator` of a part-relative model.
    intrinsics: fx, fy, cx, cy, width, height of the camera (default: the simulator's; other
        image sizes are the same camera resized).  Rectified images, square pixels (fx is
        used for both axes).
    min_inliers: least fraction (0..1) of the goal's edge points within 1 px of an edge for
        an alignment that counts.
    min_outline_inliers: the same for the fit of the part's outline that refines the goal:
        on rendered pairs, right fits had >= 0.91 (1st percentile of 278), wrong ones (a
        turned outline on the part's other edges) mostly 0.2-0.7.  (A fit on a current frame
        is only a start and counts from ``min_inliers``: the goal's points must fit after it.)
    max_correction: largest difference (m, m, m, rad) between an acquired alignment and the
        CNN's estimate that counts (the CNN's errors: a few mm in x, y, ~1-5 cm in z, degrees
        in rz); a tracked one is not compared.
    pad_px: margin (px) around the fitted outline where the goal's edge points are taken.
    min_points: fewest goal edge points to align with (fewer: the CNN alone).
    min_pose_outline: least fraction (0..1; 0 = no check) of the part's outline, projected at
        a valid estimate's pose, within 1 px of an edge of the frame; below it the estimate
        goes out invalid.  A registration not bound to the CNN (where the part was last seen,
        the wide search) must fit ``UNBOUND_MARGIN`` (0.15) more to count, and at least as
        well as the part turned end for end.  Along approaches in the scenarios' scenes (seed
        17, 50 each), estimates within 3 mm / 3 deg of the truth had >= 0.84 in the nominal
        scene and with the part moved, >= 0.74 in sensor noise, >= 0.86 among distractors,
        and under new lights 1 of 2603 had less than 0.65; of those 10 mm / 10 deg or more
        off, 13 of 15 had 0.35-0.64 (the other two were 10 mm off in z, which the outline
        hardly sees).
    max_height_error: largest difference (m) between a registration's change of standoff
        since the goal and the arm's ``height_change`` given to :meth:`estimate` that counts
        (an acquired one checked as not bound to the CNN: :data:`HEIGHT_ERROR_GROWTH` of the
        distance aside from the goal's view more; 0 = the arm's height is not used).
    max_part_shift: largest displacement (m) of the part's outline in the arm's base, between
        a lock's acquisition and a tracked frame given ``arm_pose``, that still counts as
        tracking (0 = off; the good tracked frames of seed 33's combined trial 23 moved it
        0.05-1.3 mm).
    min_fit_margin: least margin (fraction of the goal's points on an edge) by which a
        registration acquired afresh (or recovered) that passed the outline check must beat
        any other registration of the frame that agrees with the arm's height and lies
        :data:`RIVAL_PX` or more away; below it the frame goes out invalid (0 = off).  Near
        the goal's view in the scenarios' scenes (seeds 41 and 42, 1800 acquisitions), 4 of
        1745 right ones (1 mm, 0.5 deg) beat their rival by less than 0.1, 8 of the 11 false
        locks of a dim noisy scene (seed 42 combined 24, 6 mm off) and the one half a turn off
        by less.
    interior_weight: weight (0..1) of the goal's edge points inside the part's top face
        (further than :data:`OUTLINE_BAND_PX` from its fitted outline: the grooves and steps,
        whose edges are those of the shadows in them and move with the light) in the refinement
        of the pose that goes out (:meth:`_refined_warp`); 1 = no refinement.  Along 300
        approaches of 10 frames to the goal's view in the scenarios' scenes (seeds 41 and 42),
        0.25 took the median |Rz| error at the last frame from 0.10 to 0.07 deg under new lights
        (90th percentile 0.28 to 0.18) and from 0.11 to 0.08 with the part moved (0.30 to 0.15).
    Every other attribute (``device``, ``input_size``, ``min_confidence``...) is the CNN's.
    """

    def __init__(self, cnn, intrinsics=None, min_inliers=0.5, min_outline_inliers=0.9,
                 max_correction=(0.02, 0.02, 0.06, math.radians(15.0)), pad_px=3,
                 min_points=30, min_pose_outline=0.65, max_height_error=0.005,
                 max_part_shift=0.003, min_fit_margin=0.1, interior_weight=INTERIOR_WEIGHT):
        if cnn.reference_frame != PART_FRAME:
            raise ValueError(f"part alignment needs a part-relative model (frame '{PART_FRAME}'),"
                             f" got frame '{cnn.reference_frame}'")
        for name, value in (('min_inliers', min_inliers), ('min_outline_inliers', min_outline_inliers)):
            if not 0.0 < value < 1.0:
                raise ValueError(f'{name} must be in (0, 1), got {value}')
        for name, value in (('min_pose_outline', min_pose_outline),
                            ('min_fit_margin', min_fit_margin)):
            if not 0.0 <= value < 1.0:
                raise ValueError(f'{name} must be in [0, 1), got {value}')
        if not 0.0 <= interior_weight <= 1.0:
            raise ValueError(f'interior_weight must be in [0, 1], got {interior_weight}')
        for name, value in (('max_height_error', max_height_error),
                            ('max_part_shift', max_part_shift)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be >= 0 (m), got {value}')
        self.cnn = cnn
        self.intrinsics = dict(intrinsics) if intrinsics is not None else default_intrinsics()
        self.min_inliers = float(min_inliers)
        self.min_outline_inliers = float(min_outline_inliers)
        self.max_correction = np.asarray(max_correction, float)
        self.pad_px = int(pad_px)
        self.min_points = int(min_points)
        self.min_pose_outline = float(min_pose_outline)
        self.max_height_error = float(max_height_error)
        self.max_part_shift = float(max_part_shift)
        self.min_fit_margin = float(min_fit_margin)
        self.interior_weight = float(interior_weight)
        self._height = None     # this frame's height change from the arm (m), None: unknown
        self._arm = None        # this frame's camera pose in the arm's base, None: unknown
        self._place = None      # the part's place in the base at the lock's acquisition
        self._goal = None       # (CNN goal pose, edge points and normals (centred px), intrinsics)
        self._prior = None      # the goal's points' weights in the refinement, None: none
        self._track = None      # the last two accepted warps (centred px; the first may be None)
        self._acquired_inliers = 0.0    # the inlier fraction of the last acquisition
        self._last_good = None  # the warp of the last aligned estimate that passed the check
        self._pool = None       # the thread that registers a tracked frame beside the check
        self._searcher = None   # the thread of the wide search, and the search running there
        self._wide = None
        self.goal_contrast = None   # outline_contrast of the refined goal, None: no refined goal
        self.last_stats = {}

    def __getattr__(self, name):
        return getattr(self.cnn, name)

    @property
    def reference_frame(self):
        return PART_FRAME

    def _camera(self, shape):
        h, w = shape[:2]
        k = self.intrinsics
        return k if (w, h) == (k['width'], k['height']) else scale_intrinsics(k, w, h)

    @staticmethod
    def _outline(pose, k, every=1):
        """The part's outline seen from ``pose``: its points (every ~0.5 mm, or every
        ``every``-th of those) and their outward normals, centred pixels."""
        points, normals = _OUTLINE_POINTS[::every], _OUTLINE_NORMALS[::every]
        uv, tip = (project_part_points(p, np.asarray(pose)[None], k)[0]
                   for p in (points, points + 0.001 * normals))
        normals = tip - uv
        centre = np.array([k['cx'], k['cy']])
        return uv - centre, normals / np.linalg.norm(normals, axis=1, keepdims=True)

    def estimate_goal(self, image):
        """The CNN's goal estimate, refined by fitting the part's outline to the goal image's
        edges.  A valid one whose outline fits replaces the goal (edge points inside the
        fitted outline) and sets ``goal_contrast`` (:func:`outline_contrast` there); one that
        does not fit leaves no goal to align with (the CNN's goal goes out, ``goal_contrast``
        None); an invalid one leaves the previous goal as it was."""
        estimate = self.cnn.estimate_goal(image)
        self.last_stats = {'goal_outline': False}     # (True: the goal refined, points taken)
        if not estimate.valid:
            return estimate
        self._goal = self._track = self._last_good = self._wide = self.goal_contrast = None
        self._place = self._prior = None
        k = self._camera(image.shape)
        # From the CNN's pose and from the part turned end for end (the CNN's flips): the
        # outline with more of its points on an edge (the chamfer corner and the step tell).
        fits = [fit for fit in (self._fit_outline(image, pose, k, self.min_outline_inliers)
                                for pose in (estimate.pose, part_turned(estimate.pose)))
                if fit is not None]
        if not fits:
            return estimate
        goal_pose, seen, _ = max(fits, key=lambda fit: fit[2])
        centre = np.array([k['cx'], k['cy']])
        mask = np.zeros(image.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(seen + centre).astype(np.int32)], 255)
        mask = cv2.dilate(mask, np.ones((2 * self.pad_px + 1,) * 2, np.uint8))
        points, point_normals, _ = edge_points(image, mask)
        if len(points) < self.min_points:
            return estimate
        self._goal = (goal_pose, points - centre, point_normals, k)
        if self.interior_weight < 1.0:
            ring = seen.astype(np.float32)[:, None]
            self._prior = np.array([
                1.0 if abs(cv2.pointPolygonTest(ring, (float(x), float(y)), True))
                <= OUTLINE_BAND_PX else self.interior_weight for x, y in points - centre])
        self.goal_contrast = outline_contrast(image, goal_pose, k)
        self.last_stats['goal_outline'] = True
        return Estimate(goal_pose, True, estimate.confidence, PART_FRAME, ALIGNED_SIGMA ** 2)

    def _fit_outline(self, image, pose, k, min_inliers):
        """The part's outline fitted to ``image``'s edges from the CNN's ``pose``: (the pose
        it gives, the fitted outline in centred px, the fraction of its points on an edge), or
        None when fewer than ``min_inliers`` of them are or it disagrees with the CNN."""
        outline, normals = self._outline(pose, k)
        identity = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        fit = register(outline, normals, self._search_region(image, [outline], k), identity)
        if fit is None or fit[1] < min_inliers:
            return None
        warp = fit[0]
        motion = motion_from_warp(warp, pose[2] + BLOCK_HEIGHT - PART_OUTLINE_Z, k['fx'])
        if not self._agrees(motion, np.zeros(4)):        # (motion from the CNN's pose)
            return None
        return compose_motion(pose, motion), outline @ warp[:, :2].T + warp[:, 2], fit[1]

    def estimate(self, image, height_change=None, arm_pose=None):
        """The CNN's estimate, refined by alignment when one counts (``last_stats`` says),
        invalid where the part's outline does not fit the frame at its pose.
        ``height_change``: the camera's height now minus at the goal image (m), from the
        arm's kinematics, or None (unknown; also ignored with ``max_height_error`` 0 and
        without a goal the fine stage took); given, a valid estimate's z is the arm's.
        ``arm_pose``: the camera's 4-DOF pose in the arm's base at this frame (x, y, z, Rz;
        the arm's kinematics), or None (unknown; also ignored with ``max_part_shift`` 0);
        given, a tracked frame that puts the part further than ``max_part_shift`` from where
        the lock's acquisition put it in the base ends the lock and is acquired afresh."""
        t0 = time.perf_counter()
        self._height = (float(height_change) if height_change is not None
                        and self.max_height_error and self._goal is not None else None)
        self._arm = (np.asarray(arm_pose, float) if arm_pose is not None
                     and self.max_part_shift else None)
        estimate = self.checked(image, *self._estimate(image))
        if self._height is not None and estimate.valid:
            estimate = dataclasses.replace(estimate, pose=self._at_arm_z(estimate.pose))
        if self.last_stats['aligned']:          # (valid, aligned, checked)
            self._last_good, self._wide = self._track[1], None
            if not self.last_stats.get('tracked'):     # (acquired: where the part lies)
                self._place = (None if self._arm is None
                               else part_place(self._arm, estimate.pose))
            if self._prior is not None and 'refined_px' not in self.last_stats:
                warp, self.last_stats['refined_px'] = self._refined_warp(image, self._track[1])
                pose = self._warp_pose(warp)
                estimate = dataclasses.replace(
                    estimate, pose=pose if self._height is None else self._at_arm_z(pose))
        self.last_stats['seconds'] = time.perf_counter() - t0
        return estimate

    def _refined_warp(self, image, warp, level=None):
        """(The accepted ``warp`` refined with the goal's points inside the part's top face
        weighing ``interior_weight`` (the edges of the grooves' shadows move with the light
        and bias the heading), or ``warp`` itself where that moves a point by more than
        :data:`REFINE_PX` or finds too few edges; how far it moved the points, px, inf: too
        few edges).  Only the pose that goes out moves: the checks, the track and the lock's
        place keep ``warp``.  ``level``: a full-resolution level of :meth:`_search_region`
        around the goal's points at ``warp`` (the registration's own; None: computed here)."""
        _, points, normals, k = self._goal
        here = points @ warp[:, :2].T + warp[:, 2]
        if level is None:
            level = self._search_region(image, [here], k, ((1, REFINE_RADII),))[0]
        result = register(points, normals, [level[:4] + (REFINE_RADII,)], warp, TRACK_SETTLE,
                          TRACK_SETTLED_PX, self._prior)
        moved = (np.inf if result is None else
                 float(np.max(np.linalg.norm(points @ result[0][:, :2].T + result[0][:, 2] - here,
                                             axis=1))))
        return (warp if moved > REFINE_PX else result[0]), moved

    def _outline_fits(self, image, pose, level=None):
        """(fraction of the part's outline seen from ``pose`` within 1 px of an edge of
        ``image``, the same for the part turned end for end), on ``level`` (a full-resolution
        level of :meth:`_search_region` around the outline; None: computed here)."""
        k = self._camera(image.shape)
        outline, normals = self._outline(pose, k, CHECK_EVERY)
        turned, turned_normals = self._outline(part_turned(pose), k, CHECK_EVERY)
        if level is None:
            level = self._search_region(image, [outline], k, TRACK_LEVELS)[0]
        hits = on_edge(np.vstack([outline, turned]), np.vstack([normals, turned_normals]),
                       level)
        return float(hits[:len(outline)].mean()), float(hits[len(outline):].mean())

    def checked(self, image, estimate, fits=None):
        """``estimate`` of ``image``, or the same marked invalid (the lock ended) where it is
        valid but the part's outline at its pose has fewer than ``min_pose_outline`` of its
        points on an edge, or fits worse than the part turned end for end does (the pose half
        a turn off: most of the outline is the body's rectangle, which fits either way, so
        only the comparison tells).  ``fits``: :meth:`_outline_fits`, if measured already."""
        if not estimate.valid or not self.min_pose_outline:
            return estimate
        fits = fits or self._outline_fits(image, estimate.pose)
        fraction, turned = fits
        self.last_stats.update(pose_outline=fraction, turned_outline=turned)
        if self._fit_holds(fits):
            return estimate
        self._track = None
        self.last_stats['aligned'] = False
        why = (f'below {self.min_pose_outline:.0%}' if fraction < self.min_pose_outline else
               f'{turned:.0%} of it turned end for end')
        return dataclasses.replace(estimate, valid=False, reason=(
            f"the part's outline does not fit the image at the estimated pose ({fraction:.0%} "
            f"of it on an edge, {why})"))

    def _fit_holds(self, fits, unbound=False):
        """Whether outline ``fits`` (:meth:`_outline_fits`) pass the check; ``unbound`` (a
        registration not bound to the CNN): with ``UNBOUND_MARGIN`` more of the outline on an
        edge, and no worse than the part turned end for end (no ``TURNED_MARGIN``: nothing
        else vouches for its heading)."""
        fraction, turned = fits
        return (fraction >= self.min_pose_outline + (UNBOUND_MARGIN if unbound else 0.0)
                and fraction >= turned - (0.0 if unbound else TURNED_MARGIN))

    def _estimate(self, image):
        """:meth:`estimate` before the outline check: (estimate, its outline fits where the
        helper thread measured them, else None)."""
        stats = self.last_stats = {'aligned': False, 'inliers': 0.0}
        tracked = (self._track is not None and self._goal is not None
                   and self._camera(image.shape) == self._goal[3])
        near = getattr(self.cnn, 'estimate_near', None)
        best = None
        if tracked and near is not None:
            # A coarse stage that checks a known pose (the crop stage) looks only there: at
            # the predicted pose, while the registration runs beside it.
            predicted = self._warp_pose(self._predicted_warp())
            tracking = self._helper().submit(self._track_and_fit, image)
            check = near(image, predicted)
            best, pose, fits, refined = tracking.result()
            if best is not None:
                stats.update(inliers=best[1], rms_px=best[2])
                if not check.valid:
                    self._track = None
                    return check, None
                self._track = (self._track[1], best[0])
                stats.update(aligned=True, tracked=True)
                if refined is not None:     # (the checks have the plain pose's fits)
                    pose, stats['refined_px'] = self._warp_pose(refined[0]), refined[1]
                return (Estimate(pose, True, check.confidence, PART_FRAME, ALIGNED_SIGMA ** 2),
                        fits)
        estimate = self.cnn.estimate(image)
        if self._goal is None or self._camera(image.shape) != self._goal[3]:
            self._track = None     # (another size than the goal's: no alignment)
            return estimate, None
        estimate, coarse_pose = self._at_arm_height(estimate)
        if not estimate.valid:
            self._track = None
            return self._recover(image, near, coarse_pose) or (estimate, None)
        if tracked and near is None:
            best = self._track_frame(image)[0]
            stats['tracked'] = best is not None
        if best is None:
            best = self._acquire(image, estimate.pose)
            self._acquired_inliers = best[1] if best is not None else 0.0
            refused = self._refused_as_ambiguous(estimate, best)
            if refused is not None:
                return refused, None
            if self.min_pose_outline and not self._passes(best):
                recovered = self._recover(image, near, estimate.pose)
                if recovered is not None:
                    return recovered
        if best is not None:
            stats.update(inliers=best[1], rms_px=best[2])
        if best is None or best[1] < self.min_inliers:
            self._track = None
            return estimate, None
        self._track = (self._track[1] if self._track else None, best[0])
        stats['aligned'] = True
        return Estimate(self._warp_pose(best[0]), True, estimate.confidence, PART_FRAME,
                        ALIGNED_SIGMA ** 2), best[3]

    def _warp_pose(self, warp):
        """The camera's pose in the part's frame that a ``warp`` of the goal's points gives."""
        goal_pose, _, _, k = self._goal
        return compose_motion(goal_pose, motion_from_warp(warp, goal_pose[2], k['fx']))

    def _slid(self, warp):
        """Whether a tracked ``warp`` puts the part's outline further than ``max_part_shift``
        from where the lock's acquisition put it in the arm's base (the part lies still while
        the arm servos: the lock slid along an edge); False where the arm's pose is unknown at
        either."""
        if self._arm is None or self._place is None:
            return False
        shift = outline_shift(self._place, part_place(self._arm, self._warp_pose(warp)))
        slid = shift > self.max_part_shift
        self.last_stats.update(part_shift=shift, slid=slid)
        return slid

    def _at_arm_height(self, estimate):
        """(A valid coarse ``estimate`` with its z replaced by the arm's (the goal's plus the
        height change), None), or (the same marked invalid, its pose at the arm's height: the
        wide search may still start there) where it is more than :data:`COARSE_HEIGHT_SIGMAS`
        of its z variance off it; (``estimate``, None) where the arm's height is unknown."""
        if self._height is None or not estimate.valid:
            return estimate, None
        pose = self._at_arm_z(estimate.pose)
        off = float(estimate.pose[2]) - pose[2]
        sigma = math.sqrt(float(estimate.variances[2]))
        if math.isfinite(sigma) and sigma > 0.0 and abs(off) > COARSE_HEIGHT_SIGMAS * sigma:
            return dataclasses.replace(estimate, valid=False, reason=(
                f"the coarse stage's standoff is {1e3 * off:+.0f} mm off the arm's (more than "
                f'{COARSE_HEIGHT_SIGMAS:g} sigmas of {1e3 * sigma:.1f} mm): it has not seen '
                'the part')), pose
        return dataclasses.replace(estimate, pose=pose), None

    def _at_arm_z(self, pose):
        """``pose`` with z at the arm's height: the goal's plus the height change."""
        pose = np.array(pose, float)
        pose[2] = self._goal[0][2] + self._height
        return pose

    def _height_agrees(self, motion, aside=False):
        """Whether a registration's ``motion`` changes the standoff as the arm did: within
        ``max_height_error``, plus :data:`HEIGHT_ERROR_GROWTH` of the camera's distance aside
        from the goal's view (the motion's x, y) where ``aside``; True where the arm's height
        is unknown."""
        growth = HEIGHT_ERROR_GROWTH * math.hypot(motion[0], motion[1]) if aside else 0.0
        return self._height is None or abs(motion[2] - self._height) <= (
            self.max_height_error + growth)

    def _helper(self):
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='part_alignment')
        return self._pool

    def _track_and_fit(self, image):
        """On the helper thread: :meth:`_track_frame`, the pose it gives, that pose's
        outline fits and the refinement of the pose that goes out if the frame counts
        (:meth:`_refined_warp`, on the registration's own gradients; None with
        ``interior_weight`` 1); (None,) * 4 where it lost the track; no fits with the check off."""
        best, level = self._track_frame(image)
        if best is None:
            return None, None, None, None
        pose = self._warp_pose(best[0])
        refined = None if self._prior is None else self._refined_warp(image, best[0], level)
        return (best, pose, self._outline_fits(image, pose) if self.min_pose_outline else None,
                refined)

    def _track_frame(self, image):
        """Tracking: the registration from the last two warps' motion continued, not bound
        to the CNN (which may go wild in a new light while the part's own edges are followed
        frame to frame), and the full-resolution level it registered on; None (and the level)
        where it has fewer inliers than its acquisition allows or moves the part in the arm's
        base (:meth:`_slid`): a wrong branch, acquire again."""
        _, points, _, k = self._goal
        warp = self._predicted_warp()
        pyramid = self._search_region(image, [points @ warp[:, :2].T + warp[:, 2]], k,
                                      TRACK_LEVELS)
        best = self._best([(warp, pyramid, (TRACK_SETTLE, TRACK_SETTLED_PX), None)])
        if best is not None and (best[1] < max(self.min_inliers,
                                               self._acquired_inliers - TRACK_INLIER_DROP)
                                 or self._slid(best[0])):
            best = None
        return best, pyramid[-1]

    def _recover(self, image, near, cnn_pose=None):
        """Where nothing near the CNN passes the outline check (the coarse stage refused the
        frame, or it is centimetres off): the search not bound to the CNN, around the last
        warp that passed the check (where the arm last saw the part), then on a thread of its
        own (:meth:`_wide_search`) from the coarse stage's scan of the whole image at the arm's
        standoff (where the arm's height is known and the coarse stage scans: the crop stage)
        and around the CNN's ``cnn_pose`` (a valid one, or one refused for its standoff) over
        :data:`WIDE_GRID`.  What it finds must pass the outline check by ``UNBOUND_MARGIN``
        more, then the coarse stage's own check at the pose found (``near``: the crop stage),
        as a tracked frame does, and beat its rival by ``min_fit_margin``.  (estimate, its
        outline fits), (the estimate refused as ambiguous, None: :meth:`_refused_as_ambiguous`)
        or None (nothing passed, no stage to check with, or the outline check off)."""
        if near is None or not self.min_pose_outline:
            return None
        goal_pose, _, _, k = self._goal
        best = None
        if self._last_good is not None:
            best = self._search(image, [self._last_good], None)
        scans = self._height is not None and getattr(self.cnn, 'scan', None) is not None
        if not self._passes(best, unbound=True) and (cnn_pose is not None or scans):
            best = self._wide_search(image, None if cnn_pose is None else warp_from_motion(
                relative_motion(cnn_pose, goal_pose), goal_pose[2], k['fx']),
                self._at_arm_z(goal_pose)[2] if scans else None)
        if not self._passes(best, unbound=True):
            return None
        pose = self._warp_pose(best[0])
        check = near(image, pose)
        if not check.valid:
            return None
        refused = self._refused_as_ambiguous(check, best)
        if refused is not None:
            return refused, None
        self._track, self._acquired_inliers = (None, best[0]), best[1]
        self.last_stats.update(aligned=True, recovered=True, inliers=best[1], rms_px=best[2])
        return Estimate(pose, True, check.confidence, PART_FRAME, ALIGNED_SIGMA ** 2), best[3]

    def _wide_search(self, image, start, depth):
        """The searches of :meth:`_find` (around what the coarse stage's scan of this frame at
        standoff ``depth`` finds, and around ``start``, the CNN's warp) run on a thread of
        their own: they take several frames' time, and the frames go on meanwhile (refused:
        the arm stands still).  Started from this frame where none runs (the scan runs here:
        the networks stay on the calling thread); once they have found a registration that
        passes the check, the search from that warp on this frame (the part has not moved
        relative to the still camera), or None until then and where they found none.  (The
        searches filter by the arm's height of the frame at hand, the still arm's; what they
        found counts only after the search on this frame, filtered by this frame's.)"""
        if self._wide is None:
            if self._searcher is None:     # (at normal priority, under a real-time node)
                self._searcher = ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix='part_alignment_wide',
                    initializer=set_background_policy)
            scanned = [] if depth is None else [
                np.array([*found.pose[:2], depth, found.pose[3]])   # (the scan's standoff)
                for found in self.cnn.scan(image, depth)]
            self._wide = self._searcher.submit(self._find, np.array(image), start, scanned)
            return None
        if not self._wide.done():
            return None
        search, self._wide = self._wide, None
        found = search.result()
        return (self._search(image, [found[0]], None) if self._passes(found, unbound=True)
                else None)

    def _find(self, image, start, scanned):
        """On the search thread: the first registration not bound to the CNN that passes the
        outline check as an unbound one (what an unbound :meth:`_search` returns), searched
        as the acquisition does around each of the ``scanned`` poses (the coarse stage's
        scan, most confident first), then the wide search around ``start``; None where
        none passes (or no ``start``)."""
        goal_pose, _, _, k = self._goal
        for pose in scanned:
            best = self._search(image, [warp_from_motion(relative_motion(pose, goal_pose),
                                                         goal_pose[2], k['fx'])], None)
            if best is not None:
                return best
        return None if start is None else self._search(image, [start], None, (), True)

    def _passes(self, best, unbound=False):
        """Whether a registration (:meth:`_best`) counts and passed the outline check (as
        an ``unbound`` one, :meth:`_fit_holds`)."""
        return (best is not None and best[1] >= self.min_inliers and best[3] is not None
                and self._fit_holds(best[3], unbound))

    def _acquire(self, image, cnn_pose):
        """Acquiring (or the track lost): the alignment with the most inliers that agrees
        with the CNN, from where the part's outline fits from the CNN's pose (a start only:
        the goal's points must still fit after it, so min_inliers will do), from the CNN's
        motion, and from the chamfer search's best starts around it; with the outline check
        on, also from the last warp that passed it, not bound to the CNN (a CNN gone wild
        while the arm stood still), and the one with the most inliers that passes the check
        wins."""
        goal_pose, _, _, k = self._goal
        motion = relative_motion(cnn_pose, goal_pose)
        fit = self._fit_outline(image, cnn_pose, k, self.min_inliers)
        starts = [] if fit is None else [
            warp_from_motion(relative_motion(fit[0], goal_pose), goal_pose[2], k['fx'])]
        starts.append(warp_from_motion(motion, goal_pose[2], k['fx']))
        last = [self._last_good] if self._last_good is not None and self.min_pose_outline else []
        return self._search(image, starts, motion, last)

    def _search(self, image, starts, motion, unbound=(), wide=False):
        """The registration of the goal's points (:meth:`_best`) from ``starts`` and the
        chamfer search's best starts around the last of them (:data:`SEARCH_GRID`), each
        bound to the CNN's ``motion`` (None: not bound), and from the ``unbound`` warps;
        ``wide``: from the best starts of :data:`WIDE_GRID` alone, each coarse to fine."""
        _, points, normals, k = self._goal
        pyramid = self._search_region(
            image, [points @ w[:, :2].T + w[:, 2] for w in list(starts) + list(unbound)], k,
            LEVELS, WIDE_MARGIN if wide else SEARCH_MARGIN)
        factor, gx, gy, origin, _ = pyramid[0]
        found = chamfer_starts(points, normals, orientation_distances(gx, gy), factor, origin,
                               starts[-1], *(WIDE_GRID if wide else SEARCH_GRID))
        coarse = (MAX_SETTLE, SETTLED_PX)
        if wide:      # (the grid's steps, 8 px and 10 %, are beyond the fine search alone)
            return self._best([(w, pyramid, coarse, motion) for w in found],
                              (image, pyramid[-1]))
        starts = list(starts) + found
        # Coarse to fine from the first start (the outline's if it fitted, else the CNN's);
        # every start at full resolution alone: a wide search can lock onto the part's shadow
        # or base, a few % larger and offset, and from a start close enough the search at
        # full resolution stays on the part.
        fine = [pyramid[-1][:4] + (FINE_RADII,)]
        tries = [(starts[0], pyramid, coarse, motion)] + [
            (w, fine, (FINE_SETTLE, SETTLED_PX), motion) for w in starts] + [
            (w, fine, (FINE_SETTLE, SETTLED_PX), None) for w in unbound]
        return self._best(tries, (image, pyramid[-1]) if self.min_pose_outline else None)

    def _predicted_warp(self):
        """The next frame's warp while tracking: the last one moved as from the one before."""
        before, last = self._track
        if before is None:
            return last
        last3, before3 = (np.vstack([w, [0.0, 0.0, 1.0]]) for w in (last, before))
        return (last3 @ np.linalg.inv(before3) @ last3)[:2]

    def _best(self, tries, check=None):
        """Of the registrations of the goal's points ``tries`` ((start warp, pyramid, (most
        extra passes, settled px), the CNN's motion it must agree with, or None: not bound to
        it)), the one with the most inliers that agrees and, given ``check`` ((the image, its
        full-resolution level around the tries)), passes the outline check, as an unbound
        one where not bound (:meth:`_fit_holds`; else the bound one with the most; without
        ``check``, the one with the most): (warp, inliers, rms px, its outline fits or None,
        its rival or None), or None.  The rival, of one that passed the check: (the most
        inliers of a registration of the tries that agrees with the arm's height, bound to the
        CNN or not, and puts the goal's points :data:`RIVAL_PX` or more from where it does,
        0.0 where none; that distance, px)."""
        goal_pose, points, normals, k = self._goal
        found, placed = [], []     # (the latter: every one that agrees with the arm's height)
        for warp, pyramid, settle, cnn_motion in tries:
            result = register(points, normals, pyramid, warp, *settle)
            if result is None:
                continue
            motion = motion_from_warp(result[0], goal_pose[2], k['fx'])
            agrees = self._height_agrees(motion)
            aside = not agrees and check is not None and self._height_agrees(motion, aside=True)
            if agrees or aside:
                placed.append(result)
            if (agrees or aside) and (cnn_motion is None or self._agrees(motion, cnn_motion)):
                # (checked as one not bound to the CNN where only the bound aside admits it;
                # a tracked frame is not checked here: its scale must agree)
                unbound = check is not None and (cnn_motion is None or aside)
                found.append((result + (None, None), unbound))
        found.sort(key=lambda entry: -entry[0][1])
        if check is not None:
            image, level = check
            for i, ((warp, inliers, rms, _, _), unbound) in enumerate(found):
                if inliers < self.min_inliers:
                    break
                fits = self._outline_fits(image, self._warp_pose(warp), level)
                found[i] = ((warp, inliers, rms, fits, None), unbound)
                if self._fit_holds(fits, unbound) and not (
                        unbound and self._turned_fits_as_well(image, warp, fits[0])):
                    return warp, inliers, rms, fits, self._rival(warp, placed)
        return next((result for result, unbound in found if not unbound), None)

    def _rival(self, warp, registrations):
        """(The most inliers of ``registrations`` (:func:`register` results) that put the
        goal's points :data:`RIVAL_PX` or more from where ``warp`` does, 0.0 where none; the
        furthest of them at those inliers, px): another place that the frame's edges fit."""
        points = self._goal[1]
        here = points @ warp[:, :2].T + warp[:, 2]
        rival = (0.0, 0.0)
        for other, inliers, _ in registrations:
            apart = float(np.max(np.linalg.norm(points @ other[:, :2].T + other[:, 2] - here,
                                                axis=1)))
            if apart >= RIVAL_PX and (inliers, apart) > rival:
                rival = (inliers, apart)
        return rival

    def _refused_as_ambiguous(self, estimate, best):
        """``estimate`` marked invalid (the lock ended) where registration ``best``
        (:meth:`_best`) passed the outline check but beats its rival by less than
        ``min_fit_margin`` of the goal's points: the frame's edges fit another place about as
        well, and nothing in it tells which is the part's.  None where it is not so
        (``last_stats['fit_margin']``: its margin, where it has a rival measured)."""
        if best is None or best[4] is None:
            return None
        rival, apart = best[4]
        self.last_stats['fit_margin'] = margin = best[1] - rival
        if margin >= self.min_fit_margin or not self.min_fit_margin:
            return None
        self._track = None
        self.last_stats.update(aligned=False, ambiguous=True)
        return dataclasses.replace(estimate, valid=False, reason=(
            f"the frame's edges fit another place {apart:.0f} px away about as well "
            f"({rival:.0%} of the goal's points on an edge there, {best[1]:.0%} at the best; "
            f'min_fit_margin {self.min_fit_margin:.0%}): it cannot tell where the part is'))

    def _turned_fits_as_well(self, image, warp, fraction):
        """Whether the part turned end for end where registration ``warp`` puts it, itself
        registered there (coarse to fine), has at least ``fraction`` of its outline on an
        edge of ``image``: then nothing tells an unbound registration's heading (a dim part,
        sensor noise: the outline turned and left where it was can fit a little worse than
        the turned part does once registered)."""
        goal_pose, points, normals, k = self._goal
        turned = part_turned(self._warp_pose(warp))
        start = warp_from_motion(relative_motion(turned, goal_pose), goal_pose[2], k['fx'])
        pyramid = self._search_region(image, [points @ start[:, :2].T + start[:, 2]], k)
        result = register(points, normals, pyramid, start, MAX_SETTLE, SETTLED_PX)
        if result is None:
            return False
        return self._outline_fits(image, self._warp_pose(result[0]), pyramid[-1])[0] >= fraction

    def _agrees(self, motion, cnn_motion):
        """Whether an alignment's ``motion`` is within ``max_correction`` of the CNN's."""
        correction = np.abs(motion - cnn_motion)
        correction[3] = abs(wrap_angle(correction[3]))
        return bool(np.all(correction <= self.max_correction))

    @staticmethod
    def _search_region(image, point_sets, k, levels=LEVELS, margin=0):
        """The gradient pyramid (``levels``) of the part of ``image`` around ``point_sets``
        (centred px, plus the widest search or ``margin`` px)."""
        centre = np.array([k['cx'], k['cy']])
        points = np.vstack(point_sets) + centre
        margin = max(margin, max(f * max(r) for f, r in levels) + 4)
        lo, hi = _box_around(points, margin, image.shape)
        return gradient_pyramid(image[lo[1]:hi[1], lo[0]:hi[0]], lo - centre, levels)


def _box_around(points, margin, shape):
    """(lo, hi) int px corners (x, y) of the box around image ``points`` plus ``margin``,
    clipped to an image of ``shape`` and never empty."""
    h, w = shape[:2]
    lo = np.clip(np.floor(points.min(axis=0) - margin), 0, [w - 1, h - 1]).astype(int)
    hi = np.clip(np.ceil(points.max(axis=0) + margin), lo + 1, [w, h]).astype(int)
    return lo, hi


# How far inside and outside the outline (px) outline_contrast samples its two sides, and the
# contrast (grey levels) below which the servo runs missed a third of the time (above it 0.4 %).
CONTRAST_SIDE_PX, LOW_CONTRAST = 2.5, 10.0
# Blur (px) of the colours outline_contrast samples, the fine stage's: sensor noise of std 8
# added ~5 grey levels to a part of 5-15 unblurred, ~1 blurred (renders without noise: -2 %).
CONTRAST_BLUR_SIGMA = 1.0


def outline_contrast(image, pose, intrinsics):
    """How much the part stands out in ``image`` (RGB, its camera: ``intrinsics``) seen from
    part-frame ``pose``: the median over the outline's points of the largest colour channel's
    difference (grey levels) between :data:`CONTRAST_SIDE_PX` inside and outside the outline,
    on the image blurred by :data:`CONTRAST_BLUR_SIGMA` (so that sensor noise counts little).
    Along the scenarios' servo runs most misses had less than :data:`LOW_CONTRAST`."""
    k = dict(intrinsics)
    if (image.shape[1], image.shape[0]) != (k['width'], k['height']):
        k = scale_intrinsics(k, image.shape[1], image.shape[0])
    points, normals = PartAlignedEstimator._outline(pose, k, CHECK_EVERY)
    points = points + np.array([k['cx'], k['cy']])
    lo, hi = _box_around(points, CONTRAST_SIDE_PX + 4.0 * CONTRAST_BLUR_SIGMA + 2.0,   # (blur)
                         image.shape)
    colours = cv2.GaussianBlur(np.asarray(image)[lo[1]:hi[1], lo[0]:hi[0], :3].astype(np.float32),
                               (0, 0), CONTRAST_BLUR_SIGMA)
    points = points - lo

    def sample(at):
        at = at.astype(np.float32)
        return cv2.remap(colours, at[:, :1], at[:, 1:], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)[:, 0, :]
    step = CONTRAST_SIDE_PX * normals
    return float(np.median(np.abs(sample(points - step) - sample(points + step)).max(axis=1)))
