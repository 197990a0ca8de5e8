"""The pose CNN of the paper (Fig. 4) and its two-stream form (Fig. 3).

``PoseNet`` maps one image to a normalised 4-DOF pose; it is built from a plain-python config
(five conv layers with ReLU and max-pooling, three fully connected layers with dropout between
them) so a checkpoint can store and rebuild it.  ``PRESETS`` holds the two configs:

- ``paper``: AlexNet widths as in the paper: conv 96-256-384-384-256, FC 4096-4096-4,
  224x224 input (the 4:3 camera image squeezed to a square, as the paper resized 480x360 to
  224x224), dropout 0.5, no batch norm.
- ``default``: the same five-conv / three-FC structure, narrower, with batch norm and a
  160x120 input that keeps the camera's 4:3 aspect; over 10x faster at batch 1 on a CPU.
  Measured choices (equal CPU time, fresh renders): 160x120 beat 192x144 and 256x192 on all
  four DOF; dropout 0.1 (with augmentation) left the MAE about 1.7x higher, so dropout is 0.

Two heads (``config['head']``, chosen by the training set's label frame):

- ``pose``: 4 outputs, the normalised (x, y, z, Rz) of the paper (Rz over a range < 2 pi); the
  paper's base_link formulation.  Every image counts as valid.
- ``part``: 8 outputs: the part's centre in the camera's heading frame and the standoff
  (normalised), (cos, sin) of the heading and of twice the heading, so the relative heading is
  estimated over the whole circle, and a validity logit: whether the whole part is in view.
  They decode to the camera pose in the part's frame.

``preprocess`` is the one image path used by training, evaluation and the estimator.
``TwoStreamNet`` applies one shared ``PoseNet`` to goal and current image and ends in the
paper's error layer, e = r_c - r* in metres / radians (Rz wrapped).
"""
import copy

import cv2
import numpy as np
import torch
from torch import nn

from cnn_ibvs_ros.learning.normalization import wrap_angle_any

HEAD_OUTPUTS = {'pose': 4, 'part': 8}
VALIDITY_OUTPUT = 7   # index of the part head's validity logit
PIXEL_MEAN = 0.5   # images are fed as (rgb / 255 - PIXEL_MEAN) / PIXEL_STD
PIXEL_STD = 0.25

