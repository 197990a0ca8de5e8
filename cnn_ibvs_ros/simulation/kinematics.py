"""Camera kinematics of the MH5 model: forward kinematics, Cartesian DLS control, IK.

Works on a MuJoCo model/data pair that is used for kinematics only (never stepped), so
planning never disturbs the physics.  The camera frame is the site ``camera_optical_frame``
(REP 103: z forward, x right, y down in the image).  Its 4-DOF pose is (x, y, z, Rz): the
optical centre in ``base_link`` and the heading of the image's "up" direction (-y optical)
about base z, which equals S + T when the camera looks straight down with R = 0.
"""
from dataclasses import dataclass

import mujoco
import numpy as np

from cnn_ibvs_ros.core.pose import pose4_from_site, wrap_angle

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
CAMERA_SITE = 'camera_optical_frame'
DOWN = np.array([0.0, 0.0, -1.0])


def _cross(a, b):
    """a x b of two 3-vectors (np.cross costs ~30x as much on vectors this small)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def tilt_of(xmat):
    """Angle (rad) between the camera's optical axis and straight down."""
    axis = np.asarray(xmat, dtype=float).reshape(3, 3)[:, 2]
    return float(np.arccos(np.clip(axis @ DOWN, -1.0, 1.0)))


@dataclass
class JointLimits:
    """Position and velocity limits of the six joints (rad, rad/s)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray


# Max joint speeds of the MH5 (rad/s), from the facts file: S, L, U, R, B, T.
MH5_JOINT_SPEED = np.array([6.562, 6.109, 6.981, 7.854, 7.854, 12.566])


class CameraKinematics:
    """FK, Jacobian, damped least-squares velocity control and IK of the camera site."""

    def __init__(self, model, damping=0.02, tilt_gain=20.0, limit_margin=0.02,
                 joint_speed_fraction=1.0):
        self.model = model
        self.data = mujoco.MjData(model)
        self.site = model.site(CAMERA_SITE).id
        self.qadr = np.array([model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self.dadr = np.array([model.joint(n).dofadr[0] for n in JOINT_NAMES])
        ranges = np.array([model.joint(n).range for n in JOINT_NAMES])
        self.limits = JointLimits(ranges[:, 0] + limit_margin, ranges[:, 1] - limit_margin,
                                  MH5_JOINT_SPEED * joint_speed_fraction)
        self.damping = damping
        self.tilt_gain = tilt_gain
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def _set(self, q):
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def site_frame(self, q):
        """Position (3,) and rotation (3, 3) of the camera site at joint positions ``q``."""
        self._set(q)
        return (self.data.site_xpos[self.site].copy(),
                self.data.site_xmat[self.site].reshape(3, 3).copy())

    def pose(self, q):
        """4-DOF camera pose at joint positions ``q``."""
        pos, rot = self.site_frame(q)
        return pose4_from_site(pos, rot)

    def jacobian(self, q=None):
        """6x6 camera-site Jacobian [linear; angular] in base_link at ``q`` (None: at the
        joint positions of the last call)."""
        if q is not None:
            self._set(q)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
        return np.vstack([self._jacp[:, self.dadr], self._jacr[:, self.dadr]])

    def _dls(self, jac, twist, free):
        j = jac * free
        jjt = j @ j.T + (self.damping ** 2) * np.eye(6)
        return j.T @ np.linalg.solve(jjt, twist)

    def joint_velocity(self, q, linear, wz, dt, frame=None):
        """Joint velocities realising a camera twist (linear xyz, wz) while holding it level.

        Damped least squares on the full 6-D twist whose roll/pitch part corrects any tilt
        back to straight down.  Joints that would cross a position limit within ``dt`` are
        frozen and the solve is repeated without them; the result is scaled down uniformly
        (direction kept) to respect every joint's speed limit.  ``frame``: what
        ``site_frame(q)`` just returned, with no other kinematics call since (spares a pass).
        """
        _, rot = self.site_frame(q) if frame is None else frame
        tilt_fix = self.tilt_gain * _cross(rot[:, 2], DOWN)
        twist = np.concatenate([linear, [tilt_fix[0], tilt_fix[1], wz]])
        jac = self.jacobian()     # (at q: set by site_frame(q))
        free = np.ones(6)
        for _ in range(3):
            qdot = self._dls(jac, twist, free)
            nxt = q + qdot * dt
            blocked = ((nxt < self.limits.lower) & (qdot < 0)) | ((nxt > self.limits.upper) & (qdot > 0))
            if not blocked.any():
                break
            free[blocked] = 0.0
        qdot = qdot * free
        scale = np.max(np.abs(qdot) / self.limits.velocity)
        return qdot / scale if scale > 1.0 else qdot

    def solve_ik(self, pose, q0, iterations=200, tol=1e-9):
        """Joint positions putting the camera at 4-DOF ``pose``, looking straight down.

        Damped Gauss-Newton from ``q0``.  Raises ValueError when no solution inside the joint
        limits reaches the pose to 0.1 mm / 0.01 deg.
        """
        target_pos = np.asarray(pose[:3], dtype=float)
        c, s = np.cos(pose[3]), np.sin(pose[3])
        # Optical frame looking down with image-up at heading Rz: y_opt = -(c, s, 0).
        target_rot = np.array([[s, -c, 0.0], [-c, -s, 0.0], [0.0, 0.0, -1.0]])
        q = np.array(q0, dtype=float)
        for _ in range(iterations):
            pos, rot = self.site_frame(q)
            err_rot = 0.5 * sum(_cross(rot[:, i], target_rot[:, i]) for i in range(3))
            err = np.concatenate([target_pos - pos, err_rot])
            if err @ err < tol ** 2:
                break
            q = np.clip(q + self._dls(self.jacobian(q), err, np.ones(6)),
                        self.limits.lower, self.limits.upper)
        reached = self.pose(q)
        dpos = np.abs(reached[:3] - target_pos).max()
        drz = abs(wrap_angle(reached[3] - pose[3]))
        if dpos > 1e-4 or drz > np.radians(0.01) or tilt_of(self.site_frame(q)[1]) > 1e-4:
            raise ValueError(f'pose {np.round(pose, 4).tolist()} is not reachable inside the '
                             f'joint limits (residual {dpos * 1000:.2f} mm, '
                             f'{np.degrees(drz):.3f} deg)')
        return q
