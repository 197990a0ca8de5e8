"""Where the goal image's edges lie in the current image: a 2-D similarity fitted to edges.

The goal's edge points (local maxima of the colour gradient along its direction, with their
normals) are moved by a similarity; at each one the current image is searched along the
moved normal for the strongest edge, and the similarity is refitted to those edges by
iteratively reweighted least squares on the normal distances (a moving-edge tracker, as
ViSP's).  Only where an edge is counts, not its contrast or polarity, so a change of light or
colour moves nothing; edges that are not the part's (shadows, the platform's texture,
distractors) fall out as outliers.  Points are in any common pixel frame (the caller's
centred pixels); warps are 2x3 ``[[a, -b, tx], [b, a, ty]]`` with ``current ~ warp [goal; 1]``.
"""
import cv2
import numpy as np

# Search half-widths (px of the level) of the successive passes, per level (reduction factor):
# wide at half resolution for the CNN's start, then narrowing so that nearby edges (the part's
# own steps, shadows) do not compete.
LEVELS = ((2, (8.0, 4.0, 2.0)), (1, (3.0, 2.0, 1.5)))
# While tracking (a start within a few px): full resolution only, fewer passes, and settled
# sooner (the next frame goes on from this one's warp; at 0.02 px most frames took a third pass).
TRACK_LEVELS, TRACK_SETTLE, TRACK_SETTLED_PX = ((1, (3.0, 1.5)),), 2, 0.05
SAMPLE_STEP = 0.5          # px between samples along a normal
INLIER_PX = 1.0            # |normal distance| of an inlier after the last pass
MAX_SETTLE, SETTLED_PX = 6, 0.02   # extra passes at the last radius; the move that is settled
# Chamfer search: edge orientations in this many bins (mod 180 deg); distances capped (px).
ORIENTATION_BINS, CHAMFER_CAP = 6, 3.0


def colour_gradients(image, blur_sigma=1.0):
    """(gx, gy), float32 (H, W, C): Sobel per colour channel of the blurred ``image``."""
    img = np.asarray(image)
    img = (img[..., None] if img.ndim == 2 else img[..., :3]).astype(np.float32)
    smooth = cv2.GaussianBlur(img, (0, 0), blur_sigma).reshape(img.shape)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0).reshape(img.shape)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1).reshape(img.shape)
    return gx, gy


def _along(gx, gy, points, normals, offsets):
    """max over channels of |gradient . normal| (float32, (N, S)) at the ``offsets`` (S,) px
    along ``normals`` (N, 2, unit) from ``points`` (N, 2), in the gradients' pixels."""
    p, n = np.asarray(points, np.float32), np.asarray(normals, np.float32)
    nx, ny = n[:, :1], n[:, 1:]
    off = np.asarray(offsets, np.float32)[None, :]
    mx, my = p[:, :1] + off * nx, p[:, 1:] + off * ny
    sx = cv2.remap(gx, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT)
    sy = cv2.remap(gy, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT)
    if sx.ndim == 2:
        return np.abs(sx * nx + sy * ny)
    return np.maximum.reduce([np.abs(sx[..., c] * nx + sy[..., c] * ny)
                              for c in range(sx.shape[2])])


def _peak(strength, offsets):
    """Sub-sample offset of each row's strongest sample and its strength; NaN offsets where
    the peak is at an end of the search (no edge inside it)."""
    best = np.argmax(strength, axis=1)
    rows = np.arange(len(strength))
    peak = strength[rows, best]
    inside = (best > 0) & (best < strength.shape[1] - 1)
    b = np.clip(best, 1, strength.shape[1] - 2)
    lo, mid, hi = strength[rows, b - 1], strength[rows, b], strength[rows, b + 1]
    curve = lo - 2.0 * mid + hi
    delta = np.where(curve < 0, 0.5 * (lo - hi) / np.where(curve < 0, curve, -1.0), 0.0)
    step = offsets[1] - offsets[0]
    return np.where(inside, offsets[b] + np.clip(delta, -0.5, 0.5) * step, np.nan), peak


def _strongest_channel(gx, gy):
    """(gx, gy, magnitude) (H, W) of the channel whose gradient is strongest at each pixel."""
    magnitude = np.sqrt(gx ** 2 + gy ** 2)
    channel = np.argmax(magnitude, axis=2)[..., None]
    return tuple(np.take_along_axis(a, channel, 2)[..., 0] for a in (gx, gy, magnitude))


