"""The CNN's estimate refined by aligning the part in the goal image with the current image.

The network is good to a few millimetres from anywhere in its range, but no better: the part
is ~27 px wide at its 160x120 input, so z (the part's apparent size) is the weakest axis.
:class:`PartAlignedEstimator` keeps the CNN as the coarse stage and for validity, and adds a
fine stage at full resolution: the goal image's part region (where the CNN's goal pose puts
the part's bounding box) is aligned with the current image by ECC (OpenCV's
``findTransformECC``, enhanced correlation coefficient, on gradient magnitude so that a
change of the part's or platform's colour does not flip the edges), starting from the motion
the two CNN estimates imply, or from the last frame's alignment while it holds.  Looking
straight down at the part's top face, a 4-DOF camera motion is a 2-D similarity of the image
(scale = depth ratio, rotation = Rz, shift = x, y at the goal's depth), so the aligned warp
is the relative motion m of the current camera from the goal camera, and the estimate is the
goal's CNN pose composed with m: e = r_c - r* is then m, measured on the part itself.

An alignment counts only when its correlation is at least ``min_correlation`` and it agrees
with the CNN within ``max_correction`` (what the CNN's own errors can explain); otherwise the
CNN's estimate goes out unchanged.  The CNN's validity decides validity either way.
"""
import math
import time

import cv2
import numpy as np

from cnn_ibvs_ros.core.estimate import PART_FRAME, Estimate
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning.classical import default_intrinsics, fit_similarity, scale_intrinsics, to_grey
from cnn_ibvs_ros.learning.geometric_augment import project_part_corners

# Points on the part's plane (m, heading frame) through which motions and warps are converted.
_PLANE_POINTS = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03], [0.0, 0.0]])
# Expected error of an aligned estimate (m, m, m, rad): its published variances.
ALIGNED_SIGMA = np.array([0.3e-3, 0.3e-3, 1.0e-3, math.radians(0.2)])


def _rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def relative_motion(pose, goal_pose):
    """Part-frame poses -> (4,) motion of ``pose`` from ``goal_pose`` in the goal's heading
    frame (x = the goal image's up, y = left; z up; rz)."""
    d = _rotation(-goal_pose[3]) @ (np.asarray(pose[:2], float) - goal_pose[:2])
    return np.array([d[0], d[1], pose[2] - goal_pose[2], wrap_angle(pose[3] - goal_pose[3])])


def compose_motion(goal_pose, motion):
    """Inverse of :func:`relative_motion`: the part-frame pose reached by ``motion``."""
    xy = np.asarray(goal_pose[:2], float) + _rotation(goal_pose[3]) @ motion[:2]
    return np.array([xy[0], xy[1], goal_pose[2] + motion[2], wrap_angle(goal_pose[3] + motion[3])])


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


def edge_image(grey):
    """Gradient magnitude (float32) of a grey image: edges whatever their polarity."""
    g = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 1.0)
    return cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


