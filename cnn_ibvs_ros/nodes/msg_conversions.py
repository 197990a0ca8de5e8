"""geometry_msgs <-> 4-DOF numpy vectors (x, y, z, Rz) as used on the package's topics.

* Poses (``PoseStamped``): position x, y, z in metres; Rz stored as a pure yaw quaternion
  (0, 0, sin(Rz/2), cos(Rz/2)); reading takes the yaw of any non-zero quaternion (normalised
  first), wrapped to (-pi, pi].
* 4-vectors in ``TwistStamped`` (velocity commands, servo errors): linear.x/y/z and angular.z;
  angular.x = angular.y = 0.

No rclpy here; ``geometry_msgs`` is imported only inside the functions that build messages.
``stamp`` is a builtin_interfaces/Time (e.g. an image's ``header.stamp``); None leaves it zero.
"""
import numpy as np

from cnn_ibvs_ros.core.pose import quaternion_to_yaw, wrap_angle, yaw_to_quaternion


def stamp_to_seconds(stamp):
    """A builtin_interfaces/Time (a header's ``stamp``) in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def _four(values, what):
    vec = np.asarray(values, dtype=float)
    if vec.shape != (4,):
        raise ValueError(f'{what} must have 4 elements (x, y, z, rz), got shape {vec.shape}')
    return vec


def _header(msg, stamp, frame_id):
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id


def pose4_to_pose_stamped(pose4, stamp=None, frame_id='base_link'):
    """PoseStamped for a pose (x, y, z, rz) with Rz as a yaw quaternion."""
    from geometry_msgs.msg import PoseStamped

    x, y, z, rz = _four(pose4, 'pose')
    msg = PoseStamped()
    _header(msg, stamp, frame_id)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(float(rz))
    return msg


def pose_stamped_to_pose4(msg):
    """(4,) array (x, y, z, rz) of a PoseStamped (or Pose); rz is the quaternion's yaw.

    The quaternion need not be normalised; a zero quaternion raises ValueError.  NaNs pass
    through (an all-NaN pose on ``pose_estimate/goal`` means "no goal").
    """
    pose = getattr(msg, 'pose', msg)
    p, q = pose.position, pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    norm = np.linalg.norm(quat)
    if norm == 0.0:
        raise ValueError('orientation quaternion is zero')
    yaw = quaternion_to_yaw(*(quat / norm))
    return np.array([p.x, p.y, p.z, wrap_angle(yaw)])


def twist4_to_twist_stamped(twist4, stamp=None, frame_id='base_link'):
    """TwistStamped with linear.x/y/z and angular.z from (vx, vy, vz, wz); angular.x/y = 0."""
    from geometry_msgs.msg import TwistStamped

    vx, vy, vz, wz = _four(twist4, 'twist')
    msg = TwistStamped()
    _header(msg, stamp, frame_id)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = float(vx), float(vy), float(vz)
    msg.twist.angular.z = float(wz)
    return msg


def twist_stamped_to_twist4(msg):
    """(4,) array (vx, vy, vz, wz) of a TwistStamped (or Twist); angular.x/y are ignored."""
    twist = getattr(msg, 'twist', msg)
    return np.array([twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.z])


# Covariance indices (row-major 6x6: x, y, z, rot x, rot y, rot z) of the four estimated DOF.
COVARIANCE_DIAGONAL = (0, 7, 14, 35)


def estimate_to_pose_cov_stamped(estimate, stamp=None):
    """PoseWithCovarianceStamped of an :class:`~cnn_ibvs_ros.core.estimate.Estimate`.

    frame_id = the estimate's reference frame; the covariance diagonal of x, y, z and yaw holds
    ``estimate.covariance_diagonal()`` (infinite for an invalid estimate); roll and pitch are
    held level by the arm and get variance 0.  NaN poses are published as NaN.
    """
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    _header(msg, stamp, estimate.frame)
    msg.pose.pose = pose4_to_pose_stamped(estimate.pose).pose
    covariance = [0.0] * 36
    for index, value in zip(COVARIANCE_DIAGONAL, estimate.covariance_diagonal()):
        covariance[index] = float(value)
    msg.pose.covariance = covariance
    return msg


def pose_cov_stamped_to_estimate(msg):
    """(pose (4,), valid, variances (4,)) of a PoseWithCovarianceStamped estimate.

    ``valid`` is False when any of the x, y, z, yaw variances is not finite or the pose has a
    NaN; a zero quaternion also reads as invalid (yaw NaN).
    """
    try:
        vec = pose_stamped_to_pose4(msg.pose)
    except ValueError:   # zero quaternion
        p = msg.pose.pose.position
        vec = np.array([p.x, p.y, p.z, np.nan])
    variances = np.array([msg.pose.covariance[i] for i in COVARIANCE_DIAGONAL], dtype=float)
    valid = bool(np.all(np.isfinite(vec)) and np.all(np.isfinite(variances)))
    return vec, valid, variances


def frame_transform_to_msg(transform, stamp, message_type):
    """A geometry_msgs/TransformStamped (``message_type``) of a tf_frames.FrameTransform."""
    msg = message_type()
    msg.header.stamp = stamp
    msg.header.frame_id = transform.parent
    msg.child_frame_id = transform.child
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = transform.translation
    r.x, r.y, r.z, r.w = transform.rotation
    return msg