def edge_points(image, mask, max_points=400, min_fraction=0.15, blur_sigma=1.0):
    """Edge points of ``image`` inside ``mask`` (uint8, same size): (points (N, 2) x, y px
    to sub-pixel, unit normals (N, 2), strengths (N,)), the strongest spread evenly over the
    region; at most ``max_points``, none weaker than ``min_fraction`` of the strongest."""
    gx, gy = colour_gradients(image, blur_sigma)
    dx, dy, strength = _strongest_channel(gx, gy)
    ys, xs = np.nonzero((mask > 0) & (strength > 0))
    if not len(xs):
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    s = strength[ys, xs]
    keep = s >= min_fraction * s.max()
    xs, ys, s = xs[keep], ys[keep], s[keep]
    normals = np.stack([dx[ys, xs], dy[ys, xs]], axis=1) / s[:, None]
    points = np.stack([xs, ys], axis=1).astype(np.float64)
    # Non-maximum suppression along the normal, then the sub-pixel position of the ridge.
    offsets = np.arange(-1.0, 1.0 + SAMPLE_STEP / 2, SAMPLE_STEP)   # as the search samples
    profile = _along(gx, gy, points, normals, offsets)
    shift, _ = _peak(profile, offsets)
    ridge = np.abs(np.nan_to_num(shift, nan=1.0)) <= 0.5     # the ridge is at this pixel
    points = points[ridge] + shift[ridge, None] * normals[ridge]
    normals, s = normals[ridge], s[ridge]
    if len(points) > max_points:     # evenly over the region (raster order), not the top N
        pick = np.linspace(0, len(points) - 1, max_points).round().astype(int)
        points, normals, s = points[pick], normals[pick], s[pick]
    return points, normals, s


def _solve(points, normals, targets, weights):
    """Weighted least-squares similarity minimising the normal distances to ``targets``."""
    centre = weights @ points / weights.sum()
    p = points - centre
    nx, ny = normals[:, 0], normals[:, 1]
    jac = np.empty((len(p), 4))      # (filled column by column: np.stack costs twice as much)
    jac[:, 0] = nx * p[:, 0] + ny * p[:, 1]
    jac[:, 1] = ny * p[:, 0] - nx * p[:, 1]
    jac[:, 2], jac[:, 3] = nx, ny
    rhs = nx * targets[:, 0] + ny * targets[:, 1]
    wj = jac * weights[:, None]
    a, b, tx, ty = np.linalg.solve(wj.T @ jac + 1e-9 * np.eye(4), wj.T @ rhs)
    rot = np.array([[a, -b], [b, a]])
    return np.hstack([rot, (np.array([tx, ty]) - rot @ centre)[:, None]])


def _distances(points, normals, gx, gy, origin, warp, radius):
    """Normal distance (px, NaN: no edge within ``radius``) from each moved point to the
    strongest edge along its moved normal; the moved points and normals."""
    offsets = np.arange(-radius, radius + SAMPLE_STEP / 2, SAMPLE_STEP)
    moved = points @ warp[:, :2].T + warp[:, 2]
    rot = normals @ warp[:, :2].T
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    strength = _along(gx, gy, moved - origin, rot, offsets)
    return _peak(strength, offsets)[0], moved, rot


def on_edge(points, normals, level, radius=1.5):
    """Whether each of ``points`` (with unit ``normals``) has an edge within INLIER_PX along
    its normal (searched over ``radius`` px) on ``level`` (one of :func:`gradient_pyramid`'s)."""
    factor, gx, gy, origin, _ = level
    identity = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = _distances(np.asarray(points) / factor, normals, gx, gy, origin, identity,
                   radius / factor)[0] * factor
    return np.abs(np.nan_to_num(d, nan=np.inf)) <= INLIER_PX


def gradient_pyramid(image, origin, levels=LEVELS):
    """Per level, coarse to fine: (factor, gx, gy, origin, radii) of ``image`` (whose pixel
    (0, 0) is ``origin`` in the points' frame) reduced ``factor`` times (a power of 2)."""
    pyramid, img = [], np.asarray(image)
    reduced = {1: img}
    for factor in sorted({f for f, _ in levels}):
        if factor > 1:
            reduced[factor] = img = cv2.pyrDown(img)
    for factor, radii in levels:
        gx, gy = colour_gradients(reduced[factor])
        pyramid.append((factor, gx, gy, np.asarray(origin, float) / factor, radii))
    return pyramid


def register(points, normals, pyramid, warp, max_settle=MAX_SETTLE, settled_px=SETTLED_PX,
             prior=None):
    """Fit the similarity that puts ``points`` (with ``normals``) on the edges of the
    ``pyramid`` (:func:`gradient_pyramid`), coarse to fine, starting from ``warp``.  Returns
    (warp, inlier fraction, rms of the inliers' normal distances in px) or None when too few
    edges were found to fit.  ``max_settle``: most extra passes at each level's last radius,
    until a pass moves no point by ``settled_px``.  ``prior``: a weight (N,) per point that
    multiplies its robust weight in the fit (None: all 1; the inlier fraction counts every
    point alike either way)."""
    warp = np.asarray(warp, np.float64).copy()
    for factor, gx, gy, origin, radii in pyramid:
        pts = points / factor
        warp[:, 2] /= factor
        settled = None      # this level's distances (px of the level) once its fit settles
        # The last radius again until the fit settles (at most max_settle more passes).
        for radius in radii + (radii[-1],) * max_settle:
            d, moved, rot = _distances(pts, normals, gx, gy, origin, warp, radius)
            # Tukey's biweight on the normal distance, the width of the search as its scale.
            u = np.nan_to_num(d / radius, nan=1.0)
            weights = np.where(np.abs(u) < 1.0, (1.0 - u ** 2) ** 2, 0.0)
            if prior is not None:
                weights = weights * prior
            if np.count_nonzero(weights) < 8:
                return None
            targets = moved + np.nan_to_num(d)[:, None] * rot
            update = _solve(moved, rot, targets, weights)
            warp = update @ np.vstack([warp, [0.0, 0.0, 1.0]])
            if radius == radii[-1] and np.max(np.abs(moved @ update[:, :2].T + update[:, 2]
                                                     - moved)) < settled_px:
                settled = d     # (the last update moved no point by settled_px: still so)
                break
        warp[:, 2] *= factor
    factor, gx, gy, origin, radii = pyramid[-1]
    if settled is None:
        warp_here = warp.copy()
        warp_here[:, 2] /= factor
        settled = _distances(points / factor, normals, gx, gy, origin, warp_here, radii[-1])[0]
    d = settled * factor
    inliers = np.abs(np.nan_to_num(d, nan=np.inf)) <= INLIER_PX
    rms = float(np.sqrt(np.mean(d[inliers] ** 2))) if inliers.any() else float('inf')
    return warp, float(inliers.mean()), rms


