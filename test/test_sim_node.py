"""The mh5_sim node in-process: topics arrive, commands move the arm, stale ones halt it."""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from cnn_ibvs_ros.nodes.msg_conversions import pose4_to_pose_stamped, pose_stamped_to_pose4
from cnn_ibvs_ros.nodes.sim_node import MH5SimNode


@pytest.fixture
def rig(ros_context, executor):
    sim = MH5SimNode(context=ros_context, parameter_overrides=[
        Parameter('width', value=160), Parameter('height', value=120),
        Parameter('camera_rate', value=50.0)])
    probe = Node('probe', context=ros_context)
    executor.add_node(sim)
    executor.add_node(probe)
    got = {'image': [], 'info': [], 'joints': [], 'clock': [], 'truth': []}
    probe.create_subscription(Image, 'camera/image_raw', got['image'].append, qos_profile_sensor_data)
    probe.create_subscription(CameraInfo, 'camera/camera_info', got['info'].append, qos_profile_sensor_data)
    probe.create_subscription(JointState, 'joint_states', got['joints'].append, 10)
    probe.create_subscription(Clock, '/clock', got['clock'].append, 10)
    probe.create_subscription(PoseStamped, 'ground_truth/camera_pose', got['truth'].append, 10)
    cmd = probe.create_publisher(TwistStamped, 'cmd_twist', 10)
    return sim, probe, got, cmd


def _twist(probe, vx=0.0, vy=0.0, vz=0.0, wz=0.0, frame='base_link', stamp=None):
    """A command; ``stamp`` in s of sim time (None: unstamped, it expires from its arrival)."""
    msg = TwistStamped()
    if stamp is not None:
        msg.header.stamp.sec, ns = divmod(int(round(stamp * 1e9)), 10**9)
        msg.header.stamp.nanosec = ns
    msg.header.frame_id = frame
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = vx, vy, vz
    msg.twist.angular.z = wz
    return msg


def test_images_info_joints_clock_and_truth_arrive(rig, spin):
    sim, _, got, _ = rig
    assert spin(lambda: all(len(v) >= 3 for v in got.values()))
    img, info = got['image'][-1], got['info'][-1]
    assert (img.width, img.height, img.encoding, img.step) == (160, 120, 'rgb8', 480)
    assert img.header.frame_id == 'camera_optical_frame' and len(img.data) == 160 * 120 * 3
    assert info.k[0] == pytest.approx(60.0 / math.tan(math.radians(22.5)))
    assert (info.width, info.height) == (160, 120)
    assert got['joints'][-1].name == [f'joint_{i}' for i in range(1, 7)]
    stamps = [c.clock.sec + c.clock.nanosec * 1e-9 for c in got['clock']]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    truth = pose_stamped_to_pose4(got['truth'][-1])
    np.testing.assert_allclose(truth, sim.sim.camera_pose(), atol=0.01)


def test_twist_moves_the_ground_truth_as_commanded(rig, spin):
    sim, probe, got, cmd = rig
    assert spin(lambda: len(got['truth']) >= 1)
    start = sim.sim.camera_pose()
    t0 = sim.sim.time

    def keep_commanding():
        cmd.publish(_twist(probe, vy=0.04, wz=0.2))
        return sim.sim.time - t0 > 0.5
    assert spin(keep_commanding)
    moved = sim.sim.camera_pose() - start
    elapsed = sim.sim.time - t0
    assert moved[1] == pytest.approx(0.04 * elapsed, rel=0.25)
    assert moved[3] == pytest.approx(0.2 * elapsed, rel=0.25)
    assert abs(moved[0]) < 1e-3 and abs(moved[2]) < 1e-3


def test_stale_command_halts_the_arm(rig, spin):
    sim, probe, got, cmd = rig
    assert spin(lambda: len(got['truth']) >= 1)
    cmd.publish(_twist(probe, vx=0.05))
    assert spin(lambda: sim.sim.command[0] > 0)
    # no further commands: after command_timeout (0.05 s of sim time) the arm must stop
    t = sim.sim.time
    assert spin(lambda: sim.sim.time > t + 0.3)
    assert np.all(sim.sim.command == 0)
    before = sim.sim.camera_pose()
    t = sim.sim.time
    assert spin(lambda: sim.sim.time > t + 0.2)
    np.testing.assert_allclose(sim.sim.camera_pose(), before, atol=2e-4)


def test_optical_frame_commands_are_turned_into_base_link(rig, spin):
    sim, probe, got, cmd = rig
    assert spin(lambda: len(got['truth']) >= 1)
    cmd.publish(_twist(probe, vz=0.05, wz=0.3, frame='camera_optical_frame'))
    assert spin(lambda: sim.sim.command.any())
    np.testing.assert_allclose(sim.sim.command, [0.0, 0.0, -0.05, -0.3], atol=1e-4)  # looks down


def test_a_command_acts_for_command_timeout_only(rig, spin):
    sim, probe, got, cmd = rig
    assert spin(lambda: len(got['truth']) >= 2)
    start, t0 = sim.sim.camera_pose(), sim.sim.time
    cmd.publish(_twist(probe, vx=0.1, stamp=t0))
    assert spin(lambda: sim.sim.time > t0 + 0.3)
    assert not sim.sim.command.any()
    moved = sim.sim.camera_pose()[0] - start[0]
    assert 0.0 < moved < 0.1 * 0.05 + 1.5e-3      # at most command_timeout of motion


