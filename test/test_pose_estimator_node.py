"""pose_estimator node, in process: estimates and their validity, bad frames, the three goal
routes, invalid goals refused, clear_goal, the no-goal announcement, the method switch."""
import math
import threading
import time

import cv2
import numpy as np
import pytest
import rclpy
import torch
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from cnn_ibvs_ros.learning.checkpoint import load_estimator, save_checkpoint
from cnn_ibvs_ros.learning.part_alignment import ALIGNED_SIGMA
from cnn_ibvs_ros.nodes.image_conversion import rgb_to_image_msg
from cnn_ibvs_ros.nodes.msg_conversions import pose_cov_stamped_to_estimate, pose_stamped_to_pose4
from cnn_ibvs_ros.learning.network import build_network
from cnn_ibvs_ros.learning.normalization import PoseNormalizer
from cnn_ibvs_ros.nodes.pose_estimator_node import LATCHED_QOS, PoseEstimatorNode

TIMEOUT_S = 10.0


def pattern(seed, height=72, width=96):
    """A distinctive RGB test image: a coloured rectangle on a coloured gradient."""
    rng = np.random.default_rng(seed)
    image = np.empty((height, width, 3), np.uint8)
    image[...] = np.linspace(0, 255, width, dtype=np.uint8)[None, :, None]
    image = (image * rng.uniform(0.2, 1.0, 3)).astype(np.uint8)
    y, x = rng.integers(0, height // 2), rng.integers(0, width // 2)
    image[y:y + height // 3, x:x + width // 3] = rng.integers(0, 256, 3)
    return image


CURRENT, GOAL = pattern(1), pattern(2)


@pytest.fixture(scope='module')
def model_path(tmp_path_factory):
    """An untrained checkpoint: its poses are arbitrary but differ from image to image."""
    torch.manual_seed(0)
    normalizer = PoseNormalizer({'x': (0.3, 0.5), 'y': (-0.1, 0.1), 'z': (0.2, 0.4),
                                 'rz': (-1.0, 1.0)})
    return save_checkpoint(tmp_path_factory.mktemp('model') / 'tiny.pt',
                           build_network('default'), normalizer)


@pytest.fixture(scope='module')
def blind_model_path(tmp_path_factory):
    """An untrained part-head checkpoint whose validity logit is always very negative."""
    torch.manual_seed(0)
    network = build_network('default', head='part')
    with torch.no_grad():
        network.head[-1].bias[7] = -50.0
    normalizer = PoseNormalizer({'x': (-0.07, 0.07), 'y': (-0.07, 0.07), 'z': (0.23, 0.42),
                                 'rz': (-math.pi, math.pi)})
    return save_checkpoint(tmp_path_factory.mktemp('model') / 'blind.pt', network, normalizer,
                           metadata={'frame': 'part'})


@pytest.fixture(scope='module')
def sure_model_path(tmp_path_factory):
    """An untrained part-head checkpoint that always says the part is in view."""
    torch.manual_seed(0)
    network = build_network('default', head='part')
    with torch.no_grad():
        network.head[-1].weight.zero_()
        network.head[-1].bias.copy_(torch.tensor([0.1, -0.2, 0.0, 0.6, 0.8, -0.28, 0.96, 50.0]))
    normalizer = PoseNormalizer({'x': (-0.07, 0.07), 'y': (-0.07, 0.07), 'z': (0.23, 0.42),
                                 'rz': (-math.pi, math.pi)})
    return save_checkpoint(tmp_path_factory.mktemp('model') / 'sure.pt', network, normalizer,
                           metadata={'frame': 'part'})


@pytest.fixture(scope='module')
def reference(model_path):
    """The same checkpoint outside the node: what the node must publish for an image."""
    estimator = load_estimator(str(model_path), 'cpu')
    return estimator.predict_one


@pytest.fixture
def goal_file(tmp_path):
    path = tmp_path / 'goal.png'
    cv2.imwrite(str(path), cv2.cvtColor(GOAL, cv2.COLOR_RGB2BGR))
    return path


def stamp(sec):
    return Time(sec=sec, nanosec=500)


class Harness:
    """The node under test plus a 'tester' node with the other ends of its interface."""

    def __init__(self, context, model_path, **params):
        # (no crop stage unless a test asks: the stub models' poses are not a part's)
        params = {'model_path': str(model_path), 'device': 'cpu', 'torch_threads': 1,
                  'crop_model_path': 'none', **params}
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        self.node = PoseEstimatorNode(context=context, parameter_overrides=overrides)
        self.tester = rclpy.create_node('tester', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        self.camera = self.tester.create_publisher(Image, 'camera/image_raw',
                                                   qos_profile_sensor_data)
        self.goal_image = self.tester.create_publisher(Image, 'goal_image', 1)
        self.current, self.goals, self.no_goals = [], [], []
        self.tester.create_subscription(PoseWithCovarianceStamped, 'pose_estimate/current',
                                        self.current.append, 10)
        self.subscribe_goal(self.goals, self.no_goals)
        self.params = AsyncParameterClient(self.tester, 'pose_estimator')

    def subscribe_goal(self, sink, no_goal_sink=None):
        """Goals go to ``sink``, the all-NaN "no goal" messages to ``no_goal_sink``."""
        def route(msg):
            if np.isfinite(pose_stamped_to_pose4(msg)).all():
                sink.append(msg)
            elif no_goal_sink is not None:
                no_goal_sink.append(msg)
        return self.tester.create_subscription(PoseStamped, 'pose_estimate/goal', route,
                                               LATCHED_QOS)

    def spin_until(self, condition, timeout=TIMEOUT_S, every=None):
        """Spin until condition() holds (or timeout); call every() about each 0.1 s meanwhile."""
        deadline = time.monotonic() + timeout
        next_call = 0.0
        while not condition() and time.monotonic() < deadline:
            if every is not None and time.monotonic() >= next_call:
                every()
                next_call = time.monotonic() + 0.1
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def estimate_for(self, msg):
        """Publish a camera frame (again, as it is best effort) until its estimate comes back."""
        sec = msg.header.stamp.sec
        found = lambda: [m for m in self.current if m.header.stamp.sec == sec]  # noqa: E731
        assert self.spin_until(found, every=lambda: self.camera.publish(msg)), \
            f'no estimate for frame {sec}'
        return found()[0]

    def trigger(self, service):
        client = self.tester.create_client(Trigger, f'pose_estimator/{service}')
        assert client.wait_for_service(timeout_sec=TIMEOUT_S)
        future = client.call_async(Trigger.Request())
        assert self.spin_until(future.done)
        return future.result()

    def set_param(self, name, value):
        assert self.params.wait_for_services(timeout_sec=TIMEOUT_S)
        future = self.params.set_parameters([Parameter(name, value=value)])
        assert self.spin_until(future.done)
        return future.result().results[0]

    def close(self):
        self.executor.shutdown()
        if self.node is not None:
            self.node.destroy_node()
        self.tester.destroy_node()


@pytest.fixture
def make_harness(model_path):
    context = rclpy.context.Context()
    rclpy.init(context=context)
    made = []

    def make(model=model_path, **params):
        made.append(Harness(context, model, **params))
        return made[-1]

    yield make
    for harness in made:
        harness.close()
    rclpy.try_shutdown(context=context)


def assert_pose(msg, expected, frame_id='base_link'):
    assert msg.header.frame_id == frame_id
    pose = getattr(msg.pose, 'pose', msg.pose)
    q = pose.orientation
    assert (q.x, q.y) == (0.0, 0.0) and q.z ** 2 + q.w ** 2 == pytest.approx(1.0)
    read = (pose_cov_stamped_to_estimate(msg)[0] if isinstance(msg, PoseWithCovarianceStamped)
            else pose_stamped_to_pose4(msg))
    np.testing.assert_allclose(read, expected, atol=1e-5)


def test_estimate_carries_image_stamp_and_matches_the_network(make_harness, reference):
    h = make_harness()
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(7), 'camera_optical_frame'))
    assert msg.header.stamp == stamp(7)
    assert_pose(msg, reference(CURRENT))
    _, valid, variances = pose_cov_stamped_to_estimate(msg)
    assert valid and np.all(np.isfinite(variances)) and np.all(variances > 0)


def raw_image(pixels, encoding, sec, pad=0):
    """An Image message with ``pad`` garbage bytes after each row."""
    pixels = pixels.reshape(pixels.shape[0], pixels.shape[1], -1)
    rows = np.full((pixels.shape[0], pixels[0].size + pad), 0xAB, np.uint8)
    rows[:, :pixels[0].size] = pixels.reshape(pixels.shape[0], -1)
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding,
                step=rows.shape[1])
    msg.header.stamp = stamp(sec)
    msg.data = rows.tobytes()
    return msg


