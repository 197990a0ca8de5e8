"""A second network on a full-resolution crop around the part: the CNN's estimate refined.

The first network sees the whole scene at 160x120, where the part is ~27 px long: z (its
apparent size) and validity (is that the part?) are its weakest outputs, and under a light or
a surface it was not trained on both go wrong on frames that show the part plainly.  The crop
stage looks again where the first network puts the part: a square window of the full-resolution
image, :data:`EXTENT` (0.10 m) of the part's top plane wide, centred on the part's estimated
centre and sized by the estimated standoff, so the part always fills about the same share of
the crop's :data:`SIZE` x :data:`SIZE` input (about 55 px long, twice the first network's).
The crop network (same structure as the first, ``crop`` preset) regresses what the crop shows:

- the part's centre in the crop, (du, dv) as fractions of its width (the crop's error),
- log(standoff / the crop's standoff) (the first network's z error, as a ratio),
- the heading as the part head does ((cos, sin) of it and of twice it),
- whether the whole part is in view with its centre in the crop's middle (a validity logit).

:class:`CropStageEstimator` runs ``passes`` crops, each centred on the last one's estimate,
and its validity decides: a frame whose first-network confidence is below
``min_cnn_confidence`` (garbage, an empty view) is not looked at again.  It has the estimator
interface of :class:`~cnn_ibvs_ros.learning.checkpoint.PoseEstimator`, so
:class:`~cnn_ibvs_ros.learning.part_alignment.PartAlignedEstimator` can take it as its coarse
stage.
"""
import math
from pathlib import Path

import cv2
import numpy as np
import torch

from cnn_ibvs_ros.core.estimate import PART_FRAME, Estimate
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning.checkpoint import (CheckpointError, expected_variances,
                                              load_checkpoint, optimized_for_cpu,
                                              resolve_device)
from cnn_ibvs_ros.learning.classical import scale_intrinsics
from cnn_ibvs_ros.learning.network import PRESETS, preprocess

EXTENT = 0.10      # m of the part's top plane the crop spans
SIZE = PRESETS['crop']['input_size'][0]     # px, the crop network's square input
OFFSET_SCALE = 0.15    # (du, dv) normalised by this (fractions of the crop's width)
LOG_DEPTH_SCALE = 0.10     # log(standoff ratio) normalised by this
MAX_CENTRE_OFFSET = 0.2    # a crop counts as valid while the part's centre is this close
DEPTH_LIMITS = (0.1, 1.0)  # m: standoffs a crop is taken at (outside: not looked at)
# A scan of the whole image (CropStageEstimator.scan): crops this share of their width apart (a
# crop is valid with the part's centre within MAX_CENTRE_OFFSET of its middle), and the most
# confident ones looked at again.
SCAN_STRIDE, SCAN_KEEP = 0.35, 3
DEFAULT_CROP_MODEL_PATH = Path(__file__).parent / 'models' / 'crop.pt'


def part_centre_pixel(pose, intrinsics):
    """((u, v) pixel of the part's top-face centre, its depth (m)) seen from part-frame
    ``pose`` (x, y, z above the top face, rz; the camera looking straight down)."""
    x, y, z, rz = (float(v) for v in pose)
    c, s = math.cos(rz), math.sin(rz)
    heading_x, heading_y = -(c * x + s * y), -(-s * x + c * y)     # R(-rz) (-x, -y)
    return (np.array([intrinsics['fx'] * -heading_y / z + intrinsics['cx'],
                      intrinsics['fy'] * -heading_x / z + intrinsics['cy']]), z)


def crop_width(depth, intrinsics):
    """Width (px of the full image) of a crop taken at standoff ``depth``."""
    return intrinsics['fx'] * EXTENT / depth


def take_crop(image, centre, depth, intrinsics, size=SIZE):
    """The (size, size, 3) uint8 crop of ``image`` centred on pixel ``centre`` for a part at
    ``depth``; black where it leaves the image."""
    scale = size / crop_width(depth, intrinsics)
    shift = (size - 1) / 2.0 - scale * np.asarray(centre, float)
    matrix = np.array([[scale, 0.0, shift[0]], [0.0, scale, shift[1]]])
    return cv2.warpAffine(image, matrix, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)


def crop_labels(pose, centre, depth, intrinsics):
    """(du, dv, log depth ratio, rz) of the part seen from ``pose`` in a crop at (centre,
    depth): the crop network's targets before normalisation."""
    uv, true_depth = part_centre_pixel(pose, intrinsics)
    du, dv = (uv - np.asarray(centre, float)) / crop_width(depth, intrinsics)
    return np.array([du, dv, math.log(true_depth / depth), float(pose[3])])


