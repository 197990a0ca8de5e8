"""The transforms the simulator publishes on TF, computed without ROS.

:class:`RobotTransforms` is what robot_state_publisher computes from a URDF and joint
positions: one parent -> child transform per fixed joint (``/tf_static``, sent once) and per
moving joint (``/tf``, sent with every joint state).  :func:`part_transform` is the true pose of
the part as the frame ``part_truth``: origin at the part's centre on its top face, x along its
long side, z up (the frame :func:`cnn_ibvs_ros.simulation.sim.part_relative_pose` measures in).
"""
import math
from dataclasses import dataclass

import numpy as np

from cnn_ibvs_ros.simulation.urdf_kinematics import matrix_to_quaternion

PART_TRUTH_FRAME = 'part_truth'


@dataclass(frozen=True)
class FrameTransform:
    """The pose of ``child`` in ``parent``: translation (m) and quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple
    rotation: tuple

    @classmethod
    def from_matrix(cls, parent, child, matrix):
        """From a 4x4 homogeneous parent -> child transform."""
        m = np.asarray(matrix, dtype=float)
        return cls(parent, child, tuple(float(v) for v in m[:3, 3]),
                   tuple(float(v) for v in matrix_to_quaternion(m[:3, :3])))


class RobotTransforms:
    """robot_state_publisher's output for a :class:`~cnn_ibvs_ros.simulation.urdf_kinematics.UrdfModel`."""

    def __init__(self, model):
        self.model = model
        self._static = tuple(FrameTransform.from_matrix(j.parent, j.child, j.transform())
                             for j in model.tree_joints if not j.moving)
        self._moving = tuple(j for j in model.tree_joints if j.moving)

    @property
    def root(self):
        """The URDF's root link (``base_link``)."""
        return self.model.root

    def static(self):
        """Transforms of the fixed joints (for ``/tf_static``)."""
        return list(self._static)

    def moving(self, names, positions):
        """Transforms of the moving joints at joint positions (for ``/tf``).

        ``names``/``positions`` as in sensor_msgs/JointState; a moving joint missing from
        ``names`` raises KeyError (robot_state_publisher would leave its subtree stale).
        """
        q = dict(zip(names, (float(p) for p in positions)))
        missing = [j.name for j in self._moving if j.name not in q]
        if missing:
            raise KeyError(f'no position for joint(s) {missing}')
        return [FrameTransform.from_matrix(j.parent, j.child, j.transform(q[j.name]))
                for j in self._moving]


def part_transform(xy_yaw, top_z, parent='base_link', child=PART_TRUTH_FRAME):
    """The part frame: centre (x, y) on its top face at height ``top_z``, turned by yaw about z."""
    x, y, yaw = (float(v) for v in xy_yaw)
    return FrameTransform(parent, child, (x, y, float(top_z)),
                          (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)))


def estimated_part_transform(camera_in_part, parent='camera_optical_frame', child='part'):
    """The part seen from the camera: ``parent`` (the optical frame) -> ``child`` (the part).

    ``camera_in_part`` is a part-frame estimate (x, y, z, Rz) of a camera looking straight
    down (:mod:`cnn_ibvs_ros.core.estimate`); chained behind base_link -> camera_optical_frame it
    gives base_link -> part, the estimated part pose a task stack plans its grasp from.
    """
    x, y, z, rz = (float(v) for v in camera_in_part)
    c, s = math.cos(rz), math.sin(rz)
    camera = np.array([[s, -c, 0.0], [-c, -s, 0.0], [0.0, 0.0, -1.0]])   # optical axes in part
    matrix = np.eye(4)
    matrix[:3, :3] = camera.T
    matrix[:3, 3] = -camera.T @ np.array([x, y, z])
    return FrameTransform.from_matrix(parent, child, matrix)