def test_accepted_encodings_padding_and_sizes(make_harness, reference):
    h = make_harness()
    odd = pattern(4, height=37, width=101)
    grey = CURRENT[..., 1]
    cases = [(raw_image(CURRENT[..., ::-1], 'bgr8', 1), CURRENT),
             (raw_image(grey, 'mono8', 2), np.dstack([grey] * 3)),
             (raw_image(CURRENT, 'rgb8', 3, pad=5), CURRENT),
             (raw_image(odd, 'rgb8', 4), odd)]
    for msg, expected in cases:
        assert_pose(h.estimate_for(msg), reference(expected))


def test_bad_frames_are_skipped_and_the_next_good_one_works(make_harness, reference):
    h = make_harness()
    good = raw_image(CURRENT, 'rgb8', 0)
    bad = [raw_image(CURRENT, '16UC1', 1), raw_image(CURRENT, 'rgb8', 2),
           raw_image(CURRENT, 'rgb8', 3), Image(height=0, width=96, encoding='rgb8', step=288)]
    bad[3].header.stamp = stamp(4)          # zero size
    bad[1].step = 10                        # step < width * 3
    bad[2].data = bad[2].data[:-1]          # truncated
    for sec, msg in enumerate(bad, start=1):
        count = h.node.frame_counts['bad']
        assert h.spin_until(lambda: h.node.frame_counts['bad'] > count,
                            every=lambda: h.camera.publish(msg)), f'bad frame {sec} not seen'
        good.header.stamp = stamp(10 + sec)
        assert_pose(h.estimate_for(good), reference(CURRENT))
    assert not [m for m in h.current if m.header.stamp.sec < 10]


