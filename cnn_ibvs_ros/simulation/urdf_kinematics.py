"""The robot description (URDF) of the MH5 + camera: parsing and forward kinematics, no ROS.

:class:`UrdfModel` reads a plain URDF (``xml.etree``: links, joints with origin, axis, type
and limits) and computes what robot_state_publisher computes from joint positions: the pose
of every link in the root link (``base_link``) and the parent -> child transform of every
joint.  Rotations are 3x3 matrices; transforms 4x4 homogeneous matrices; quaternions
(x, y, z, w) as in geometry_msgs.
"""
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PACKAGE = 'cnn_ibvs_ros'
URDF_NAME = 'mh5_camera.urdf'
MOVING_TYPES = ('revolute', 'continuous', 'prismatic')


def urdf_path():
    """The shipped URDF: the source tree's ``urdf/`` (pip -e), else the installed share/."""
    source = Path(__file__).resolve().parents[2] / 'urdf' / URDF_NAME
    if source.is_file():
        return source
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        return Path(get_package_share_directory(PACKAGE)) / 'urdf' / URDF_NAME
    except (PackageNotFoundError, OSError) as exc:
        raise FileNotFoundError(f'cannot find {URDF_NAME}: no source tree next to '
                                f'{Path(__file__).parent} and {PACKAGE} not installed ({exc})') from None


def rpy_to_matrix(roll, pitch, yaw):
    """URDF fixed-axis roll, pitch, yaw (about x, then y, then z) -> 3x3 rotation."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def axis_angle_to_matrix(axis, angle):
    """Rotation by ``angle`` (rad) about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def matrix_to_quaternion(rot):
    """3x3 rotation -> unit quaternion (x, y, z, w) with w >= 0."""
    m = np.asarray(rot, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300))
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    q = np.array(q) / np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def quaternion_to_matrix(quat):
    """Quaternion (x, y, z, w) -> 3x3 rotation."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def homogeneous(rot=None, xyz=(0.0, 0.0, 0.0)):
    """4x4 transform from a rotation (identity if None) and a translation."""
    out = np.eye(4)
    if rot is not None:
        out[:3, :3] = rot
    out[:3, 3] = xyz
    return out


def _floats(text, default):
    return [float(v) for v in text.split()] if text else list(default)


@dataclass(frozen=True)
class Joint:
    """One URDF joint: kinematics and limits (rad, rad/s, N m; m for prismatic)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray            # 4x4, parent link -> joint frame at q = 0
    axis: np.ndarray              # unit vector in the joint frame
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    effort: float = math.inf

    @property
    def moving(self):
        """Whether the joint has a position (not fixed/floating/planar)."""
        return self.type in MOVING_TYPES

    def transform(self, q=0.0):
        """4x4 parent link -> child link at joint position ``q``."""
        if self.type in ('revolute', 'continuous'):
            return self.origin @ homogeneous(axis_angle_to_matrix(self.axis, q))
        if self.type == 'prismatic':
            return self.origin @ homogeneous(xyz=self.axis * q)
        return self.origin


class UrdfModel:
    """A URDF's kinematic tree: links, joints, forward kinematics."""

    def __init__(self, xml_text):
        root = ET.fromstring(xml_text)
        if root.tag != 'robot':
            raise ValueError(f'not a URDF: root element <{root.tag}>, expected <robot>')
        self.name = root.get('name', '')
        self.links = tuple(link.get('name') for link in root.findall('link'))
        joints = {}
        for j in root.findall('joint'):
            origin = j.find('origin')
            xyz = _floats(origin.get('xyz') if origin is not None else None, (0, 0, 0))
            rpy = _floats(origin.get('rpy') if origin is not None else None, (0, 0, 0))
            axis = j.find('axis')
            limit = j.find('limit')
            lim = {k: float(limit.get(k)) for k in ('lower', 'upper', 'velocity', 'effort')
                   if limit is not None and limit.get(k) is not None}
            joints[j.get('name')] = Joint(
                name=j.get('name'), type=j.get('type'), parent=j.find('parent').get('link'),
                child=j.find('child').get('link'), origin=homogeneous(rpy_to_matrix(*rpy), xyz),
                axis=np.array(_floats(axis.get('xyz') if axis is not None else None, (1, 0, 0))),
                **lim)
        self.joints = joints
        children = {j.child for j in joints.values()}
        roots = [name for name in self.links if name not in children]
        if len(roots) != 1:
            raise ValueError(f'a URDF has one root link, found {roots}')
        self.root = roots[0]
        self._parent_joint = {j.child: j for j in joints.values()}
        # joints in tree order (every parent before its children)
        order, frontier = [], [self.root]
        while frontier:
            link = frontier.pop(0)
            for j in joints.values():
                if j.parent == link:
                    order.append(j)
                    frontier.append(j.child)
        self.tree_joints = tuple(order)

    @classmethod
    def from_file(cls, path=None):
        """Parse ``path`` (default: the shipped ``mh5_camera.urdf``)."""
        return cls(Path(path or urdf_path()).read_text())

    @property
    def moving_joints(self):
        """Names of the joints with a position, in tree order."""
        return tuple(j.name for j in self.tree_joints if j.moving)

    @property
    def fixed_joints(self):
        """Names of the fixed joints, in tree order."""
        return tuple(j.name for j in self.tree_joints if not j.moving)

    def forward_kinematics(self, positions):
        """4x4 pose in the root link of every link, given {joint name: position}.

        Every moving joint needs a position (KeyError otherwise); extra names are ignored.
        """
        poses = {self.root: np.eye(4)}
        for j in self.tree_joints:
            q = positions[j.name] if j.moving else 0.0
            poses[j.child] = poses[j.parent] @ j.transform(q)
        return poses

    def link_pose(self, link, positions):
        """4x4 pose of ``link`` in the root link."""
        return self.forward_kinematics(positions)[link]

    def chain(self, link):
        """Joints from the root down to ``link``, root first."""
        out = []
        while link != self.root:
            joint = self._parent_joint[link]
            out.append(joint)
            link = joint.parent
        return out[::-1]