def pose_from_crop(label, centre, depth, intrinsics):
    """Inverse of :func:`crop_labels`: the part-frame camera pose of a crop's (du, dv, log
    depth ratio, rz)."""
    du, dv, log_ratio, rz = (float(v) for v in label)
    uv = np.asarray(centre, float) + np.array([du, dv]) * crop_width(depth, intrinsics)
    z = depth * math.exp(log_ratio)
    heading_y = -(uv[0] - intrinsics['cx']) * z / intrinsics['fx']
    heading_x = -(uv[1] - intrinsics['cy']) * z / intrinsics['fy']
    c, s = math.cos(rz), math.sin(rz)
    return np.array([-(c * heading_x - s * heading_y), -(s * heading_x + c * heading_y), z,
                     wrap_angle(rz)])


def encode_crop_labels(labels):
    """(N, 4) crop labels -> (N, 7) regression targets (float32)."""
    labels = np.asarray(labels, float)
    rz = labels[:, 3]
    return np.stack([labels[:, 0] / OFFSET_SCALE, labels[:, 1] / OFFSET_SCALE,
                     labels[:, 2] / LOG_DEPTH_SCALE, np.cos(rz), np.sin(rz),
                     np.cos(2 * rz), np.sin(2 * rz)], axis=1).astype(np.float32)


def decode_crop_outputs(raw):
    """(N, 8) raw crop-network outputs -> ((N, 4) crop labels, (N,) validity probability);
    the heading from the part's axis (twice the angle) on the full angle's side."""
    raw = np.asarray(raw, float)
    full = np.arctan2(raw[:, 4], raw[:, 3])
    half = 0.5 * np.arctan2(raw[:, 6], raw[:, 5])
    flip = np.abs(wrap_angle(half - full)) > 0.5 * math.pi
    labels = np.stack([raw[:, 0] * OFFSET_SCALE, raw[:, 1] * OFFSET_SCALE,
                       raw[:, 2] * LOG_DEPTH_SCALE, wrap_angle(half + flip * math.pi)], axis=1)
    return labels, 1.0 / (1.0 + np.exp(-raw[:, 7]))


def half_turn_crops(crops, labels):
    """Crops turned by 180 deg about their centre and their labels (centre offset negated,
    heading + pi): the same crop of a camera turned about its optical axis."""
    turned = np.array(labels, float, copy=True)
    turned[:, :2] *= -1.0
    turned[:, 3] = wrap_angle(turned[:, 3] + math.pi)
    return crops[:, ::-1, ::-1], turned