def test_frames_arriving_while_busy_replace_the_pending_one(make_harness):
    h = make_harness()
    release = threading.Event()
    h.node._worker.submit(release.wait)  # occupy the worker thread (white-box)
    first, last = rgb_to_image_msg(CURRENT, stamp(1)), rgb_to_image_msg(CURRENT, stamp(2))
    for msg, skipped in ((first, 1), (last, 2)):
        assert h.spin_until(lambda: h.node.frame_counts['skipped'] >= skipped,
                            every=lambda: h.camera.publish(msg))
    release.set()
    assert h.spin_until(lambda: h.current)
    h.spin_until(lambda: False, timeout=0.3)   # nothing else may follow
    assert [m.header.stamp.sec for m in h.current] == [2]
    assert h.node.frame_counts['processed'] == 1


def test_capture_goal_uses_the_latest_frame(make_harness, reference):
    h = make_harness()
    response = h.trigger('capture_goal')
    assert not response.success and 'no camera frame received yet' in response.message
    h.estimate_for(rgb_to_image_msg(GOAL, stamp(3)))
    response = h.trigger('capture_goal')
    assert response.success, response.message
    assert h.spin_until(lambda: h.goals)
    assert h.goals[-1].header.stamp == stamp(3)
    assert_pose(h.goals[-1], reference(GOAL))
    np.testing.assert_allclose(h.node.goal_pose, reference(GOAL), atol=1e-5)


