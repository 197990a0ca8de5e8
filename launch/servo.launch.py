"""Bring up the CNN visual-servo loop: MH5 simulator (optional), pose estimator, servo controller.

Simulated arm (default)::

    ros2 launch cnn_ibvs_ros servo.launch.py

Real camera and arm (the driver publishes the image and consumes cmd_twist)::

    ros2 launch cnn_ibvs_ros servo.launch.py start_sim:=false \\
        camera_topic:=/camera/color/image_raw model_path:=/path/to/model.pt

With robot_state_publisher (installed with ROS) publishing the arm's TF from the URDF instead
of the simulator::

    ros2 launch cnn_ibvs_ros servo.launch.py robot_state_publisher:=true

``ros2 launch cnn_ibvs_ros servo.launch.py --show-args`` lists the arguments.  Parameters come
from the package's config/<node>.yaml.  The simulator runs on wall time and publishes /clock;
use_sim_time applies to the estimator and the controller.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PythonExpression
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue
import yaml

PACKAGE = 'cnn_ibvs_ros'
PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def node_config(name):
    """The ros__parameters of config/<name>.yaml in the package share directory.

    The file is read here and handed to the node as a dict, because a params file keyed by the
    plain node name would no longer match once the node is pushed into a namespace.
    """
    path = os.path.join(get_package_share_directory(PACKAGE), 'config', name + '.yaml')
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream) or {}
    for key in (name, '/' + name, '/**/' + name, '/**'):
        if key in document:
            return document[key].get('ros__parameters', {})
    raise RuntimeError(f"{path} has no entry for node '{name}' (keys: {', '.join(document)})")


def generate_launch_description():
    """Launch arguments, then the three nodes in the chosen namespace."""
    sim_config = node_config('mh5_sim')
    estimator_config = node_config('pose_estimator')
    controller_config = node_config('servo_controller')
    start_sim = LaunchConfiguration('start_sim')
    use_sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)

    arguments = [
        DeclareLaunchArgument(
            'start_sim', default_value='true',
            description='start the MuJoCo MH5 simulator; false: a real camera and arm provide '
                        'the image and execute cmd_twist'),
        DeclareLaunchArgument(
            'use_sim_time', default_value=start_sim,
            description='estimator and controller follow /clock (default: the value of '
                        'start_sim, i.e. true with the simulator)'),
        DeclareLaunchArgument(
            'model_path', default_value=estimator_config.get('model_path', ''),
            description="CNN checkpoint (.pt) of the pose estimator; '' = the shipped model"),
        DeclareLaunchArgument(
            'crop_model_path', default_value=estimator_config.get('crop_model_path', ''),
            description="checkpoint of the estimator's crop stage; '' = the shipped one, "
                        "'none' = no crop stage"),
        DeclareLaunchArgument(
            'method', default_value=estimator_config.get('method', 'cnn'),
            description='the estimator: cnn_aligned (the network refined by edge registration; '
                        'part-relative models), cnn (the network alone; any model) or orb'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='namespace of all three nodes and their relative topics'),
        DeclareLaunchArgument(
            'camera_topic', default_value='camera/image_raw',
            description='image topic the pose estimator subscribes to (sensor_msgs/Image)'),
        DeclareLaunchArgument(
            'robot_state_publisher', default_value='false',
            description="start robot_state_publisher on the package's URDF (it publishes the "
                        "arm's TF from joint_states; the simulator's own arm TF is then off)"),
    ]
    rsp = LaunchConfiguration('robot_state_publisher')
    urdf = os.path.join(get_package_share_directory(PACKAGE), 'urdf', 'mh5_camera.urdf')
    with open(urdf, encoding='utf-8') as stream:
        description = stream.read()
    nodes = GroupAction([
        PushRosNamespace(LaunchConfiguration('namespace')),
        Node(
            package=PACKAGE, executable='mh5_sim', name='mh5_sim', output='screen',
            parameters=[sim_config, {'publish_tf': ParameterValue(
                PythonExpression(["'", rsp, "' != 'true'"]), value_type=bool)}],
            condition=IfCondition(start_sim)),
        Node(
            package='robot_state_publisher', executable='robot_state_publisher',
            name='robot_state_publisher', output='screen',
            parameters=[{'robot_description': description, 'use_sim_time': use_sim_time}],
            condition=IfCondition(rsp)),
        Node(
            package=PACKAGE, executable='pose_estimator', name='pose_estimator',
            output='screen',
            parameters=[estimator_config, {
                'use_sim_time': use_sim_time,
                'model_path': ParameterValue(LaunchConfiguration('model_path'), value_type=str),
                'crop_model_path': ParameterValue(LaunchConfiguration('crop_model_path'),
                                                  value_type=str),
                'method': ParameterValue(LaunchConfiguration('method'), value_type=str),
            }],
            remappings=[('camera/image_raw', LaunchConfiguration('camera_topic'))]),
        Node(
            package=PACKAGE, executable='servo_controller', name='servo_controller',
            output='screen',
            parameters=[controller_config, {'use_sim_time': use_sim_time}]),
    ])
    # Camera frames need the package's Fast DDS profile (64 MB shared memory, UDP kept) unless
    # the environment names another one (docs/safety.md).
    profile = os.path.join(get_package_share_directory(PACKAGE), 'config', 'fastdds_profile.xml')
    dds = SetEnvironmentVariable(PROFILE_VARIABLE,
                                 EnvironmentVariable(PROFILE_VARIABLE, default_value=profile))
    return LaunchDescription(arguments + [dds, nodes])
