"""Classical (feature-based) pose estimator: ORB matches + RANSAC similarity of the platform plane.

The baseline of issue 7, a user's alternative to the CNN (no training, no model file, no ROS).
:meth:`ClassicalEstimator.estimate_goal` stores the goal image's ORB keypoints and descriptors;
:meth:`ClassicalEstimator.estimate` matches the current image against them, fits a 4-DOF
similarity (scale, rotation, translation) to the matches with RANSAC and turns it, with the
camera intrinsics and the goal's depth, into the pose of the current camera relative to the
goal camera (reference frame ``goal_camera``, :data:`cnn_ibvs_ros.core.estimate.GOAL_CAMERA_FRAME`).

Why a similarity and not a homography: the camera looks straight down on a flat platform, so
the goal -> current image map of the plane *is* a similarity in normalised image coordinates
(4 parameters: scale = depth_goal / depth_current, rotation = the relative heading,
translation = the lateral motion over the current depth).  ``cv2.estimateAffinePartial2D``
fits exactly those 4 parameters (2-point RANSAC samples, then Levenberg-Marquardt on the
inliers), so it needs fewer matches, is better conditioned than an 8-parameter homography
whose decomposition has a two-fold ambiguity and noisy tilt terms, and the 4 numbers map one
to one onto (x, y, z, Rz).  A residual tilt of the real camera shows up as a small bias, not
as an extra degree of freedom.

Geometry (derivation in ``docs/classical_baseline.md``).  Heading frame of a camera: x = the
image's "up" direction, y = left, z = up (as :mod:`cnn_ibvs_ros.core.estimate`); optical frame
(REP 103): x right, y down, z forward = down, so optical (x, y) = -(heading y, heading x).
For the current camera at t = (tx, ty) in the goal's heading frame, heading phi relative to
the goal and depths d_g (goal) and d_c (current) above the plane, a plane point with goal
normalised coordinates n_g appears at

    n_c = s R(phi) n_g + b,   s = d_g / d_c,   b = S R(-phi) t / d_c,   S = [[0, 1], [1, 0]]

so phi = atan2 of the fitted rotation, d_c = d_g / s, t = d_c R(phi) S b, z = d_c - d_g.
"""
import math
import time

import cv2
import numpy as np

from cnn_ibvs_ros.core.estimate import GOAL_CAMERA_FRAME, Estimate

# The simulator's camera (SimConfig defaults: 480x360, vertical field of view 45 deg); the
# same numbers as MH5Sim(...).intrinsics(), computed here so this module needs no MuJoCo.
DEFAULT_WIDTH = 480
DEFAULT_HEIGHT = 360
DEFAULT_FOVY_DEG = 45.0


def default_intrinsics(width=DEFAULT_WIDTH, height=DEFAULT_HEIGHT, fovy_deg=DEFAULT_FOVY_DEG):
    """Pinhole intrinsics of the simulator's camera (square pixels, centre at (w-1)/2, (h-1)/2)."""
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return {'fx': f, 'fy': f, 'cx': (width - 1) / 2.0, 'cy': (height - 1) / 2.0,
            'width': int(width), 'height': int(height)}


def scale_intrinsics(intrinsics, width, height):
    """``intrinsics`` for an image resized to ``width`` x ``height`` (pixel centres kept)."""
    sx = width / float(intrinsics['width'])
    sy = height / float(intrinsics['height'])
    return {'fx': intrinsics['fx'] * sx, 'fy': intrinsics['fy'] * sy,
            'cx': (intrinsics['cx'] + 0.5) * sx - 0.5, 'cy': (intrinsics['cy'] + 0.5) * sy - 0.5,
            'width': int(width), 'height': int(height)}


