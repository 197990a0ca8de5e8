"""Per-DOF normalisation of 4-DOF pose targets (x, y, z, Rz).

The network regresses normalised poses: each DOF is mapped to roughly [-1, 1] with the centre
and half-width of its sampling range, ``n = (p - centre) / scale``.  Rz is normalised as
``wrap_angle(rz - centre) / scale`` and wrapped again on the way back, so an angle near +-pi
never turns into a target of about +-2 pi / scale.  The methods accept numpy arrays and torch
tensors of shape (4,) or (N, 4) and return the same kind.
"""
import math

import numpy as np
import torch

from cnn_ibvs_ros.core.pose import DOF_NAMES, wrap_angle


def wrap_angle_any(angle):
    """``pose.wrap_angle`` (result in (-pi, pi]) for numpy values and torch tensors alike."""
    if isinstance(angle, torch.Tensor):
        return math.pi - torch.remainder(math.pi - angle, 2.0 * math.pi)
    return wrap_angle(angle)


def _as_array(value):
    return value if isinstance(value, torch.Tensor) else np.asarray(value, dtype=float)


def _with_rz(pose, rz):
    """Copy of ``pose`` whose last column is replaced by ``rz`` (numpy or torch)."""
    if isinstance(pose, torch.Tensor):
        return torch.cat([pose[..., :3], rz], dim=-1)
    return np.concatenate([pose[..., :3], rz], axis=-1)


class PoseNormalizer:
    """Maps physical poses (m, rad) to normalised targets and back.

    ``ranges`` maps each DOF name to ``(low, high)`` in metres / radians: absolute values in
    ``base_link``, normally the sampling ranges of the training set.
    """

    def __init__(self, ranges):
        missing = [name for name in DOF_NAMES if name not in ranges]
        if missing:
            raise ValueError(f'pose ranges lack {missing}; need {list(DOF_NAMES)}')
        lows = np.array([float(ranges[n][0]) for n in DOF_NAMES])
        highs = np.array([float(ranges[n][1]) for n in DOF_NAMES])
        if not (np.all(np.isfinite(lows)) and np.all(np.isfinite(highs)) and np.all(highs > lows)):
            raise ValueError(f'pose ranges must be finite with low < high, got {dict(ranges)}')
        if highs[3] - lows[3] > 2.0 * np.pi + 1e-9:
            raise ValueError('the Rz range must not be wider than 2 pi')
        self.ranges = {n: (float(lo), float(hi)) for n, lo, hi in zip(DOF_NAMES, lows, highs)}
        self.centre = (lows + highs) / 2.0
        self.scale = (highs - lows) / 2.0

    def _params(self, like):
        if isinstance(like, torch.Tensor):
            return (torch.as_tensor(self.centre, dtype=like.dtype, device=like.device),
                    torch.as_tensor(self.scale, dtype=like.dtype, device=like.device))
        return self.centre, self.scale

    def normalize(self, pose):
        """Physical pose(s) -> normalised targets (the Rz offset is wrapped before scaling)."""
        pose = _as_array(pose)
        centre, scale = self._params(pose)
        offset = pose - centre
        return _with_rz(offset, wrap_angle_any(offset[..., 3:])) / scale

    def denormalize(self, normalized):
        """Normalised targets -> physical pose(s), Rz wrapped to (-pi, pi]."""
        normalized = _as_array(normalized)
        centre, scale = self._params(normalized)
        pose = normalized * scale + centre
        return _with_rz(pose, wrap_angle_any(pose[..., 3:]))

    def to_dict(self):
        """Plain-python form (stored in checkpoints)."""
        return {'ranges': {n: list(r) for n, r in self.ranges.items()}}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        return cls(data['ranges'])

    def __eq__(self, other):
        return isinstance(other, PoseNormalizer) and self.ranges == other.ranges

    def __repr__(self):
        return f'PoseNormalizer({self.ranges})'
