"""Record -> read back -> plot: BagRecorder, read_servo_bag, plot_servo_run, the CLI."""
import math
import os
import random
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Bool

from cnn_ibvs_ros.tools import cli
from cnn_ibvs_ros.tools.bag_plot import (BagContentError, ServoSeries, _series_from_rows,
                                   default_plot_path, plot_servo_run, read_servo_bag)
from cnn_ibvs_ros.tools.bag_record import BagExistsError, BagRecorder, adapted_qos

NS = 'robot1'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
ERRORS = [(0.04 * 0.5 ** k, -0.02 * 0.5 ** k, 0.03 * 0.5 ** k, 0.3 * 0.5 ** k) for k in range(5)]
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@pytest.fixture
def ros():
    """One rclpy context (random domain), an executor, torn down after the test."""
    ctx = rclpy.context.Context()
    domain_id = random.randint(1, 100)
    rclpy.init(context=ctx, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=ctx)
    nodes = []

    def make_node(name):
        node = rclpy.create_node(name, namespace=NS, context=ctx)
        executor.add_node(node)
        nodes.append(node)
        return node

    def spin_until(condition, timeout=5.0):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return condition()

    yield SimpleNamespace(make_node=make_node, spin_until=spin_until, domain_id=domain_id)
    executor.shutdown()
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _twist(values, stamp_ns):
    msg = TwistStamped()
    msg.header.frame_id = 'base_link'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = values[:3]
    msg.twist.angular.z = values[3]
    return msg


def test_record_read_back_and_plot(ros, tmp_path):
    make_node, spin_until = ros.make_node, ros.spin_until
    pub_node = make_node('fake_servo')
    error_pub = pub_node.create_publisher(TwistStamped, 'servo/error', 10)
    cmd_pub = pub_node.create_publisher(TwistStamped, 'cmd_twist', 10)
    converged_pub = pub_node.create_publisher(Bool, 'servo/converged', LATCHED)
    converged_pub.publish(Bool(data=False))   # before the recorder exists: must be latched

    bag = tmp_path / 'run1'
    recorder = BagRecorder(make_node('recorder'), bag, {
        'servo/error': None, 'cmd_twist': None, 'servo/converged': None,
        'pose_estimate/goal': 'geometry_msgs/msg/PoseStamped',   # typed, no publisher yet
    }).start()
    assert spin_until(lambda: len(recorder.counts) == 4
                      and recorder.counts['/robot1/servo/converged'] == 1)
    assert spin_until(lambda: error_pub.get_subscription_count() > 0
                      and cmd_pub.get_subscription_count() > 0)
    goal_pub = pub_node.create_publisher(PoseStamped, 'pose_estimate/goal', LATCHED)
    goal_pub.publish(PoseStamped())
    for k, err in enumerate(ERRORS):
        error_pub.publish(_twist(err, k * 100_000_000))
        cmd_pub.publish(_twist([-0.5 * e for e in err], k * 100_000_000))
        assert spin_until(lambda k=k: recorder.counts['/robot1/servo/error'] > k)
    converged_pub.publish(Bool(data=True))
    assert spin_until(lambda: recorder.counts == {
        '/robot1/servo/error': 5, '/robot1/cmd_twist': 5, '/robot1/servo/converged': 2,
        '/robot1/pose_estimate/goal': 1})
    counts = recorder.stop()
    assert recorder.stop() == counts                      # idempotent

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap' and meta['message_count'] == 13
    qos = {t['topic_metadata']['name']: yaml.safe_load(t['topic_metadata']['offered_qos_profiles'])
           for t in meta['topics_with_message_count']}
    assert qos['/robot1/servo/converged'][0]['durability'] == 1     # transient_local, as offered
    assert qos['/robot1/servo/error'][0]['durability'] == 2         # volatile

    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        rows = [(c.topic, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]
    errors = [m for topic, _, m in rows if topic == '/robot1/servo/error']
    assert [m.twist.linear.x for m in errors] == pytest.approx([e[0] for e in ERRORS])
    assert [m.twist.angular.z for m in errors] == pytest.approx([e[3] for e in ERRORS])
    assert [m.data for topic, _, m in rows if topic == '/robot1/servo/converged'] == [False, True]
    stamps = [t for _, t, _ in rows]
    assert stamps == sorted(stamps) and stamps[0] > 0               # receive times

    series = read_servo_bag(bag)                                    # namespace found alone
    np.testing.assert_allclose(series.error, ERRORS)
    np.testing.assert_allclose(series.cmd, -0.5 * np.array(ERRORS))
    assert series.error_t[0] == 0.0 and np.all(np.diff(series.error_t) > 0)
    assert series.converged_t is not None and series.converged_t >= series.error_t[-1]
    assert len(series.gt_t) == 0                                    # no ground truth recorded

    png = plot_servo_run(series, default_plot_path(bag))
    assert png == tmp_path / 'run1_servo.png'
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 30_000
    width, height = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert (width, height) == (1300, 1500)


def test_recorder_refuses_existing_bag(ros, tmp_path):
    with pytest.raises(BagExistsError, match='refusing to overwrite'):
        BagRecorder(ros.make_node('recorder'), tmp_path)


def test_record_cli_ctrl_c_writes_everything_and_closes_the_bag(ros, tmp_path):
    pub = ros.make_node('fake_servo').create_publisher(TwistStamped, 'servo/error', 10)
    bag = tmp_path / 'cli_bag'
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros.domain_id))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'cnn_ibvs_ros.tools.cli', 'record', '-o', str(bag), '-n', NS,
         'servo/error'], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=15.0)
        for k, err in enumerate(ERRORS[:3]):
            pub.publish(_twist(err, k))
        assert pub.wait_for_all_acked(Duration(seconds=5))
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert '/robot1/servo/error' in out and '3 msgs' in out
    with AnyReader([bag]) as reader:
        assert [c.msgcount for c in reader.connections] == [3]


