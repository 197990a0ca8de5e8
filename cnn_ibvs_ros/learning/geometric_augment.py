"""Geometric augmentation of part-relative training images, with the labels it implies.

Two image changes whose pose is known exactly for a camera looking straight down (the
principal point at the image centre, as the simulator's camera):

- a **half turn** (the image rotated 180 deg about its centre) is the camera turned 180 deg
  about its optical axis: same position, heading + pi;
- a **zoom-in** by ``s`` about the principal point is the camera moved down its optical axis
  until the part's top is ``s`` times nearer: same x, y and heading, standoff z / s.  (The
  platform, 12 mm below the top, then scales by a factor within 0.2 % of ``s``: well under
  a pixel.)

A zoom-in can push a visible part out of the frame; :func:`zoom_factors` gives such images
(and those whose z / s would leave the trained range) no zoom, so every label stays true,
validity included: a part-less or cut-part negative stays one when zoomed in.
"""
import hashlib
import math

import cv2
import numpy as np

from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning.dataset import CACHE_DIR, cached_array
from cnn_ibvs_ros.simulation.sim import BLOCK_HEIGHT, PART_CORNERS

MAX_ZOOM = 1.15


def half_turn_images(images):
    """(N, H, W, 3) images rotated by 180 deg (a view, no copy)."""
    return images[:, ::-1, ::-1]


def half_turn_poses(poses):
    """Part-frame camera poses (N, 4) of the half-turned images: heading + pi."""
    turned = np.array(poses, dtype=float, copy=True)
    turned[:, 3] = wrap_angle(turned[:, 3] + math.pi)
    return turned


def project_part_points(points, poses, intrinsics):
    """(N, P, 2) pixel (u, v) of ``points`` (P, 3: m in the part's frame, z above the
    platform) seen from part-frame ``poses`` (N, 4).

    Poses as the part datasets' labels: the camera's optical centre in the part frame, z above
    the part's top face, heading rz; the camera looks straight down (image up = heading x).
    """
    poses = np.asarray(poses, dtype=float)
    points = np.asarray(points, float) - np.array([0.0, 0.0, BLOCK_HEIGHT])   # origin on top
    d = points[None, :, :] - poses[:, None, :3]                   # (N, P, 3)
    c, s = np.cos(poses[:, 3])[:, None], np.sin(poses[:, 3])[:, None]
    heading_x = c * d[..., 0] + s * d[..., 1]            # R(-rz): into the heading frame
    heading_y = -s * d[..., 0] + c * d[..., 1]
    depth = -d[..., 2]
    u = intrinsics['fx'] * (-heading_y) / depth + intrinsics['cx']   # optical x = -heading y
    v = intrinsics['fy'] * (-heading_x) / depth + intrinsics['cy']   # optical y = -heading x
    return np.stack([u, v], axis=-1)


def project_part_corners(poses, intrinsics):
    """(N, 8, 2) pixel (u, v) of the part's bounding-box corners seen from part-frame ``poses``
    (as :func:`project_part_points`)."""
    return project_part_points(PART_CORNERS, poses, intrinsics)


def zoom_factors(poses, valid, intrinsics, z_min, rng, max_zoom=MAX_ZOOM):
    """(N,) zoom-ins drawn in [1, max_zoom]; 1 where a valid part would leave the frame or
    z / s would fall below ``z_min``."""
    poses = np.asarray(poses, dtype=float)
    factors = rng.uniform(1.0, max_zoom, len(poses))
    factors = np.minimum(factors, np.maximum(poses[:, 2] / z_min, 1.0))
    uv = project_part_corners(poses, intrinsics)
    centre = np.array([intrinsics['cx'], intrinsics['cy']])
    zoomed = centre + factors[:, None, None] * (uv - centre)
    inside = np.all((zoomed >= 0.0) & (zoomed <= np.array([intrinsics['width'] - 1,
                                                            intrinsics['height'] - 1])),
                    axis=(1, 2))
    factors[np.asarray(valid, bool) & ~inside] = 1.0
    return factors


def zoom_image(image, factor, intrinsics):
    """``image`` zoomed in by ``factor`` about the principal point (same size)."""
    if factor == 1.0:
        return image
    cx, cy = intrinsics['cx'], intrinsics['cy']
    matrix = np.array([[factor, 0.0, (1.0 - factor) * cx], [0.0, factor, (1.0 - factor) * cy]])
    return cv2.warpAffine(image, matrix, (image.shape[1], image.shape[0]),
                          flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def zoom_poses(poses, factors):
    """Part-frame camera poses of the zoomed images: standoff z / factor."""
    zoomed = np.array(poses, dtype=float, copy=True)
    zoomed[:, 2] /= np.asarray(factors, dtype=float)
    return zoomed


def zoomed_images(data, factors, resize, size, progress=True):
    """(N, H, W, 3) uint8: each full-resolution image of ``data`` zoomed, then resized to
    ``size``; cached in the dataset's ``cache/`` under a name of the factors' hash."""
    from tqdm import tqdm
    key = hashlib.sha256(np.asarray(factors, np.float64).tobytes()).hexdigest()[:16]
    intrinsics = data.metadata['intrinsics']

    def build():
        out = np.empty((len(data), size[1], size[0], 3), np.uint8)
        for i in tqdm(range(len(data)), desc=f'zoom {data.directory.name}', unit='img',
                      disable=not progress, leave=False):
            out[i] = resize(zoom_image(data.image(i), float(factors[i]), intrinsics), size)[0]
        return out

    return cached_array(data.directory / CACHE_DIR / f'{size[0]}x{size[1]}_zoom_{key}.npy',
                        (len(data), size[1], size[0], 3), build)