# Each conv layer: out channels, kernel, stride, padding, max-pool [kernel, stride] or None.
PRESETS = {
    'paper': {
        'input_size': [224, 224],
        'conv': [
            {'out': 96, 'kernel': 11, 'stride': 4, 'padding': 2, 'pool': [3, 2]},
            {'out': 256, 'kernel': 5, 'stride': 1, 'padding': 2, 'pool': [3, 2]},
            {'out': 384, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': None},
            {'out': 384, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': None},
            {'out': 256, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': [3, 2]},
        ],
        'fc': [4096, 4096],
        'dropout': 0.5,
        'batch_norm': False,
    },
    'default': {
        'input_size': [160, 120],
        'conv': [
            {'out': 32, 'kernel': 5, 'stride': 2, 'padding': 2, 'pool': [2, 2]},
            {'out': 64, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': [2, 2]},
            {'out': 96, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': [2, 2]},
            {'out': 128, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': [2, 2]},
            {'out': 128, 'kernel': 3, 'stride': 1, 'padding': 1, 'pool': None},
        ],
        'fc': [256, 256],
        'dropout': 0.0,
        'batch_norm': True,
    },
}
# The crop stage's network (:mod:`cnn_ibvs_ros.learning.crop_stage`): the default's layers on
# a 96x96 crop of the full-resolution image around the part.
PRESETS['crop'] = dict(copy.deepcopy(PRESETS['default']), input_size=[96, 96])


class PoseNet(nn.Module):
    """Single-stream CNN: (N, 3, H, W) preprocessed images -> (N, 4) normalised poses."""

    def __init__(self, config, preset='custom'):
        super().__init__()
        self.config = copy.deepcopy(config)
        self.preset = preset
        width, height = self.input_size
        layers = []
        channels = 3
        for layer in config['conv']:
            layers.append(nn.Conv2d(channels, layer['out'], layer['kernel'], layer['stride'],
                                    layer['padding'], bias=not config['batch_norm']))
            if config['batch_norm']:
                layers.append(nn.BatchNorm2d(layer['out']))
            layers.append(nn.ReLU(inplace=True))
            if layer['pool']:
                layers.append(nn.MaxPool2d(*layer['pool']))
            channels = layer['out']
        self.features = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.features(torch.zeros(1, 3, height, width)).numel()
        if flat == 0:
            raise ValueError(f'input size {width}x{height} is too small for this network')
        head = []
        for hidden in config['fc']:
            head += [nn.Linear(flat, hidden), nn.ReLU(inplace=True), nn.Dropout(config['dropout'])]
            flat = hidden
        if self.head_kind not in HEAD_OUTPUTS:
            raise ValueError(f'unknown head {self.head_kind!r}; one of {sorted(HEAD_OUTPUTS)}')
        head.append(nn.Linear(flat, HEAD_OUTPUTS[self.head_kind]))
        self.head = nn.Sequential(*head)

    @property
    def head_kind(self):
        """'pose' (4 outputs) or 'part' (x, y, z, cos, sin, validity logit)."""
        return self.config.get('head', 'pose')

    @property
    def input_size(self):
        """(width, height) of the images the network takes."""
        return tuple(self.config['input_size'])

    def forward(self, images):
        return self.head(torch.flatten(self.features(images), 1))


def build_network(preset='default', config=None, head='pose'):
    """Return an untrained ``PoseNet`` of a named preset (``config`` overrides its layers)."""
    if preset not in PRESETS:
        raise ValueError(f'unknown network preset {preset!r}; choose one of {sorted(PRESETS)}')
    config = dict(PRESETS[preset] if config is None else config)
    config.setdefault('head', head)
    return PoseNet(config, preset=preset)


def resize_images(images, input_size):
    """uint8 RGB image(s) of any size -> (N, H, W, 3) uint8 array at ``input_size`` (W, H).

    ``images`` is one (H, W, 3) array, an (N, H, W, 3) array or a list of (H, W, 3) arrays.
    Images already at ``input_size`` are passed through untouched (pre-resized caches).
    """
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = images[None]
    width, height = input_size
    out = []
    for i, image in enumerate(images):
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f'image {i}: expected an (H, W, 3) uint8 RGB array, '
                             f'got {image.dtype} of shape {image.shape}')
        if image.shape[:2] != (height, width):
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        out.append(image)
    if not out:
        raise ValueError('no images given')
    return np.stack(out)


def preprocess(images, input_size, device=None):
    """uint8 RGB image(s) (H, W, 3) / (N, H, W, 3) / list, any size -> (N, 3, H, W) float32.

    The one image path of training, evaluation and the estimator: resize to ``input_size``
    (W, H) with area interpolation, then scale to (rgb / 255 - 0.5) / 0.25 on ``device``.
    """
    batch = torch.from_numpy(resize_images(images, input_size)).to(device)
    batch = batch.permute(0, 3, 1, 2).float()
    return (batch * (1.0 / 255.0) - PIXEL_MEAN) * (1.0 / PIXEL_STD)


def pose_error_torch(current, goal):
    """e = r_c - r* (paper eq. 8) on tensors, Rz wrapped as ``pose.pose_error`` does."""
    err = current - goal
    return torch.cat([err[..., :3], wrap_angle_any(err[..., 3:])], dim=-1)


class TwoStreamNet(nn.Module):
    """The paper's two-stream network: one shared ``PoseNet`` and the error layer.

    ``pose(images)`` is the single stream in physical units (m, rad); ``forward(goal,
    current)`` returns ``error(pose(goal), pose(current))``.  The estimator calls ``pose`` and
    caches the goal's result, so both uses share this code.
    """

    def __init__(self, stream, normalizer):
        super().__init__()
        self.stream = stream
        self.normalizer = normalizer

    @property
    def input_size(self):
        return self.stream.input_size

    def decode(self, raw):
        """Raw stream outputs -> ((N, 4) poses in m / rad, (N,) validity probability)."""
        if self.stream.head_kind == 'pose':
            return self.normalizer.denormalize(raw), torch.ones(raw.shape[0], device=raw.device)
        full = torch.atan2(raw[:, 4], raw[:, 3])
        half = 0.5 * torch.atan2(raw[:, 6], raw[:, 5])        # the part's axis, modulo pi
        flip = torch.abs(wrap_angle_any(half - full)) > 0.5 * torch.pi
        rz = wrap_angle_any(half + flip * torch.pi)            # the axis, on full's side
        ab = self.normalizer.denormalize(torch.cat([raw[:, :3], torch.zeros_like(raw[:, :1])],
                                                   dim=1))[:, :3]
        c, s = torch.cos(rz), torch.sin(rz)   # camera in the part frame = -R(rz) (a, b)
        x, y = -(c * ab[:, 0] - s * ab[:, 1]), -(s * ab[:, 0] + c * ab[:, 1])
        return (torch.stack([x, y, ab[:, 2], rz], dim=1),
                torch.sigmoid(raw[:, VALIDITY_OUTPUT]))

    def encode(self, poses):
        """(N, 4) poses (m / rad) -> the 7 regression targets of the head (numpy or torch).

        The part head regresses what the image shows directly: the part's centre (a, b) in the
        camera's heading frame (x = image up, y = left), the standoff, (cos, sin) of the
        heading and (cos, sin) of twice the heading; (a, b) = -R(-rz) (x, y) of the camera in
        the part frame.  Regressing (x, y) itself would ask the network for a product of the
        part's image position and its orientation.  The double angle is the part's axis, which
        its outline shows at once (modulo 180 deg); the single angle only has to tell the two
        ends apart, and the decoder takes the precise angle from the axis.
        """
        if self.stream.head_kind == 'pose':
            return self.normalizer.normalize(poses)
        lib = torch if isinstance(poses, torch.Tensor) else np
        x, y, z, rz = (poses[..., k] for k in range(4))
        c, s = lib.cos(rz), lib.sin(rz)
        ab = lib.stack([-(c * x + s * y), -(-s * x + c * y), z, lib.zeros_like(z)], -1)
        normalized = self.normalizer.normalize(ab)
        return lib.stack([normalized[..., 0], normalized[..., 1], normalized[..., 2], c, s,
                          lib.cos(2 * rz), lib.sin(2 * rz)], -1)

    def outputs(self, images):
        """(N, 3, H, W) preprocessed images -> ((N, 4) poses, (N,) validity probability)."""
        return self.decode(self.stream(images))

    def pose(self, images):
        """(N, 3, H, W) preprocessed images -> (N, 4) poses in m / rad."""
        return self.outputs(images)[0]

    @staticmethod
    def error(goal_pose, current_pose):
        """The error layer: e = r_c - r* with Rz wrapped."""
        return pose_error_torch(current_pose, goal_pose)

    def forward(self, goal, current):
        return self.error(self.pose(goal), self.pose(current))

