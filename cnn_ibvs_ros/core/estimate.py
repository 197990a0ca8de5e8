"""What an estimator returns for one image, and the reference frames estimates live in (no ROS).

Every estimator (the CNN of :mod:`cnn_ibvs_ros.learning.checkpoint`, the classical baseline) maps an image
to an :class:`Estimate`: a 4-DOF camera pose (x, y, z, Rz) in a *reference frame*, whether it may
be trusted, and how sure it is.  The servo error is e = r_c - r* of two estimates in the same
reference frame:

* ``part`` (:data:`PART_FRAME`): the camera pose relative to the part (the default models).
  x, y: the optical centre in the part's frame (origin at the part centre on the platform, x
  along the part's long side), z: height of the optical centre above the part's top face, Rz:
  heading of the image's "up" direction relative to the part's x axis, over the whole circle.
* ``base_link``: the paper's formulation, the camera pose in the robot base frame.
* ``goal_camera``: the classical baseline; the pose of the current camera relative to the goal
  camera (the goal's own estimate is the zero pose).

On ROS topics (see :mod:`cnn_ibvs_ros.nodes.msg_conversions`) an estimate is a
``geometry_msgs/PoseWithCovarianceStamped`` whose ``header.frame_id`` is the reference frame:
a valid estimate carries finite variances for x, y, z and yaw (``variances / confidence``), an
invalid one infinite variances, and consumers must not act on it.
"""
import dataclasses
import math

import numpy as np

PART_FRAME = 'part'
BASE_FRAME = 'base_link'
GOAL_CAMERA_FRAME = 'goal_camera'
CAMERA_FRAME = 'camera_optical_frame'


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One image's estimate.

    pose: (4,) x, y, z (m), rz (rad) in the reference frame ``frame``.
    valid: whether the part is in view and the pose may be acted on.
    confidence: 0..1, how sure the estimator is that the part is (fully) in view.
    variances: (4,) expected squared error of x, y, z (m^2) and rz (rad^2) of a valid estimate.
    reason: for an invalid estimate, why (shown in diagnostics); '' otherwise.
    """

    pose: np.ndarray
    valid: bool
    confidence: float
    frame: str
    variances: np.ndarray = dataclasses.field(
        default_factory=lambda: np.full(4, 1e-6))
    reason: str = ''

    def covariance_diagonal(self):
        """(4,) variances published with the pose: variances / confidence, inf when invalid."""
        if not self.valid or not np.all(np.isfinite(self.pose)):
            return np.full(4, math.inf)
        return np.asarray(self.variances, dtype=float) / max(float(self.confidence), 1e-3)


def heading_rotation(v_xy, angle):
    """Rotate 2-D vector(s) ``v_xy`` (..., 2) by ``angle`` (rad) counter-clockwise."""
    c, s = math.cos(angle), math.sin(angle)
    v = np.asarray(v_xy, dtype=float)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def reference_to_optical(velocity, current_rz):
    """A 4-DOF velocity (vx, vy, vz, wz) in a reference frame's axes -> ``camera_optical_frame``.

    ``current_rz`` is the camera's heading in that reference frame (the current estimate's Rz).
    The camera looks straight down: its heading frame (x = image up, z = up) is the reference
    frame turned by ``current_rz``; optical x = -heading y, optical y = -heading x, optical
    z = -up, and a turn about optical z is a turn about -up.  Returns (vx, vy, vz, wz) in the
    optical frame, ready for a TwistStamped with ``frame_id = camera_optical_frame``.
    """
    v = np.asarray(velocity, dtype=float)
    heading = heading_rotation(v[:2], -float(current_rz))
    return np.array([-heading[1], -heading[0], -v[2], -v[3]])