def orientation_distances(gx, gy, low=0.1, high=0.2):
    """(ORIENTATION_BINS, H, W) float32: per orientation bin b, the distance (px, at most
    CHAMFER_CAP) from each pixel to the nearest edge oriented in bin b or a neighbour of it.
    Edges: Canny (hysteresis at ``low`` and ``high`` times the strongest) on the gradient of
    the strongest channel at each pixel (:func:`colour_gradients`)."""
    dx, dy, strength = _strongest_channel(gx, gy)
    unit = 1000.0 / max(float(strength.max()), 1e-6)
    edges = cv2.Canny((dx * unit).astype(np.int16), (dy * unit).astype(np.int16),
                      low * 1000.0, high * 1000.0, L2gradient=True) > 0
    bins = _orientation_bin(np.arctan2(dy, dx))
    out = np.empty((ORIENTATION_BINS,) + strength.shape, np.float32)
    for b in range(ORIENTATION_BINS):
        near = edges & np.isin(bins, [(b - 1) % ORIENTATION_BINS, b, (b + 1) % ORIENTATION_BINS])
        out[b] = np.minimum(cv2.distanceTransform((~near).astype(np.uint8), cv2.DIST_L2, 3),
                            CHAMFER_CAP)
    return out


def _orientation_bin(angle):
    return np.floor(np.mod(angle, np.pi) / np.pi * ORIENTATION_BINS).astype(int) % ORIENTATION_BINS


def chamfer_starts(points, normals, distances, factor, origin, warp, rotations, scales, shifts,
                   n_points=150, keep=2):
    """Start warps for :func:`register` near ``warp``: ``warp`` followed by each rotation
    (rad) and scale about the moved points' centre and each shift (px, (T, 2)), scored by the
    mean distance of (up to ``n_points`` of) the moved points to an edge of their orientation
    (``distances``: :func:`orientation_distances` of an image reduced ``factor`` times, whose
    pixel (0, 0) is ``origin`` there).  The best ``keep``, each at a different scale."""
    step = max(1, len(points) // n_points)
    moved = points[::step] @ warp[:, :2].T + warp[:, 2]
    angle = np.arctan2(*(normals[::step] @ warp[:, :2].T)[:, ::-1].T)
    centre = moved.mean(axis=0)
    rot = np.asarray(rotations, float)
    turns = np.stack([np.cos(rot), -np.sin(rot), np.sin(rot), np.cos(rot)], 1).reshape(-1, 2, 2)
    linear = (np.asarray(scales, float)[None, :, None, None] * turns[:, None]).reshape(-1, 2, 2)
    seen = centre + np.einsum('mij,nj->mni', linear, moved - centre)          # (M, N, 2)
    bins = _orientation_bin(angle[None, :] + np.repeat(rot, len(scales))[:, None])
    pixels = np.rint((seen[:, None] + np.asarray(shifts, float)[None, :, None]) / factor
                     - origin).astype(int)                                    # (M, T, N, 2)
    _, h, w = distances.shape
    x, y = pixels[..., 0], pixels[..., 1]
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    index = (bins[:, None, :] * h + np.clip(y, 0, h - 1)) * w + np.clip(x, 0, w - 1)
    score = np.where(inside, distances.reshape(-1)[index], CHAMFER_CAP).mean(axis=2)  # (M, T)
    best_shift = np.argmin(score, axis=1)
    best = score[np.arange(len(score)), best_shift].reshape(len(rot), len(scales))
    per_scale = [int(np.argmin(best[:, j])) * len(scales) + j for j in range(len(scales))]
    starts = []
    for m in sorted(per_scale, key=lambda m: best.flat[m])[:keep]:
        offset = centre - linear[m] @ centre + np.asarray(shifts, float)[best_shift[m]]
        shift = linear[m] @ warp[:, 2] + offset
        starts.append(np.hstack([linear[m] @ warp[:, :2], shift[:, None]]))
    return starts
