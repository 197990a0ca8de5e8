"""The simulator's robot description and TF, as a part of the ``mh5_sim`` node.

:class:`SimTf` declares the node's parameters ``publish_robot_description`` and
``publish_tf`` and publishes what robot_state_publisher would for ``urdf/mh5_camera.urdf``:

- ``robot_description`` (std_msgs/String, reliable + transient local: latched), the URDF;
- ``/tf_static`` (reliable + transient local, one message): the fixed joints, down to
  ``camera_optical_frame``;
- ``/tf`` with every frame, stamped with the frame's sim time: the six moving joints from the
  simulated joint positions;
- the true part pose as ``base_link -> part_truth`` on ``/tf`` (parameter ``part_truth_frame``;
  independent of ``publish_tf``, so it stays when robot_state_publisher publishes the arm).

tf2_msgs is imported lazily: where it is missing (a pip-route venv made without
``tools/build_ros_msgs.py``) one warning is logged and no TF is published.  The transforms
themselves come from :mod:`cnn_ibvs_ros.simulation.tf_frames` (no ROS).
"""
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from cnn_ibvs_ros.nodes.msg_conversions import frame_transform_to_msg
from cnn_ibvs_ros.simulation.tf_frames import PART_TRUTH_FRAME, RobotTransforms, part_transform
from cnn_ibvs_ros.simulation.urdf_kinematics import UrdfModel, urdf_path

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)      # tf2_ros' DynamicBroadcasterQoS

PARAMETERS = {
    'publish_robot_description': (True, 'publish the URDF on robot_description (latched)'),
    'publish_tf': (True, 'publish the arm on /tf and /tf_static (what robot_state_publisher '
                         'would); false when robot_state_publisher runs on the URDF instead'),
    'part_truth_frame': (PART_TRUTH_FRAME, "TF frame of the part's true pose in base_link, "
                                           "on /tf with every frame; '' = not published"),
}


class SimTf:
    """Robot description and TF publishers of the simulator node."""

    def __init__(self, node):
        self._node = node
        for name, (default, text) in PARAMETERS.items():
            node.declare_parameter(name, default, ParameterDescriptor(
                description=text + ' (read at start-up)', read_only=True))
        path = urdf_path()
        text = path.read_text()
        self.robot = RobotTransforms(UrdfModel(text))
        if node.get_parameter('publish_robot_description').value:
            self._description_pub = node.create_publisher(String, 'robot_description', LATCHED)
            self._description_pub.publish(String(data=text))
        self._tf_pub = None
        self._arm = node.get_parameter('publish_tf').value
        self._part_frame = node.get_parameter('part_truth_frame').value
        if self._arm or self._part_frame:
            try:
                from tf2_msgs.msg import TFMessage
            except ImportError:
                node.get_logger().warn(
                    'tf2_msgs is not installed: publishing no TF. On the pip route run '
                    '`.venv/bin/python tools/build_ros_msgs.py` (make venv does); with ROS, '
                    'install ros-jazzy-tf2-msgs')
                return
            from geometry_msgs.msg import TransformStamped
            self._types = TFMessage, TransformStamped
            self._tf_pub = node.create_publisher(TFMessage, '/tf', TF_QOS)
            if self._arm:
                self._static_pub = node.create_publisher(TFMessage, '/tf_static', LATCHED)
            self._static_sent = not self._arm
        node.get_logger().info(
            f'robot description {path.name}: '
            f'{"published" if node.get_parameter("publish_robot_description").value else "not published"}'
            f', arm TF {"on" if self._tf_pub and self._arm else "off"}, part TF '
            f'{repr(self._part_frame) if self._tf_pub and self._part_frame else "off"}')

    @property
    def publishing_tf(self):
        """Whether the arm's TF is being published (publish_tf and tf2_msgs available)."""
        return self._tf_pub is not None and self._arm

    def publish(self, stamp, sim):
        """Publish /tf for the sim's current state (and /tf_static the first time)."""
        if self._tf_pub is None:
            return
        tf_message, transform_stamped = self._types
        if not self._static_sent:
            self._static_pub.publish(tf_message(transforms=[
                frame_transform_to_msg(t, stamp, transform_stamped) for t in self.robot.static()]))
            self._static_sent = True
        frames = self.robot.moving(sim.joint_names, sim.joint_positions()) if self._arm else []
        if self._part_frame and getattr(sim, 'part_present', True):
            part = sim.part_pose() if hasattr(sim, 'part_pose') else sim.block_xy_yaw
            frames.append(part_transform(part, sim.block_top_z, parent=self.robot.root,
                                         child=self._part_frame))
        if frames:
            self._tf_pub.publish(tf_message(transforms=[
                frame_transform_to_msg(t, stamp, transform_stamped) for t in frames]))