def test_goal_image_topic(make_harness, reference):
    h = make_harness()
    msg = raw_image(GOAL[..., ::-1], 'bgr8', 5, pad=2)
    assert h.spin_until(lambda: h.goals, every=lambda: h.goal_image.publish(msg))
    assert h.goals[-1].header.stamp == stamp(5)
    assert_pose(h.goals[-1], reference(GOAL))


def test_goal_image_path_at_start_is_latched(make_harness, reference, goal_file):
    h = make_harness(goal_image_path=str(goal_file))
    assert h.spin_until(lambda: h.node.goal_pose is not None)
    late = []
    h.subscribe_goal(late)                 # subscribes after the goal was published
    assert h.spin_until(lambda: late)
    assert_pose(late[0], reference(GOAL))


def test_bad_goal_image_path_at_start_starts_without_goal(make_harness, tmp_path, reference):
    h = make_harness(goal_image_path=str(tmp_path / 'missing.png'))
    h.estimate_for(rgb_to_image_msg(CURRENT, stamp(1)))   # the node runs
    assert h.node.goal_pose is None and not h.goals


def test_goal_image_path_at_run_time_and_bad_paths_refused(
        make_harness, reference, goal_file, tmp_path):
    h = make_harness()
    result = h.set_param('goal_image_path', str(goal_file))
    assert result.successful, result.reason
    assert h.spin_until(lambda: h.goals)
    assert_pose(h.goals[-1], reference(GOAL))
    not_image = tmp_path / 'notes.png'
    not_image.write_text('hello')
    for path, problem in [(tmp_path / 'missing.png', 'no such file'),
                          (not_image, 'not a readable image'), (tmp_path, 'not a regular file')]:
        result = h.set_param('goal_image_path', str(path))
        assert not result.successful
        assert str(path) in result.reason and problem in result.reason
        assert h.node.get_parameter('goal_image_path').value == str(goal_file)
        np.testing.assert_allclose(h.node.goal_pose, reference(GOAL), atol=1e-5)
    assert len(h.goals) == 1


def test_clear_goal_publishes_a_latched_nan_goal(make_harness, goal_file):
    h = make_harness(goal_image_path=str(goal_file))
    assert h.spin_until(lambda: h.goals)
    before = len(h.no_goals)
    response = h.trigger('clear_goal')
    assert response.success and response.message == 'goal cleared'
    assert h.node.goal_pose is None
    late, late_none = [], []
    h.subscribe_goal(late, late_none)
    assert h.spin_until(lambda: len(h.no_goals) > before)   # the current subscriber is told
    assert h.spin_until(lambda: late_none) and not late     # and so is a late one
    assert h.trigger('clear_goal').message == 'there was no goal'


def test_a_started_estimator_announces_that_it_has_no_goal(make_harness):
    h = make_harness()
    assert h.spin_until(lambda: h.no_goals)   # latched: an old goal elsewhere is void
    assert not h.goals and h.node.goal_pose is None


def test_invalid_estimates_carry_infinite_variances_and_goals_are_refused(
        make_harness, blind_model_path, goal_file):
    h = make_harness(model=blind_model_path)
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(1)))
    assert msg.header.frame_id == 'part'
    _, valid, variances = pose_cov_stamped_to_estimate(msg)
    assert not valid and np.all(np.isinf(variances))
    assert h.node.frame_counts['invalid'] >= 1   # counted by the time it went out
    response = h.trigger('capture_goal')
    assert not response.success and 'refused' in response.message
    assert 'not (fully) in view' in response.message
    assert h.node.goal_pose is None and not h.goals
    result = h.set_param('goal_image_path', str(goal_file))   # loads fine, estimate refused
    assert result.successful
    h.spin_until(lambda: False, timeout=0.5)
    assert not h.goals and h.node.goal_pose is None


