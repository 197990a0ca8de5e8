"""4-DOF poses (x, y, z, Rz) as used throughout the package.

A pose is a numpy array of shape (4,) (or (N, 4)): x, y, z in metres in ``base_link`` and
Rz, the rotation about the base z axis, in radians.  Rz is kept in (-pi, pi].
"""
import math

import numpy as np

DOF_NAMES = ('x', 'y', 'z', 'rz')
DISPLAY_UNITS = ('mm', 'mm', 'mm', 'deg')
# m -> mm for x, y, z and rad -> deg for Rz
DISPLAY_SCALE = np.array([1e3, 1e3, 1e3, 180.0 / np.pi])


def pose4_from_site(pos, xmat):
    """(x, y, z, Rz) of a camera's optical frame (REP 103: z forward, y down in the image) given
    its position and 3x3 rotation (flattened ok): Rz is the heading of the image's "up" (-y)."""
    rot = np.asarray(xmat, dtype=float).reshape(3, 3)
    up = -rot[:, 1]
    return np.array([pos[0], pos[1], pos[2], np.arctan2(up[1], up[0])])


def wrap_angle(angle):
    """Wrap an angle (scalar or array, radians) to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def to_display_units(values):
    """(..., 4) poses or errors in m / rad -> mm for x, y, z and degrees for Rz."""
    return np.asarray(values, dtype=float) * DISPLAY_SCALE


def pose_error(current, goal):
    """Return e = r_c - r* (paper eq. 8) with the Rz component wrapped to (-pi, pi]."""
    err = np.asarray(current, dtype=float) - np.asarray(goal, dtype=float)
    err[..., 3] = wrap_angle(err[..., 3])
    return err


def yaw_to_quaternion(yaw):
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(x, y, z, w):
    """Rotation about z of a quaternion (x, y, z, w) (its yaw in a ZYX decomposition)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