def test_record_cli_refuses_existing_output(tmp_path, capsys):
    assert cli.main(['record', '-o', str(tmp_path)]) == 1
    assert 'refusing to overwrite' in capsys.readouterr().out


def _write_bag(path, topic='/chatter'):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    String = typestore.types['std_msgs/msg/String']
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection(topic, 'std_msgs/msg/String', typestore=typestore)
        writer.write(conn, 1, typestore.serialize_cdr(String(data='hi'), 'std_msgs/msg/String'))


def test_plot_names_the_topics_when_servo_error_is_missing(tmp_path, capsys):
    bag = tmp_path / 'other'
    _write_bag(bag)
    with pytest.raises(BagContentError, match=r'no servo/error.*/chatter \[std_msgs/msg/String\]'):
        read_servo_bag(bag)
    assert cli.main(['plot', str(bag)]) == 1
    assert '/chatter' in capsys.readouterr().out
    assert not default_plot_path(bag).exists()


def test_plot_cli_missing_bag(tmp_path, capsys):
    assert cli.main(['plot', str(tmp_path / 'nope')]) == 1
    assert 'cannot read bag' in capsys.readouterr().out


def test_ground_truth_error_uses_the_frames_of_goal_and_steps():
    goal_rz = math.pi - 0.05
    # ground truth frames at t = -0.2 .. 0.3 s, stamped like the camera images
    gt_rows = [(t * 10**8, t * 10**8, 0.40 + 0.01 * t, 0.0, 0.30, goal_rz + 0.02 * t)
               for t in range(-2, 4)]
    rows = {
        # steps computed from the frames at t = 0, 0.1, 0.2 and one with no recorded frame
        'error': [(t * 10**8 + 5 * 10**7, t * 10**8 if t < 3 else 7 * 10**7, 0.01 * t, 0, 0,
                   0.02 * t) for t in range(4)],
        'cmd': [],
        'gt': gt_rows,
        'goal': [(5, -2 * 10**8, 9.9, 9.9, 9.9, 0.0)],     # goal = the gt frame at t = -0.2 s
        'converged': [(-10**8, 1.0), (3 * 10**8, 1.0)],   # stale latched True, then the real one
    }
    series = _series_from_rows(rows, title='t')
    assert series.converged_t == pytest.approx(0.25)
    np.testing.assert_allclose(series.gt_t, np.arange(-2, 4) * 0.1 - 0.05)
    np.testing.assert_allclose(series.gt_error[:, 0], 0.01 * (np.arange(-2, 4) + 2), atol=1e-12)
    np.testing.assert_allclose(series.gt_error[:, 3], 0.02 * (np.arange(-2, 4) + 2), atol=1e-12)
    np.testing.assert_allclose(series.gt_step_error[:3, 0], [0.02, 0.03, 0.04], atol=1e-12)
    assert np.isnan(series.gt_step_error[3]).all()
    rows['goal'] = [(5, 5 * 10**7, 0, 0, 0, 0)]            # goal not from a recorded frame
    assert _series_from_rows(rows, title='t').gt_step_error is None


def test_plot_in_memory_series_with_wrapping_rz(tmp_path):
    t = np.linspace(0.0, 2.0, 20)
    err = np.column_stack([0.02 * np.exp(-t)] * 3 + [0.2 * np.exp(-t)])
    gt = err.copy()
    gt[:, 3] = np.pi - 0.01 + t                          # crosses +-pi: interpolation unwraps
    series = ServoSeries(t, err, cmd_t=t, cmd=-err, gt_t=t, gt_error=gt, converged_t=1.5)
    png = plot_servo_run(series, tmp_path / 'sub' / 'run.png', title='in memory')
    assert png.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match='samples but'):
        ServoSeries(t, err[:5])


def test_adapted_qos_keeps_the_weakest_offer():
    latched = adapted_qos([LATCHED, LATCHED])
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    mixed = adapted_qos([LATCHED, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)])
    assert mixed.durability == DurabilityPolicy.VOLATILE
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT


def test_ground_truth_follows_each_new_goal():
    """A run with two goals (two demo trials): each sample is compared with the latest goal."""
    gt_rows = [(t * 10**8, t * 10**8, 0.40 + 0.01 * t, 0.0, 0.30, 0.0) for t in range(6)]
    rows = {'error': [(t * 10**8 + 5, t * 10**8, 0.0, 0, 0, 0) for t in range(6)], 'cmd': [],
            'gt': gt_rows, 'converged': [],
            'goal': [(10**7, 0, 0, 0, 0, 0), (3 * 10**8 + 10**7, 3 * 10**8, 0, 0, 0, 0)]}
    series = _series_from_rows(rows, title='t')
    np.testing.assert_allclose(series.gt_error[:, 0], [0.0, 0.01, 0.02, 0.0, 0.01, 0.02], atol=1e-12)
