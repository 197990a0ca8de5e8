"""TF and robot_description of the simulator: the ROS-free core, the node, and /tf end to end.

The end-to-end test runs ``mh5_sim`` as a separate process and receives /tf and /tf_static
in this one, chains base_link -> camera_optical_frame itself and compares it with the
simulator's ground truth at the same stamp.
"""
import math
import sys

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from cnn_ibvs_ros.core.pose import pose4_from_site
from cnn_ibvs_ros.simulation.kinematics import JOINT_NAMES
from cnn_ibvs_ros.simulation.tf_frames import PART_TRUTH_FRAME, RobotTransforms, part_transform
from cnn_ibvs_ros.simulation.urdf_kinematics import UrdfModel, homogeneous, quaternion_to_matrix

tf2_msgs = pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: tools/build_ros_msgs.py')
# robot_state_publisher's type hash of tf2_msgs/msg/TFMessage on Jazzy: the one we build must
# be identical, or a real ROS install would not talk to us.
JAZZY_TFMESSAGE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'


def _matrix(t):
    """4x4 from a FrameTransform or a geometry_msgs/TransformStamped."""
    if hasattr(t, 'transform'):
        tr, r = t.transform.translation, t.transform.rotation
        return homogeneous(quaternion_to_matrix([r.x, r.y, r.z, r.w]), [tr.x, tr.y, tr.z])
    return homogeneous(quaternion_to_matrix(t.rotation), t.translation)


def chain(transforms, parent, child):
    """Compose parent -> child from a {child: (parent, 4x4)} map of TF edges."""
    out = np.eye(4)
    frame = child
    while frame != parent:
        if frame not in transforms:
            raise KeyError(f'no TF edge into {frame!r}')
        up, m = transforms[frame]
        out = m @ out
        frame = up
    return out


def _stamp(msg):
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


# -- ROS-free core ---------------------------------------------------------------------------
def test_core_transforms_compose_to_the_urdf_forward_kinematics():
    model = UrdfModel.from_file()
    robot = RobotTransforms(model)
    assert {t.child for t in robot.static()} == {'base', 'flange', 'tool0', 'camera_link',
                                                 'camera_optical_frame'}
    q = np.random.default_rng(1).uniform(-1.0, 1.0, 6)
    moving = robot.moving(JOINT_NAMES, q)
    assert [t.child for t in moving] == [f'link_{i}' for i in range(1, 7)]
    edges = {t.child: (t.parent, _matrix(t)) for t in robot.static() + moving}
    fk = model.forward_kinematics(dict(zip(JOINT_NAMES, q)))
    for frame in ('camera_optical_frame', 'tool0', 'base'):
        np.testing.assert_allclose(chain(edges, 'base_link', frame), fk[frame], atol=1e-12)
    with pytest.raises(KeyError, match='joint_6'):
        robot.moving(JOINT_NAMES[:5], q[:5])


def test_part_frame_is_the_part_centre_on_its_top_face():
    t = part_transform((0.41, -0.02, 0.5), 0.062)
    assert (t.parent, t.child) == ('base_link', PART_TRUTH_FRAME)
    m = _matrix(t)
    np.testing.assert_allclose(m[:3, 3], [0.41, -0.02, 0.062])
    assert math.atan2(m[1, 0], m[0, 0]) == pytest.approx(0.5)
    np.testing.assert_allclose(m[:3, 2], [0, 0, 1], atol=1e-12)


def test_built_tfmessage_has_the_jazzy_type_hash():
    from rclpy.type_support import check_for_type_support
    check_for_type_support(tf2_msgs.TFMessage)
    from pathlib import Path
    import json
    share = Path(sys.prefix) / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.json'
    if not share.is_file():
        pytest.skip('tf2_msgs is not the pip-route build (a ROS install)')
    hashes = [t['hash_string'] for t in json.loads(share.read_text())['type_hashes']
              if t['type_name'] == 'tf2_msgs/msg/TFMessage']
    assert hashes == [JAZZY_TFMESSAGE_HASH]