class CropStageEstimator:
    """The first network's estimate refined by the crop network (see the module docstring).

    cnn: the first stage, a part-relative :class:`~cnn_ibvs_ros.learning.checkpoint.PoseEstimator`.
    crop_net: the crop network (a ``PoseNet`` of the ``crop`` preset, eval mode).
    intrinsics: the camera (other image sizes are the same camera resized).
    passes: crops per frame, each centred on the last one's estimate.
    min_cnn_confidence: least first-stage confidence for a second look.
    min_confidence: least crop-network validity of a valid estimate.
    variances: published variances (m^2, m^2, m^2, rad^2) of a valid estimate (loaded: from
        the crop checkpoint's validation MAE, as the first network's).
    optimize: on the CPU, run the crop network as an inference-optimised TorchScript
        (:func:`~cnn_ibvs_ros.learning.checkpoint.optimized_for_cpu`).
    """

    def __init__(self, cnn, crop_net, intrinsics, passes=2, min_cnn_confidence=0.1,
                 min_confidence=0.5, variances=(2e-3 ** 2, 2e-3 ** 2, 5e-3 ** 2, 0.05 ** 2),
                 optimize=True):
        if cnn.reference_frame != PART_FRAME:
            raise ValueError(f"the crop stage needs a part-relative model (frame "
                             f"'{PART_FRAME}'), got frame '{cnn.reference_frame}'")
        if passes < 1:
            raise ValueError(f'passes must be >= 1, got {passes}')
        self.cnn, self.crop_net = cnn, crop_net
        self.intrinsics = dict(intrinsics)
        self.passes = int(passes)
        self.min_cnn_confidence = float(min_cnn_confidence)
        self.min_confidence = float(min_confidence)
        self.variances = np.asarray(variances, float)
        self.device = next(crop_net.parameters()).device
        self._forward = crop_net
        if optimize and self.device.type == 'cpu':   # (same outputs, less time; else eager)
            self._forward = optimized_for_cpu(crop_net, (SIZE, SIZE)) or crop_net

    def __getattr__(self, name):
        return getattr(self.cnn, name)

    @property
    def reference_frame(self):
        return PART_FRAME

    def refine(self, image, pose, intrinsics, passes):
        """(pose, validity probability) of ``passes`` crops of ``image`` (its camera:
        ``intrinsics``) from the first ``pose``, each centred on the last one's estimate."""
        confidence = 0.0
        for _ in range(passes):
            centre, depth = part_centre_pixel(pose, intrinsics)
            if not (DEPTH_LIMITS[0] <= depth <= DEPTH_LIMITS[1] and np.all(np.isfinite(centre))):
                return pose, 0.0
            crop = take_crop(image, centre, depth, intrinsics)
            with torch.inference_mode():
                raw = self._forward(preprocess(crop, (SIZE, SIZE), self.device))
            raw = raw.to('cpu', torch.float64).numpy()
            labels, validity = decode_crop_outputs(raw)
            pose, confidence = pose_from_crop(labels[0], centre, depth, intrinsics), \
                float(validity[0])
        return pose, confidence

    def estimate(self, image):
        """The refined :class:`~cnn_ibvs_ros.core.estimate.Estimate` of one image."""
        image = np.asarray(image)
        first = self.cnn.estimate(image)
        if first.confidence < self.min_cnn_confidence:
            return first
        return self._estimate(image, first.pose, self.passes)

    def estimate_near(self, image, pose):
        """The estimate of one crop centred on ``pose`` (a pose known to a few millimetres,
        a tracked one): the first network is not run."""
        return self._estimate(np.asarray(image), pose, 1)

    def scan(self, image, depth, keep=SCAN_KEEP):
        """The valid estimates, most confident first, of the part anywhere in ``image`` seen
        from standoff ``depth`` (m, known: the arm's): crops tiled over the whole image
        :data:`SCAN_STRIDE` of their width apart, in one batch, then the ``keep`` most
        confident looked at again by a crop centred on each one's estimate (whose validity
        decides).  For frames where the first network misplaces the part: under a light it
        was not trained in it can be centimetres off while the crop there shows the part."""
        image = np.asarray(image)
        k = self._camera(image)
        if not DEPTH_LIMITS[0] <= depth <= DEPTH_LIMITS[1]:
            return []
        step = SCAN_STRIDE * crop_width(depth, k)
        height, width = image.shape[:2]
        centres = [(u, v) for v in np.arange(step / 2, height, step)
                   for u in np.arange(step / 2, width, step)]
        crops = np.stack([take_crop(image, centre, depth, k) for centre in centres])
        with torch.inference_mode():       # (a batch: the eager network)
            raw = self.crop_net(preprocess(crops, (SIZE, SIZE), self.device))
        labels, validity = decode_crop_outputs(raw.to('cpu', torch.float64).numpy())
        found = [self._estimate(image, pose_from_crop(labels[i], centres[i], depth, k), 1)
                 for i in np.argsort(-validity)[:keep]]
        return sorted((e for e in found if e.valid), key=lambda e: -e.confidence)

    def _camera(self, image):
        """The intrinsics of ``image`` (the camera's, resized to its size)."""
        k = self.intrinsics
        if (image.shape[1], image.shape[0]) != (k['width'], k['height']):
            k = scale_intrinsics(k, image.shape[1], image.shape[0])
        return k

    def _estimate(self, image, pose, passes):
        pose, confidence = self.refine(image, pose, self._camera(image), passes)
        reason, outside = '', self.cnn.outside_trained_range(pose)
        if confidence < self.min_confidence:
            reason = (f'part not (fully) in view: crop confidence {confidence:.2f} < '
                      f'{self.min_confidence:.2f}')
        elif outside:
            reason = f'pose outside the trained range in {", ".join(outside)}'
        return Estimate(pose, not reason, confidence, PART_FRAME, self.variances, reason)

    estimate_goal = estimate


def load_crop_stage(cnn, path=None, device='auto', **options):
    """:class:`CropStageEstimator` of the first stage ``cnn`` and the crop checkpoint at
    ``path`` (None or '' -> the shipped one); ``options`` as the class takes them.  Raises
    CheckpointError for a checkpoint that is not a crop stage."""
    path = Path(path) if path else DEFAULT_CROP_MODEL_PATH
    model, info = load_checkpoint(path, device=resolve_device(device))
    meta = info.get('metadata', {})
    if meta.get('stage') != 'crop':
        raise CheckpointError(f'{path}: not a crop-stage checkpoint (train one with '
                              f'`cnn_ibvs train-crop`)')
    options.setdefault('variances', expected_variances(meta))
    return CropStageEstimator(cnn, model.stream.eval(), meta['intrinsics'], **options)