def test_a_late_command_is_cut_short_by_its_stamp(rig, spin):
    """Taken in 60 ms (sim time) after it was made, three camera periods at 50 Hz, a command
    acts until command_timeout after its stamp plus one period: 10 ms, not 50 ms."""
    sim, probe, got, cmd = rig
    assert spin(lambda: sim.sim.time > 0.2)           # a stamp of t - 60 ms is then not 0
    start, t0 = sim.sim.camera_pose(), sim.sim.time
    cmd.publish(_twist(probe, vx=0.1, stamp=t0 - 0.06))
    assert spin(lambda: sim.sim.time > t0 + 0.3)
    moved = sim.sim.camera_pose()[0] - start[0]
    assert moved < 0.1 * 0.01 + 1.5e-3              # at most ~10 ms of motion
    assert moved < 0.1 * 0.05 - 1.5e-3              # not command_timeout's 50 ms


def test_a_tick_takes_the_command_waiting_for_it(rig):
    """Where ticks come back to back the executor runs the tick's timer before the command's
    subscription; the tick takes a waiting command itself, so it moves the arm in that tick.
    (Nothing spins here: without the take the command is never applied.)"""
    sim, probe, got, cmd = rig
    start = sim.sim.camera_pose()
    cmd.publish(_twist(probe, vx=0.1))
    deadline = time.monotonic() + 5.0
    while not sim.sim.command.any() and time.monotonic() < deadline:
        time.sleep(0.002)                    # (delivery runs on DDS's threads)
        sim._tick()
    assert sim.sim.command[0] == pytest.approx(0.1)
    moved = sim.sim.camera_pose()[0] - start[0]
    assert moved == pytest.approx(0.1 / 50.0, rel=0.25)     # one tick of 20 ms at 0.1 m/s


@pytest.mark.parametrize('bad', [dict(vx=math.nan), dict(wz=math.inf), dict(vx=0.05, frame='tool0'),
                                 dict(vx=0.05, stamp=1e9),        # wall-clock stamp: not sim time
                                 dict(vx=0.05, stamp=1e-3)])      # older than 0.25 s
def test_bad_commands_are_rejected(rig, spin, bad):
    sim, probe, got, cmd = rig
    assert spin(lambda: sim.sim.time > 0.4)        # so that a stamp of 1 ms is too old
    n, start = len(got['truth']), sim.sim.camera_pose()
    for _ in range(3):
        cmd.publish(_twist(probe, **bad))
    assert spin(lambda: len(got['truth']) > n + 3)
    assert np.all(sim.sim.command == 0)
    np.testing.assert_allclose(sim.sim.camera_pose(), start, atol=1e-4)   # never moved


def test_reset_teleport_and_random_teleport(rig, spin):
    sim, probe, got, _ = rig
    teleport = probe.create_publisher(PoseStamped, '/mh5_sim/teleport', 10)
    target = np.array([0.42, -0.02, 0.36, 0.3])
    assert spin(lambda: probe.count_subscribers('/mh5_sim/teleport') > 0)
    teleport.publish(pose4_to_pose_stamped(target))
    assert spin(lambda: np.allclose(sim.sim.camera_pose(), target, atol=1e-3))
    for name, check in (('/mh5_sim/teleport_random', lambda r: sim.sim.in_workspace(sim.sim.camera_pose())),
                        ('/mh5_sim/reset', lambda r: np.allclose(sim.sim.joint_positions(), sim.sim.home_q, atol=1e-3))):
        client = probe.create_client(Trigger, name)
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        assert spin(future.done)
        assert future.result().success, future.result().message
        assert check(future.result())


def test_bad_parameters_are_refused(rig):
    sim = rig[0]
    result = sim.set_parameters([Parameter('camera_rate', value=-5.0)])[0]
    assert not result.successful and 'positive' in result.reason
    for name, value in (('command_timeout', 1e9), ('camera_rate', 100.0)):   # > 3 periods
        result = sim.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and '3 camera periods' in result.reason
    assert sim.set_parameters([Parameter('command_timeout', value=0.06)])[0].successful


def test_a_scene_seed_draws_the_same_scene_every_time(rig, spin):
    """With ``scene_seed`` set, ~/randomize_scene (and a resent request) draws that seed's scene
    whatever was drawn before; -1 draws a new one each call; the noise restarts from the seed."""
    sim, probe, _, _ = rig
    client = probe.create_client(Trigger, '/mh5_sim/randomize_scene')
    assert client.wait_for_service(timeout_sec=5.0)

    def draw():
        future = client.call_async(Trigger.Request())
        assert spin(future.done)
        assert future.result().success
        return future.result().message

    assert sim.set_parameters([Parameter('scene_seed', value=7)])[0].successful
    seven = draw()
    assert '"scene_seed": 7' in seven and draw() == seven
    assert sim.set_parameters([Parameter('scene_seed', value=8)])[0].successful
    assert draw() != seven
    noise_of_8 = sim._noise_rng.integers(10 ** 9)
    assert sim.set_parameters([Parameter('scene_seed', value=7)])[0].successful
    assert draw() == seven
    assert sim.set_parameters([Parameter('scene_seed', value=8)])[0].successful
    assert sim._noise_rng.integers(10 ** 9) == noise_of_8
    assert sim.set_parameters([Parameter('scene_seed', value=-1)])[0].successful
    assert draw() != draw()
    refused = sim.set_parameters([Parameter('scene_seed', value=-2)])[0]
    assert not refused.successful and 'scene_seed' in refused.reason