def to_grey(image):
    """(H, W) uint8 grey from an (H, W), (H, W, 1), (H, W, 3) RGB or (H, W, 4) RGBA image."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))) \
            or img.shape[0] < 8 or img.shape[1] < 8:
        raise ValueError(f'expected an (H, W) or (H, W, 1|3|4) image of at least 8x8 pixels, '
                         f'got shape {img.shape}')
    if img.dtype != np.uint8:
        img = _to_uint8(img)
    if img.ndim == 3:
        code = cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(img), code)
    return np.ascontiguousarray(img)


def _to_uint8(img):
    img = np.asarray(img)
    if np.issubdtype(img.dtype, np.floating):  # floats in 0..1
        return (np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.clip(img, 0, 255).astype(np.uint8)


class _Features:
    """Keypoints of one image as centred, aspect-corrected pixel coordinates, plus descriptors."""

    def __init__(self, points, descriptors, size):
        self.points = points            # (N, 2) float32: (u - cx, (v - cy) * fx / fy)
        self.descriptors = descriptors  # (N, 32) uint8, or None
        self.size = size                # (width, height)

    def __len__(self):
        return 0 if self.descriptors is None else len(self.descriptors)


class ClassicalEstimator:
    """ORB + RANSAC similarity estimator of the current camera's pose relative to the goal's.

    Estimates are in ``goal_camera``: x, y (m) along the goal camera's heading axes (x = the
    goal image's "up" direction, y = left), z = height of the current camera minus the goal's
    (m), rz = heading of the current camera relative to the goal's (rad, wrapped to [-pi, pi)).
    The goal's own estimate is the zero pose, so e = r_c - r* is the current estimate itself
    and ``estimate.reference_to_optical(-gain * e, e[3])`` is the optical-frame command.

    Parameters
    ----------
    intrinsics: dict fx, fy, cx, cy, width, height (pixels) of the camera; default: the
        simulator's camera (:func:`default_intrinsics`).  Images of another size are treated
        as the same camera resized (:func:`scale_intrinsics`).  Lens distortion is not modelled:
        pass rectified images.
    goal_depth: distance (m) from the goal camera to the platform plane along the optical axis
        (camera height above the platform top at the goal).  Scales x, y and z; an error of k %
        in it is an error of k % in the translation (not in rz).  See :meth:`set_goal_depth`.
    orb_fast_threshold: FAST threshold of the ORB detector.  5 (not OpenCV's 20) so that the
        detector finds the platform's low-contrast texture, not just the part's edges.
    max_features: cap on ORB keypoints per image (cost grows with it).
    min_inliers: least RANSAC inliers of a valid estimate (and least features of a valid goal).
    ratio: Lowe's ratio test for the 2 nearest goal descriptors (Hamming distance).
    ransac_threshold_px: RANSAC inlier threshold (pixels of the full-resolution image).
    detect_scale: the grey image is resized by this factor before detection (<1: faster, less
        accurate); keypoints are mapped back to full-resolution pixels.
    min_inlier_ratio: least inliers / matches of a valid estimate.
    min_spread: least spread of the inliers (the square root of the smaller eigenvalue of their
        covariance, over the image's shorter side) of a valid estimate: a fit to a cluster of
        points in one corner or along one line is not trusted.
    scale_range: (lo, hi) accepted image scale d_goal / d_current; outside it the fit is
        called degenerate.
    n_levels, scale_factor: ORB's pyramid.
    """

    reference_frame = GOAL_CAMERA_FRAME

    def __init__(self, intrinsics=None, goal_depth=0.31, orb_fast_threshold=5, max_features=1000,
                 min_inliers=25, ratio=0.8, ransac_threshold_px=2.0, detect_scale=1.0,
                 min_inlier_ratio=0.3, min_spread=0.085, scale_range=(0.5, 2.0), n_levels=5,
                 scale_factor=1.2):
        self.intrinsics = dict(intrinsics) if intrinsics is not None else default_intrinsics()
        for key in ('fx', 'fy', 'cx', 'cy', 'width', 'height'):
            if key not in self.intrinsics:
                raise ValueError(f"intrinsics need fx, fy, cx, cy, width, height; '{key}' missing")
        if not (self.intrinsics['fx'] > 0 and self.intrinsics['fy'] > 0):
            raise ValueError('intrinsics fx and fy must be positive')
        if not 0.05 <= float(detect_scale) <= 1.0:
            raise ValueError(f'detect_scale must be in [0.05, 1], got {detect_scale}')
        if int(min_inliers) < 3:
            raise ValueError(f'min_inliers must be at least 3, got {min_inliers}')
        lo, hi = scale_range
        if not 0 < lo < 1 < hi:
            raise ValueError(f'scale_range must be (lo, hi) with 0 < lo < 1 < hi, '
                             f'got {scale_range}')
        self.set_goal_depth(goal_depth)
        self.min_inliers = int(min_inliers)
        self.ratio = float(ratio)
        self.ransac_threshold_px = float(ransac_threshold_px)
        self.detect_scale = float(detect_scale)
        self.min_inlier_ratio = float(min_inlier_ratio)
        self.min_spread = float(min_spread)
        self.scale_range = (float(lo), float(hi))
        self._orb = cv2.ORB_create(nfeatures=int(max_features), scaleFactor=float(scale_factor),
                                   nlevels=int(n_levels), fastThreshold=int(orb_fast_threshold))
        self._goal = None
        self.last_stats = {}  # counts and timings of the last call (diagnostics)

    # -- goal ------------------------------------------------------------------------------
    def set_goal_depth(self, depth):
        """Set the goal camera's distance (m) to the platform plane (> 0)."""
        depth = float(depth)
        if not (math.isfinite(depth) and depth > 0):
            raise ValueError(f'goal_depth must be a positive distance in m, got {depth}')
        self.goal_depth = depth

    @property
    def has_goal(self):
        """Whether a goal with enough features is stored."""
        return self._goal is not None

    def clear_goal(self):
        """Forget the goal (estimates become invalid with reason 'no goal')."""
        self._goal = None

    def estimate_goal(self, image):
        """Store ``image``'s features as the goal; its estimate is the zero pose in goal_camera.

        Valid iff the image has at least ``min_inliers`` features; an invalid goal is not stored
        (the previous goal is dropped too, so the estimator never servos to a stale goal).
        """
        t0 = time.perf_counter()
        features = self._features(image)
        n = len(features)
        self.last_stats = {'goal_features': n, 'seconds': time.perf_counter() - t0}
        if n < self.min_inliers:
            self._goal = None
            return self._invalid(f'too few features in the goal image ({n})')
        self._goal = features
        return Estimate(pose=np.zeros(4), valid=True, confidence=1.0, frame=self.reference_frame,
                        variances=self._variance_floor())

    # -- current ---------------------------------------------------------------------------
    def estimate(self, image):
        """Pose of the current camera relative to the goal camera (see the class docstring)."""
        t0 = time.perf_counter()
        stats = {}
        self.last_stats = stats
        try:
            if self._goal is None:
                return self._invalid('no goal')
            cur = self._features(image)
            stats['features'] = len(cur)
            if len(cur) < self.min_inliers:
                return self._invalid(f'too few features ({len(cur)})')
            goal_idx, cur_idx = self._match(cur)
            n_matches = len(goal_idx)
            stats['matches'] = n_matches
            if n_matches < self.min_inliers:
                return self._invalid(f'too few matches ({n_matches})')
            src = self._goal.points[goal_idx]
            dst = cur.points[cur_idx]
            model, mask = cv2.estimateAffinePartial2D(
                src, dst, method=cv2.RANSAC, ransacReprojThreshold=self.ransac_threshold_px,
                maxIters=2000, confidence=0.999, refineIters=10)
            if model is None or mask is None:
                return self._invalid(f'no consistent transform ({n_matches} matches)')
            model, inl = self._refine(model, src, dst)
            n_inl = int(inl.sum())
            stats['inliers'] = n_inl
            if n_inl < self.min_inliers:
                return self._invalid(f'too few inliers ({n_inl} of {n_matches} matches)')
            inlier_ratio = n_inl / n_matches
            stats['inlier_ratio'] = inlier_ratio
            if inlier_ratio < self.min_inlier_ratio:
                return self._invalid(f'inlier ratio too low ({n_inl} of {n_matches} matches)')
            return self._pose_from_fit(model, src[inl], dst[inl], cur.size, n_inl, inlier_ratio,
                                       stats)
        finally:
            stats['seconds'] = time.perf_counter() - t0

    def _pose_from_fit(self, model, src, dst, size, n_inl, inlier_ratio, stats):
        a, b = float(model[0, 0]), float(model[1, 0])
        scale = math.hypot(a, b)
        phi = math.atan2(b, a)
        stats['scale'] = scale
        if not (math.isfinite(scale) and self.scale_range[0] <= scale <= self.scale_range[1]):
            return self._invalid(f'implausible scale {scale:.3g} (depth ratio)')
        # Spread of the inliers in the current image, as a fraction of its shorter side.
        spread = math.sqrt(max(float(np.linalg.eigvalsh(np.cov(dst.T))[0]), 0.0)) / min(size)
        stats['spread'] = spread
        if spread < self.min_spread:
            return self._invalid(f'inliers bunched together (spread {spread:.3f} < '
                                 f'{self.min_spread})')
        residual = np.linalg.norm(dst - (src @ model[:, :2].T + model[:, 2]), axis=1)
        rms = float(np.sqrt(np.mean(residual ** 2)))
        stats['rms_px'] = rms
        fx = self._intrinsics_for(size)['fx']
        d_c = self.goal_depth / scale
        bn = model[:, 2] / fx                     # translation, normalised coordinates
        c, s = math.cos(phi), math.sin(phi)
        sb = np.array([bn[1], bn[0]])             # S b
        t = d_c * np.array([c * sb[0] - s * sb[1], s * sb[0] + c * sb[1]])  # d_c R(phi) S b
        pose = np.array([t[0], t[1], d_c - self.goal_depth, _wrap(phi)])
        if not np.all(np.isfinite(pose)):
            return self._invalid('non-finite transform')
        confidence = math.sqrt(min(1.0, n_inl / (4.0 * self.min_inliers))
                               * min(1.0, inlier_ratio / 0.5))
        # Statistical errors of the fit (residual / sqrt(n)) plus a floor for model errors
        # (parallax of the part's top face, residual tilt, interpolation).
        sigma_px = max(rms, 0.3) / math.sqrt(n_inl)
        spread_px = max(spread * min(size), 1.0)
        var_xy = (sigma_px / fx * d_c) ** 2
        var_rz = (sigma_px / spread_px) ** 2
        var_z = (d_c * sigma_px / spread_px) ** 2
        variances = np.array([var_xy, var_xy, var_z, var_rz]) + self._variance_floor()
        return Estimate(pose=pose, valid=True, confidence=float(confidence),
                        frame=self.reference_frame, variances=variances)

    def _refine(self, model, src, dst, iterations=4):
        """Least-squares similarity on the inliers, re-selecting the inliers, until stable.

        RANSAC's answer depends on its random samples; re-fitting to all points within the
        threshold of the current model makes the result (nearly) independent of them.
        """
        inl = None
        for _ in range(iterations):
            residual = np.linalg.norm(dst - (src @ model[:, :2].T + model[:, 2]), axis=1)
            new = residual < self.ransac_threshold_px
            if new.sum() < 3 or (inl is not None and np.array_equal(new, inl)):
                break
            inl = new
            model = fit_similarity(src[inl], dst[inl])
        if inl is None:
            inl = np.zeros(len(src), bool)
        return model, inl

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _variance_floor():
        return np.array([0.3e-3, 0.3e-3, 0.5e-3, math.radians(0.05)]) ** 2

    def _invalid(self, reason):
        return Estimate(pose=np.zeros(4), valid=False, confidence=0.0, frame=self.reference_frame,
                        reason=reason)

    def _intrinsics_for(self, size):
        w, h = size
        k = self.intrinsics
        if w == k['width'] and h == k['height']:
            return k
        return scale_intrinsics(k, w, h)

    def _features(self, image):
        grey = to_grey(image)
        h, w = grey.shape
        if self.detect_scale < 1.0:
            small = cv2.resize(grey, (max(8, round(w * self.detect_scale)),
                                      max(8, round(h * self.detect_scale))),
                               interpolation=cv2.INTER_AREA)
        else:
            small = grey
        keypoints, descriptors = self._orb.detectAndCompute(small, None)
        if descriptors is None or not keypoints:
            return _Features(np.zeros((0, 2), np.float32), None, (w, h))
        pts = np.array([kp.pt for kp in keypoints], dtype=np.float64)
        if small is not grey:
            pts[:, 0] = (pts[:, 0] + 0.5) * (w / small.shape[1]) - 0.5
            pts[:, 1] = (pts[:, 1] + 0.5) * (h / small.shape[0]) - 0.5
        k = self._intrinsics_for((w, h))
        pts[:, 0] -= k['cx']
        pts[:, 1] = (pts[:, 1] - k['cy']) * (k['fx'] / k['fy'])
        return _Features(pts.astype(np.float32), descriptors, (w, h))

    def _match(self, cur):
        """Indices (goal, current) of the matches that pass the ratio test, one per goal point.

        ``cv2.batchDistance`` (brute-force Hamming, the 2 nearest goal descriptors of every
        current one) returns arrays, so the ratio test and the one-match-per-goal-point rule
        are vectorised (BFMatcher.knnMatch would hand back ~N Python DMatch pairs).
        """
        goal = self._goal.descriptors
        if len(goal) < 2:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        dist, idx = cv2.batchDistance(cur.descriptors, goal, cv2.CV_32S,
                                      normType=cv2.NORM_HAMMING, K=2)
        keep = (idx[:, 0] >= 0) & (dist[:, 0] < self.ratio * dist[:, 1])
        cur_idx = np.flatnonzero(keep)
        goal_idx = idx[cur_idx, 0].astype(np.intp)
        # Several current points on one goal point: keep the closest (then the first).
        order = np.lexsort((cur_idx, dist[cur_idx, 0], goal_idx))
        goal_idx, cur_idx = goal_idx[order], cur_idx[order]
        first = np.ones(len(goal_idx), bool)
        first[1:] = goal_idx[1:] != goal_idx[:-1]
        return goal_idx[first], cur_idx[first]


def fit_similarity(src, dst):
    """Least-squares 2-D similarity (2x3 [[a, -b, tx], [b, a, ty]]) with dst ~ M [src; 1]."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    p, q = src - ms, dst - md
    norm = float(np.sum(p * p))
    if norm <= 0.0:
        return np.array([[1.0, 0.0, md[0] - ms[0]], [0.0, 1.0, md[1] - ms[1]]])
    a = float(np.sum(p * q)) / norm
    b = float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])) / norm
    rot = np.array([[a, -b], [b, a]])
    return np.hstack([rot, (md - rot @ ms)[:, None]])


def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# -- measurement (python -m cnn_ibvs_ros.learning.classical) -------------------------------------------
def _relative(goal_pose, pose):
    """``pose`` relative to ``goal_pose`` (base_link 4-DOF poses) in the goal's heading frame."""
    dxy = np.asarray(pose[:2], dtype=float) - goal_pose[:2]
    c, s = math.cos(goal_pose[3]), math.sin(goal_pose[3])
    return np.array([c * dxy[0] + s * dxy[1], -s * dxy[0] + c * dxy[1], pose[2] - goal_pose[2],
                     _wrap(pose[3] - goal_pose[3])])


def _draw_pair(sim, rng, offset_xy=0.03, offset_z=0.06, offset_rz=math.radians(20.0)):
    """A goal pose (over the part, standoff 280-340 mm, |Rz| <= 10 deg) and a start pose offset
    from it in the goal's heading frame (the demo's ranges), both inside the workspace."""
    from cnn_ibvs_ros.simulation.sim import PLATFORM_TOP_Z
    while True:
        bx, by, _ = sim.block_xy_yaw
        goal = np.array([bx + rng.uniform(-0.01, 0.01), by + rng.uniform(-0.01, 0.01),
                         sim.block_top_z + rng.uniform(0.28, 0.34),
                         math.radians(rng.uniform(-10.0, 10.0))])
        off = rng.uniform([-offset_xy, -offset_xy, -offset_z, -offset_rz],
                          [offset_xy, offset_xy, offset_z, offset_rz])
        c, s = math.cos(goal[3]), math.sin(goal[3])
        start = goal + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1], off[2], off[3]])
        if sim.in_workspace(goal) and sim.in_workspace(start):
            return goal, start, goal[2] - PLATFORM_TOP_Z