def test_method_switch_to_the_classical_baseline_clears_the_goal(make_harness, goal_file):
    h = make_harness(goal_image_path=str(goal_file))
    assert h.spin_until(lambda: h.goals)
    assert h.estimate_for(rgb_to_image_msg(CURRENT, stamp(1))).header.frame_id == 'base_link'
    before = len(h.no_goals)
    assert h.set_param('method', 'orb').successful
    assert h.spin_until(lambda: len(h.no_goals) > before) and h.node.goal_pose is None
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(2)))
    assert msg.header.frame_id == 'goal_camera'
    assert not pose_cov_stamped_to_estimate(msg)[1]          # no goal: invalid
    result = h.set_param('method', 'sift')
    assert not result.successful and 'method' in result.reason
    assert not h.set_param('model_path', '/tmp/other.pt').successful


def test_bad_device_and_priority_are_refused(make_harness):
    with pytest.raises(ValueError, match="device='gpu'"):
        make_harness(device='gpu')
    with pytest.raises(ValueError, match='thread_priority=-1: must be 0'):
        make_harness(thread_priority=-1)
    with pytest.raises(ValueError, match='opencv_threads=-1: must be >= 0'):
        make_harness(opencv_threads=-1)


@pytest.fixture
def opencv_threads_restored():
    before = cv2.getNumThreads()
    yield
    cv2.setNumThreads(before)


def test_opencv_runs_on_its_callers_threads_by_default(make_harness, opencv_threads_restored):
    """OpenCV's pool threads take the SCHED_FIFO priority of the thread that starts them,
    whichever thread calls later: the node keeps OpenCV on its callers' threads (the worker at
    real-time priority, the searches at normal priority)."""
    cv2.setNumThreads(2)
    make_harness()
    assert cv2.getNumThreads() == 1
    cv2.setNumThreads(2)
    make_harness(opencv_threads=0)          # 0: OpenCV's default, left as it is
    assert cv2.getNumThreads() == 2


def test_destroy_node_joins_the_worker(make_harness):
    h = make_harness()
    h.estimate_for(rgb_to_image_msg(CURRENT, stamp(1)))
    workers = [t for t in threading.enumerate() if t.name.startswith('pose_estimator_worker')]
    assert workers
    h.executor.remove_node(h.node)
    h.node.destroy_node()
    h.node = None
    assert not any(t.is_alive() for t in workers)


def test_valid_part_estimates_are_sent_on_tf_from_the_camera_frame(make_harness, sure_model_path):
    tf2_msgs = pytest.importorskip('tf2_msgs.msg')
    from cnn_ibvs_ros.simulation.tf_frames import estimated_part_transform
    h = make_harness(model=sure_model_path)
    frames = []
    h.tester.create_subscription(tf2_msgs.TFMessage, '/tf', frames.append, 10)
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(3), 'camera_optical_frame'))
    pose, valid, _ = pose_cov_stamped_to_estimate(msg)
    assert valid and msg.header.frame_id == 'part'
    assert h.spin_until(lambda: frames)
    tf = frames[-1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ('camera_optical_frame', 'part')
    assert tf.header.stamp == stamp(3)
    expected = estimated_part_transform(pose)
    t, r = tf.transform.translation, tf.transform.rotation
    np.testing.assert_allclose([t.x, t.y, t.z], expected.translation, atol=1e-9)
    np.testing.assert_allclose([r.x, r.y, r.z, r.w], expected.rotation, atol=1e-9)


def test_the_shipped_crop_stage_decides_validity(make_harness, sure_model_path, tmp_path):
    """By default a part-relative model gets the shipped crop stage, and it has the last
    word: a first network sure of a part that is not there is overruled."""
    from cnn_ibvs_ros.learning.checkpoint import CheckpointError
    h = make_harness(model=sure_model_path, crop_model_path='')
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(1), 'camera_optical_frame'))
    assert not pose_cov_stamped_to_estimate(msg)[1]
    response = h.trigger('capture_goal')            # the same frame as the goal: refused
    assert not response.success and 'crop confidence' in response.message
    with pytest.raises(CheckpointError, match='missing.pt: no such checkpoint file'):
        make_harness(model=sure_model_path, crop_model_path=str(tmp_path / 'missing.pt'))