# -- the node in-process ---------------------------------------------------------------------
def _sim_node(ros_context, **params):
    from cnn_ibvs_ros.nodes.sim_node import MH5SimNode
    overrides = [Parameter('width', value=64), Parameter('height', value=48),
                 Parameter('camera_rate', value=50.0)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return MH5SimNode(context=ros_context, parameter_overrides=overrides)


def _probe(ros_context, executor):
    from std_msgs.msg import String
    from cnn_ibvs_ros.nodes.sim_tf import LATCHED, TF_QOS
    probe = Node('tf_probe', context=ros_context)
    executor.add_node(probe)
    got = {'tf': [], 'static': [], 'description': []}
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', got['tf'].append, TF_QOS)
    probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', got['static'].append, LATCHED)
    probe.create_subscription(String, 'robot_description', got['description'].append, LATCHED)
    return got


def test_node_publishes_latched_description_and_tf(ros_context, executor, spin):
    sim = _sim_node(ros_context)
    executor.add_node(sim)
    # subscribe late: the description and /tf_static must still arrive (transient local)
    assert spin(lambda: sim.sim.time > 0.1)
    got = _probe(ros_context, executor)
    assert spin(lambda: got['description'] and got['static'] and len(got['tf']) >= 2)
    model = UrdfModel(got['description'][0].data)
    assert model.root == 'base_link' and 'camera_optical_frame' in model.links
    assert len(got['static']) == 1
    tf = got['tf'][-1].transforms
    assert [t.child_frame_id for t in tf] == [f'link_{i}' for i in range(1, 7)] + [PART_TRUTH_FRAME]
    part = tf[-1].transform.translation
    assert (part.x, part.y, part.z) == pytest.approx(
        (*sim.sim.block_xy_yaw[:2], sim.sim.block_top_z))


def test_arm_tf_off_for_robot_state_publisher_keeps_the_part_frame(ros_context, executor, spin):
    sim = _sim_node(ros_context, publish_tf=False, publish_robot_description=False)
    executor.add_node(sim)
    got = _probe(ros_context, executor)
    assert spin(lambda: len(got['tf']) >= 3)
    assert spin(lambda: sim.sim.time > 0.3)
    assert not got['static'] and not got['description']
    assert {t.child_frame_id for m in got['tf'] for t in m.transforms} == {PART_TRUTH_FRAME}
    assert sim.count_publishers('/tf_static') == 0 and sim.count_publishers('robot_description') == 0


def test_everything_off_publishes_no_tf(ros_context, executor, spin):
    sim = _sim_node(ros_context, publish_tf=False, part_truth_frame='')
    executor.add_node(sim)
    got = _probe(ros_context, executor)
    assert spin(lambda: got['description'])
    assert spin(lambda: sim.sim.time > 0.3)
    assert not got['tf'] and not got['static'] and sim.count_publishers('/tf') == 0


def test_without_tf2_msgs_the_node_warns_and_runs(ros_context, executor, spin, monkeypatch):
    monkeypatch.setitem(sys.modules, 'tf2_msgs.msg', None)      # import raises ImportError
    sim = _sim_node(ros_context)
    executor.add_node(sim)
    assert not sim._tf.publishing_tf
    assert spin(lambda: sim.sim.time > 0.1)                       # ticks do not raise
    assert sim.count_publishers('robot_description') == 1


# -- end to end: another process publishes, this one listens ---------------------------------
def test_tf_from_the_sim_process_composes_to_the_ground_truth_camera_pose(ros_context, executor, spin):
    from geometry_msgs.msg import PoseStamped
    from cnn_ibvs_ros.nodes.msg_conversions import pose_stamped_to_pose4
    from cnn_ibvs_ros.tools.processes import NodeProcess

    got = _probe(ros_context, executor)
    truth = {}
    probe = executor.get_nodes()[0]
    probe.create_subscription(PoseStamped, 'ground_truth/camera_pose',
                              lambda m: truth.__setitem__(_stamp(m), pose_stamped_to_pose4(m)), 10)
    proc = NodeProcess('mh5_sim', {'width': 64, 'height': 48, 'camera_rate': 30.0})
    try:
        teleport = probe.create_publisher(PoseStamped, '/mh5_sim/teleport', 10)
        assert spin(lambda: got['static'] and len(got['tf']) >= 3, timeout=60), proc.log_tail()
        # move the arm away from home so the check is not of a single pose
        from cnn_ibvs_ros.nodes.msg_conversions import pose4_to_pose_stamped
        target = [0.43, 0.03, 0.35, 0.4]
        teleport.publish(pose4_to_pose_stamped(target))
        assert spin(lambda: any(np.allclose(p, target, atol=1e-3) for p in truth.values()),
                    timeout=30), proc.log_tail()
        n = len(got['tf'])
        assert spin(lambda: len(got['tf']) >= n + 5, timeout=30), proc.log_tail()
    finally:
        proc.stop()
    static = {t.child_frame_id: (t.header.frame_id, _matrix(t)) for t in got['static'][-1].transforms}
    compared = 0
    for msg in got['tf'][n:]:
        stamp = _stamp(msg.transforms[0])
        if stamp not in truth:
            continue
        edges = dict(static)
        edges.update({t.child_frame_id: (t.header.frame_id, _matrix(t)) for t in msg.transforms})
        cam = chain(edges, 'base_link', 'camera_optical_frame')
        pose = pose4_from_site(cam[:3, 3], cam[:3, :3])
        np.testing.assert_allclose(pose[:3], truth[stamp][:3], atol=1e-4)       # 0.1 mm
        assert abs(math.remainder(pose[3] - truth[stamp][3], 2 * math.pi)) < 1e-4
        np.testing.assert_allclose(cam[:3, 2], [0, 0, -1], atol=1e-3)            # looking down
        compared += 1
    assert compared >= 3