def _change_lights(sim, rng):
    """Lights only (the surfaces stay): diffuse x0.7..1.3, key light turned, ambient x0.7..1.3."""
    m = sim.model
    key = m.light('key').id
    m.light_diffuse[:] *= rng.uniform(0.7, 1.3)
    direction = m.light_dir[key] + rng.uniform(-0.25, 0.25, 3)
    m.light_dir[key] = direction / np.linalg.norm(direction)
    m.vis.headlight.ambient[:] *= rng.uniform(0.7, 1.3)


def _servo(sim, est, goal_pose, gain=6.0, steps=60, tol=(1e-3, math.radians(0.2))):
    """Closed loop on the simulator (one estimate per 1/30 s); steps until the *true* error is
    inside ``tol`` (None if never), and the final true error."""
    from cnn_ibvs_ros.core.estimate import reference_to_optical
    rot_site = sim.model.site('camera_optical_frame').id
    for step in range(steps + 1):
        err = _relative(goal_pose, sim.camera_pose())
        if np.all(np.abs(err[:3]) < tol[0]) and abs(err[3]) < tol[1]:
            sim.set_command(np.zeros(4))
            return step, err
        if step == steps:
            break
        e = est.estimate(sim.render())
        if not e.valid:
            sim.set_command(np.zeros(4))
        else:
            v = reference_to_optical(-gain * e.pose, e.pose[3])
            rot = sim.data.site_xmat[rot_site].reshape(3, 3)
            sim.set_command(np.append(rot @ v[:3], (rot @ np.array([0.0, 0.0, v[3]]))[2]))
        sim.advance(1.0 / 30.0)
    sim.set_command(np.zeros(4))
    return None, err