def test_diagnostics_report_missing_frames_and_the_latest_validity(make_harness, blind_model_path):
    from diagnostic_msgs.msg import DiagnosticArray
    h = make_harness(model=blind_model_path)
    statuses = []
    h.tester.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.endswith(': estimator')), 10)
    for sec in (1, 2, 3, 4, 5, 9):                     # 6, 7 and 8 never arrive
        h.estimate_for(rgb_to_image_msg(CURRENT, stamp(sec)))

    def reported():
        return statuses and dict((v.key, v.value) for v in statuses[-1].values)['missing frames'] == '3'
    assert h.spin_until(reported, timeout=5.0)
    status = statuses[-1]
    assert status.name == '/pose_estimator: estimator' and status.level != b'\x00'
    assert 'invalid' in status.message
    values = dict((v.key, v.value) for v in status.values)
    assert int(values['invalid frames']) >= 6 and values['method'] == 'cnn'
    assert values['pose outline'] == ''              # (method cnn: no outline check)
    for stage in ('queue', 'decode', 'joints', 'inference', 'publish', 'total'):   # time
        p50, p99 = (float(v) for v in values[f'{stage} ms p50/p99'].split('/'))
        assert 0.0 <= p50 <= p99


def test_orb_is_refused_while_the_cnn_sees_no_part_unless_the_check_is_off(make_harness,
                                                                           blind_model_path):
    textured = np.random.default_rng(0).integers(0, 256, (360, 480, 3), dtype=np.uint8)
    for check in (True, False):
        h = make_harness(model=blind_model_path, method='orb', orb_part_check=check)
        h.estimate_for(rgb_to_image_msg(textured, stamp(1)))   # the latest frame: ORB matches it
        response = h.trigger('capture_goal')
        assert response.success is not check, response.message
        if check:
            assert 'part not (fully) in view' in response.message
            assert h.node.goal_pose is None


def test_cnn_aligned_needs_a_part_relative_model(make_harness, sure_model_path):
    with pytest.raises(ValueError, match="method='cnn_aligned' needs a part-relative model"):
        make_harness(method='cnn_aligned')                  # the base-frame checkpoint
    h = make_harness()
    result = h.set_param('method', 'cnn_aligned')
    assert not result.successful and 'part-relative' in result.reason
    h = make_harness(model=sure_model_path, method='cnn_aligned')
    h.estimate_for(rgb_to_image_msg(GOAL, stamp(1)))
    assert h.trigger('capture_goal').success
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(2)))
    assert msg.header.frame_id == 'part'
    assert not pose_cov_stamped_to_estimate(msg)[1]    # the part's outline misses the pattern
    assert h.node.frame_counts['aligned'] == 0   # too small a pattern to hold the part
    # a render where the (constant) CNN pose puts the part, as goal and current: it aligns
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    sim = MH5Sim()
    sim.place(pose_from_part_relative(h.node.goal_pose, sim.part_pose(), sim.block_top_z))
    render = sim.render().copy()
    sim.close()
    h.goal_image.publish(rgb_to_image_msg(render, stamp(3)))
    assert h.spin_until(lambda: len(h.goals) >= 2)
    msg = h.estimate_for(rgb_to_image_msg(render, stamp(4)))
    variances = pose_cov_stamped_to_estimate(msg)[2]
    assert np.allclose(variances, ALIGNED_SIGMA ** 2)       # the fine stage's estimate went out
    assert h.node.frame_counts['aligned'] >= 1              # and is counted by the time it did
    from diagnostic_msgs.msg import DiagnosticArray
    statuses = []
    h.tester.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.endswith(': estimator')), 10)
    assert h.spin_until(lambda: statuses, timeout=5.0)
    values = dict((v.key, v.value) for v in statuses[-1].values)
    assert float(values['pose outline']) > 0.9      # the check's figure on the aligned frame
    assert values['recovered frames'] == '0'        # (aligned from the CNN, not recovered)
    assert values['ambiguous frames'] == '0'        # (no other place fitted about as well)
    assert h.node._estimators['cnn_aligned'].min_fit_margin == pytest.approx(0.1)
    assert h.node._estimators['cnn_aligned'].interior_weight == pytest.approx(0.25)
    for name in ('min_pose_outline', 'min_fit_margin'):
        with pytest.raises(ValueError, match=rf'{name}=1.0: must be in \[0, 1\)'):
            make_harness(model=sure_model_path, method='cnn_aligned', **{name: 1.0})
    with pytest.raises(ValueError, match=r'interior_weight=1.5: must be in \[0, 1\]'):
        make_harness(model=sure_model_path, method='cnn_aligned', interior_weight=1.5)
    h = make_harness(model=sure_model_path, method='cnn_aligned', min_pose_outline=0.0)
    h.estimate_for(rgb_to_image_msg(GOAL, stamp(1)))
    assert h.trigger('capture_goal').success
    msg = h.estimate_for(rgb_to_image_msg(CURRENT, stamp(2)))
    assert pose_cov_stamped_to_estimate(msg)[1]             # no check: valid, as the CNN says