class PartAlignedEstimator:
    """A part-relative CNN estimator (``estimate`` / ``estimate_goal``) refined by alignment.

    cnn: a :class:`~cnn_ibvs_ros.learning.checkpoint.PoseEstimator` of a part-relative model.
    intrinsics: fx, fy, cx, cy, width, height of the camera (default: the simulator's; other
        image sizes are the same camera resized).  Rectified images, square pixels (fx is
        used for both axes).
    min_correlation: least ECC correlation (0..1) of an alignment that counts.
    max_correction: largest difference (m, m, m, rad) between an alignment and the CNN's
        estimate that counts (the CNN's errors: a few mm in x, y, ~1-3 cm in z, degrees in rz).
    pad_px: margin (px) around the part's projected bounding box in both images.
    search_px: extra margin (px) of the current image's search region.
    max_iterations: ECC iterations per alignment.
    Every other attribute (``device``, ``input_size``, ``min_confidence``...) is the CNN's.
    """

    def __init__(self, cnn, intrinsics=None, min_correlation=0.8,
                 max_correction=(0.015, 0.015, 0.04, math.radians(15.0)), pad_px=8,
                 search_px=20, max_iterations=40):
        if cnn.reference_frame != PART_FRAME:
            raise ValueError(f"part alignment needs a part-relative model (frame '{PART_FRAME}'),"
                             f" got frame '{cnn.reference_frame}'")
        if not 0.0 < min_correlation < 1.0:
            raise ValueError(f'min_correlation must be in (0, 1), got {min_correlation}')
        self.cnn = cnn
        self.intrinsics = dict(intrinsics) if intrinsics is not None else default_intrinsics()
        self.min_correlation = float(min_correlation)
        self.max_correction = np.asarray(max_correction, float)
        self.pad_px = int(pad_px)
        self.search_px = int(search_px)
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(max_iterations), 1e-4)
        self._goal = None       # (CNN goal pose, edge templates, their top-left corner, intrinsics)
        self._track = None      # the last accepted alignment's warp (centred pixels)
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
    def _box(uv, margin, shape):
        """Top-left and bottom-right (px, clipped to the image) of points ``uv`` + ``margin``."""
        lo = np.maximum(np.floor(uv.min(axis=0) - margin), 0).astype(int)
        hi = np.minimum(np.ceil(uv.max(axis=0) + margin), [shape[1], shape[0]]).astype(int)
        return lo, hi

    def estimate_goal(self, image):
        """The CNN's goal estimate; a valid one replaces the goal's part region (an invalid
        one leaves the previous goal as it was)."""
        estimate = self.cnn.estimate_goal(image)
        if estimate.valid:
            k = self._camera(image.shape)
            lo, hi = self._box(project_part_corners(estimate.pose[None], k)[0], self.pad_px,
                               image.shape)
            template = edge_image(to_grey(image[lo[1]:hi[1], lo[0]:hi[0]]))
            ok = np.all(hi - lo >= 8)
            templates = (template, cv2.pyrDown(template))    # full and half resolution
            self._goal = (np.array(estimate.pose, float), templates, lo, k) if ok else None
            self._track = None
        return estimate

    def estimate(self, image):
        """The CNN's estimate, refined by alignment when one counts (``last_stats`` says)."""
        t0 = time.perf_counter()
        estimate = self.cnn.estimate(image)
        stats = self.last_stats = {'aligned': False, 'correlation': 0.0}
        if not estimate.valid or self._goal is None:
            self._track = None
            return estimate
        goal_pose, templates, lo, k = self._goal
        search = self._search_region(image, estimate.pose, k) \
            if self._camera(image.shape) == k else None   # another size than the goal's: none
        if search is None:
            self._track = None
            return estimate
        cnn_motion = relative_motion(estimate.pose, goal_pose)
        starts = [] if self._track is None else [self._track]
        starts.append(warp_from_motion(cnn_motion, goal_pose[2], k['fx']))
        for warp in starts:
            result = self._align(templates, lo, k, search, warp)
            if result is None:
                continue
            warp, correlation = result
            stats['correlation'] = correlation
            motion = motion_from_warp(warp, goal_pose[2], k['fx'])
            correction = np.abs(motion - cnn_motion)
            correction[3] = abs(wrap_angle(correction[3]))
            if correlation >= self.min_correlation and np.all(correction <= self.max_correction):
                self._track = warp
                stats.update(aligned=True, seconds=time.perf_counter() - t0)
                return Estimate(compose_motion(goal_pose, motion), True, estimate.confidence,
                                PART_FRAME, ALIGNED_SIGMA ** 2)
        self._track = None
        stats['seconds'] = time.perf_counter() - t0
        return estimate

    def _ecc_pyramid(self, templates, search, ecc):
        """ECC at half resolution, then at full; (correlation, warp) or None."""
        (template, small_template), (_, region, mask, small_region, small_mask) = templates, search
        one = np.ones(2, np.float32)
        a = ecc[:, :2]
        half = np.hstack([a, ((ecc[:, 2] - 0.5 * (one - a @ one)) / 2)[:, None]]).astype(np.float32)
        try:
            _, half = cv2.findTransformECC(small_template, small_region, half, cv2.MOTION_AFFINE,
                                           self._criteria, small_mask, 3)
            a = half[:, :2]
            ecc = np.hstack([a, (2 * half[:, 2] + 0.5 * (one - a @ one))[:, None]]).astype(np.float32)
            return cv2.findTransformECC(template, region, ecc, cv2.MOTION_AFFINE, self._criteria,
                                        mask, 5)
        except cv2.error:     # did not converge (or a flat region)
            return None

    def _search_region(self, image, cnn_pose, k):
        """Where to look for the part in ``image``, once per frame: (top-left corner, edge
        image, mask, their half-resolution copies), or None when the region is too small."""
        uv = project_part_corners(cnn_pose[None], k)[0]
        clo, chi = self._box(uv, self.pad_px + self.search_px, image.shape)
        if np.any(chi - clo < 8):
            return None
        region = edge_image(to_grey(image[clo[1]:chi[1], clo[0]:chi[0]]))
        # Only where the CNN puts the part (plus the pad) counts: not the platform around it.
        mask = np.zeros(region.shape, np.uint8)
        cv2.fillConvexPoly(mask, cv2.convexHull((uv - clo).astype(np.float32)).astype(np.int32), 255)
        mask = cv2.dilate(mask, np.ones((2 * self.pad_px + 1,) * 2, np.uint8))
        small = cv2.pyrDown(region)
        small_mask = cv2.resize(mask, (small.shape[1], small.shape[0]),
                                interpolation=cv2.INTER_NEAREST)
        return clo, region, mask, small, small_mask

    def _align(self, templates, lo, k, search, warp):
        """ECC of the goal's part region in the search region from ``warp``; (warp,
        correlation) or None."""
        c = np.array([k['cx'], k['cy']])
        clo = search[0]
        a = warp[:, :2]    # template pixel -> region pixel, from centred goal -> current pixels
        ecc = np.hstack([a, (a @ (lo - c) + warp[:, 2] + c - clo)[:, None]]).astype(np.float32)
        result = self._ecc_pyramid(templates, search, ecc)
        if result is None:
            return None
        correlation, ecc = result
        h, w = templates[0].shape
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
        seen = corners @ ecc[:, :2].T + ecc[:, 2] + clo
        return fit_similarity(corners + lo - c, seen - c), float(correlation)