def main(argv=None):
    """Accuracy on random goal/start pairs, estimate() latency, and closed-loop trials."""
    import argparse
    import os

    parser = argparse.ArgumentParser(prog='python -m cnn_ibvs_ros.learning.classical',
                                     description=main.__doc__)
    parser.add_argument('--pairs', type=int, default=40, help='random goal/start pairs (every '
                        'second one with a light change between goal and current)')
    parser.add_argument('--repeat', type=int, default=5, help='estimate() calls per pair, timed')
    parser.add_argument('--loops', type=int, default=10, help='closed-loop trials')
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--max-features', type=int, default=1000)
    parser.add_argument('--fast-threshold', type=int, default=5)
    parser.add_argument('--levels', type=int, default=5)
    parser.add_argument('--detect-scale', type=float, default=1.0)
    parser.add_argument('--threads', type=int, default=None, help='cv2.setNumThreads')
    parser.add_argument('--noise', type=float, default=0.0, help='std (grey levels) of Gaussian '
                        'noise added to the goal and current images of the pairs')
    args = parser.parse_args(argv)
    os.environ.setdefault('MUJOCO_GL', 'egl')
    from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig

    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    rng = np.random.default_rng(args.seed)
    sim = MH5Sim(SimConfig())
    est = ClassicalEstimator(sim.intrinsics(), max_features=args.max_features,
                             orb_fast_threshold=args.fast_threshold, n_levels=args.levels,
                             detect_scale=args.detect_scale)
    errors = {False: [], True: []}
    invalid, times = [], []
    for i in range(args.pairs):
        goal, start, depth = _draw_pair(sim, rng)
        sim.reset_appearance()
        sim.place(goal)
        goal_image = sim.render().copy()
        goal_pose = sim.camera_pose()
        lights = bool(i % 2)
        if lights:
            _change_lights(sim, rng)
        sim.place(start)
        image = sim.render().copy()
        truth = _relative(goal_pose, sim.camera_pose())
        sim.reset_appearance()
        if args.noise > 0:
            goal_image, image = (np.clip(im + rng.normal(0.0, args.noise, im.shape), 0, 255)
                                 .astype(np.uint8) for im in (goal_image, image))
        est.set_goal_depth(depth)
        est.estimate_goal(goal_image)
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            e = est.estimate(image)
            times.append(time.perf_counter() - t0)
        if not e.valid:
            invalid.append((i, e.reason))
            continue
        err = np.abs(e.pose - truth)
        errors[lights].append(np.append(err[:3] * 1e3, math.degrees(err[3])))
    print(f'{args.pairs} pairs (offsets up to 30 mm xy, 60 mm z, 20 deg), '
          f'max_features={args.max_features}, FAST threshold {args.fast_threshold}, '
          f'{args.levels} levels, detect_scale {args.detect_scale}, noise std {args.noise}')
    print(f'invalid: {len(invalid)} {invalid if invalid else ""}')
    print('| pairs | n | x mm med / p95 / max | y mm | z mm | Rz deg |')
    print('|---|---|---|---|---|---|')
    for lights, rows in errors.items():
        if not rows:
            continue
        a = np.array(rows)
        cells = ' | '.join(f'{np.median(a[:, k]):.2f} / {np.percentile(a[:, k], 95):.2f} / '
                           f'{a[:, k].max():.2f}' for k in range(4))
        print(f"| {'light changed' if lights else 'same light'} | {len(a)} | {cells} |")
    ms = np.array(times) * 1e3
    load = os.getloadavg()
    print(f'estimate() at {sim.config.width}x{sim.config.height}: '
          f'p50 {np.percentile(ms, 50):.1f} ms, p90 {np.percentile(ms, 90):.1f} ms, '
          f'p99 {np.percentile(ms, 99):.1f} ms over {len(ms)} calls; {os.cpu_count()} CPUs, '
          f'cv2 threads {cv2.getNumThreads()}, load average '
          f'{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}')
    steps = []
    for _ in range(args.loops):
        goal, start, depth = _draw_pair(sim, rng)
        sim.place(goal)
        est.set_goal_depth(depth)
        est.estimate_goal(sim.render())
        goal_pose = sim.camera_pose()
        sim.place(start)
        n, _ = _servo(sim, est, goal_pose)
        steps.append(n)
    if steps:
        done = [s for s in steps if s is not None]
        print(f'closed loop (gain 6, 30 Hz, until the true error < 1 mm and 0.2 deg): '
              f'{len(done)}/{len(steps)} converged, steps median '
              f'{np.median(done) if done else "-"}, max {max(done) if done else "-"}; '
              f'steps {steps}')
    sim.close()
    return 0 if not invalid else 1


if __name__ == '__main__':
    raise SystemExit(main())