def test_a_goal_the_part_barely_stands_out_in_is_taken_with_a_warning(make_harness,
                                                                      sure_model_path):
    """cnn_aligned measures the goal's outline contrast: below min_goal_contrast the goal is
    set all the same, and the reply, the log and diagnostics (WARN) say so; 0 = no warning."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from cnn_ibvs_ros.simulation.sim import MH5Sim, pose_from_part_relative
    h = make_harness(model=sure_model_path, method='cnn_aligned')
    h.estimate_for(rgb_to_image_msg(GOAL, stamp(1)))
    assert h.trigger('capture_goal').success                # (the constant CNN pose)
    sim = MH5Sim()
    sim.place(pose_from_part_relative(h.node.goal_pose, sim.part_pose(), sim.block_top_z))
    render = sim.render().copy()
    sim.close()
    mean = render.mean(axis=(0, 1))
    dim = np.clip(mean + 0.1 * (render - mean), 0, 255).round().astype(np.uint8)
    statuses = []
    h.tester.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.endswith(': estimator')), 10)
    h.estimate_for(rgb_to_image_msg(render, stamp(2)))
    response = h.trigger('capture_goal')
    assert response.success and 'warning' not in response.message, response.message
    h.estimate_for(rgb_to_image_msg(dim, stamp(3)))
    response = h.trigger('capture_goal')
    assert response.success and h.node.goal_pose is not None   # taken all the same
    assert 'warning' in response.message and 'stands out by only 4' in response.message, \
        response.message

    def warned():
        values = statuses and dict((v.key, v.value) for v in statuses[-1].values)
        return values and values['goal contrast'] and float(values['goal contrast']) < 10.0
    assert h.spin_until(warned, timeout=5.0)
    assert statuses[-1].level == DiagnosticStatus.WARN and 'goal: ' in statuses[-1].message
    assert not h.set_param('min_goal_contrast', -1.0).successful
    assert h.set_param('min_goal_contrast', 0.0).successful
    h.estimate_for(rgb_to_image_msg(dim, stamp(4)))
    response = h.trigger('capture_goal')
    assert response.success and 'warning' not in response.message, response.message
    with pytest.raises(ValueError, match='min_goal_contrast=nan: must be >= 0'):
        make_harness(model=sure_model_path, method='cnn_aligned', min_goal_contrast=float('nan'))


def test_cnn_aligned_gets_the_arms_pose_at_each_frames_stamp(make_harness, sure_model_path):
    """robot_description + joint_states -> the camera's pose in the arm's base at each frame's
    stamp (the part-shift check), and its height change since the goal image's stamp (z;
    diagnostics show it)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from cnn_ibvs_ros.core.pose import pose4_from_site
    from cnn_ibvs_ros.simulation.urdf_kinematics import UrdfModel, urdf_path
    urdf = urdf_path().read_text()
    model = UrdfModel(urdf)
    h = make_harness(model=sure_model_path, method='cnn_aligned')
    fine = h.node._estimators['cnn_aligned']
    seen, arms, estimate = [], [], fine.estimate
    fine.estimate = lambda image, change=None, arm=None: (
        seen.append(change) or arms.append(arm) or estimate(image, change, arm))
    statuses = []
    h.tester.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.endswith(': estimator')), 10)
    h.estimate_for(rgb_to_image_msg(GOAL, stamp(1)))
    assert seen[-1] is None and arms[-1] is None   # no robot_description, no joint_states yet
    h.tester.create_publisher(String, 'robot_description', LATCHED_QOS).publish(String(data=urdf))
    joints = h.tester.create_publisher(JointState, 'joint_states', 10)
    names = list(model.moving_joints)

    def arm(q2):          # joint 2 (the shoulder) at q2, the others at 0
        return {name: (q2 if i == 1 else 0.0) for i, name in enumerate(names)}

    def camera(q2):
        pose = model.link_pose('camera_optical_frame', arm(q2))
        return pose4_from_site(pose[:3, 3], pose[:3, :3])

    def send_joints(t, q2):
        msg = JointState(name=names, position=list(arm(q2).values()))
        msg.header.stamp = Time(sec=int(t), nanosec=round((t % 1) * 1e9))
        joints.publish(msg)
    for t in (0.95, 1.05):    # the goal frame's stamp (1 s + 500 ns) lies between these
        send_joints(t, 0.0)
    assert h.spin_until(lambda: len(h.node._arm_poses) == 2)
    assert h.trigger('capture_goal').success
    for t in (3.95, 4.05):
        send_joints(t, 0.2)
    assert h.spin_until(lambda: h.node._arm_poses.at(4.0) is not None)
    seen.clear()
    h.estimate_for(rgb_to_image_msg(CURRENT, stamp(4)))
    assert seen[-1] == pytest.approx(camera(0.2)[2] - camera(0.0)[2], abs=1e-6)
    assert abs(seen[-1]) > 0.01
    np.testing.assert_allclose(arms[-1], camera(0.2), atol=1e-6)
    assert np.linalg.norm(camera(0.2)[:2] - camera(0.0)[:2]) > 0.01

    def shown():
        return statuses and dict((v.key, v.value) for v in statuses[-1].values)[
            'arm height'].endswith('mm since the goal')
    assert h.spin_until(shown, timeout=5.0)
    assert 'part shift' in dict((v.key, v.value) for v in statuses[-1].values)
    h.estimate_for(rgb_to_image_msg(CURRENT, stamp(9)))     # 5 s past the last joint state
    assert seen[-1] is None and arms[-1] is None
    before = len(h.node._arm_poses)
    partial = JointState(name=names[:-1], position=[0.0] * (len(names) - 1))
    partial.header.stamp = Time(sec=4, nanosec=100_000_000)
    joints.publish(partial)                                  # joint 6 missing: not taken,
    send_joints(4.2, 0.2)                                    # the next one is
    assert h.spin_until(lambda: h.node._arm_poses.newest == pytest.approx(4.2))
    assert len(h.node._arm_poses) == before + 1
    h.goal_image.publish(rgb_to_image_msg(GOAL, stamp(4)))   # a goal the arm's pose is not
    assert h.spin_until(lambda: h.node._goal_height is None)     # known for: no height
    for t in (5.95, 6.05):
        send_joints(t, 0.2)
    assert h.spin_until(lambda: h.node._arm_poses.newest == pytest.approx(6.05))
    h.estimate_for(rgb_to_image_msg(CURRENT, stamp(6)))     # the arm's pose is still known
    assert seen[-1] is None and arms[-1] == pytest.approx(camera(0.2), abs=1e-6)
    assert not h.set_param('max_height_error', 0.5).successful
    assert h.set_param('max_height_error', 0.0).successful and fine.max_height_error == 0.0
    assert not h.set_param('max_part_shift', -0.001).successful
    assert h.set_param('max_part_shift', 0.0).successful and fine.max_part_shift == 0.0
