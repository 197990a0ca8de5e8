"""Record topics to a rosbag2 bag (MCAP storage) without rosbag2, through ``rosbags``.

Messages are subscribed raw (serialized CDR bytes) and written as they arrive, so nothing is
deserialized on the hot path.  Like ``ros2 bag record``, the bag timestamp of a message is its
*receive time* on the recorder node's clock (system time, or ``/clock`` with
``--use-sim-time``); header stamps stay inside the messages.  The bag is metadata version 8
(QoS profiles as a YAML string), which ``ros2 bag info`` / ``ros2 bag play`` read on Humble,
Iron, Jazzy and later.

Topics without a given type are subscribed once a publisher appears in the graph, with a QoS
that matches the publishers (reliable only if all are, transient-local only if all are), as
rosbag2 does; that is how a late recorder still gets the latched ``pose_estimate/goal``.

In-process use (e.g. the demo)::

    node = rclpy.create_node('bag_recorder', context=ctx)
    recorder = BagRecorder(node, 'runs/bag1')      # default servo topics
    recorder.start()
    executor.add_node(node)
    ...                                            # spin
    drain(executor, recorder)                      # optional: take what has arrived already
    counts = recorder.stop()                       # bag closed, metadata.yaml written
"""
import argparse
import importlib
import signal
import threading
import time
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

#: Topics of the servo loop recorded by default (relative names resolve in the namespace).
SERVO_TOPICS = (
    'pose_estimate/current',
    'pose_estimate/goal',
    'servo/error',
    'cmd_twist',
    'servo/converged',
    'ground_truth/camera_pose',
    'joint_states',
    '/diagnostics',
)
#: Added with ``--images`` (about 0.5 MB per frame).
IMAGE_TOPICS = ('camera/image_raw',)

#: QoS used for a topic whose type is given up front (no publisher to match yet).
_LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
_DEFAULT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
QOS_HINTS = {
    'pose_estimate/goal': _LATCHED,
    'servo/converged': _LATCHED,
    'camera/image_raw': qos_profile_sensor_data,
}

BAG_VERSION = 8
DISCOVERY_PERIOD_S = 0.1
_TYPESTORE = get_typestore(getattr(Stores, 'ROS2_JAZZY', None) or Stores.ROS2_HUMBLE)


class BagExistsError(FileExistsError):
    """The output bag directory exists already; bags are never overwritten."""


def default_bag_name():
    """``cnn_ibvs_YYYY_MM_DD-HH_MM_SS``, like rosbag2's default."""
    return datetime.now().strftime('cnn_ibvs_%Y_%m_%d-%H_%M_%S')


def import_message_type(type_name):
    """The Python class of ``pkg/msg/Type`` (ValueError with the reason if not importable)."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise ValueError(f"bad message type '{type_name}': expected pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type '{type_name}' is not installed: {exc}") from None


def adapted_qos(offers):
    """Subscription QoS compatible with all offered profiles, keeping the best service."""
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _qos_time(duration):
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def to_bag_qos(profile):
    """An rclpy QoSProfile as the rosbags Qos stored in metadata.yaml."""
    return Qos(
        QosHistory(int(profile.history)), int(profile.depth),
        QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
        _qos_time(profile.deadline), _qos_time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)), _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions))


def _relative(name):
    return name.lstrip('/')


class BagRecorder:
    """Record topics seen by ``node`` into a new MCAP rosbag2 bag at ``out_dir``.

    ``topics`` is an iterable of names, or a dict name -> ``pkg/msg/Type`` (``None`` = find the
    type in the graph).  Relative names resolve in the node's namespace; the bag holds the fully
    qualified names.  The node must be spun by the caller after :meth:`start`; :meth:`stop`
    closes the bag.  Thread-safe with multi-threaded executors.
    """

    def __init__(self, node, out_dir, topics=SERVO_TOPICS):
        self._node = node
        self.path = Path(out_dir)
        if self.path.exists():
            raise BagExistsError(f'{self.path} exists already; refusing to overwrite a bag '
                                 '(choose another -o or remove it)')
        items = topics.items() if isinstance(topics, dict) else ((t, None) for t in topics)
        self._wanted = {node.resolve_topic_name(name): kind for name, kind in items}
        if not self._wanted:
            raise ValueError('no topics to record')
        self._lock = threading.Lock()
        self._writer = None
        self._timer = None
        self._subs = {}          # topic -> Subscription
        self._counts = {}        # topic -> messages written
        self._skipped = {}       # topic -> reason it cannot be recorded

    @property
    def topics(self):
        """Fully qualified names of the topics asked for."""
        return list(self._wanted)

    @property
    def counts(self):
        """Messages written so far, per subscribed topic."""
        with self._lock:
            return dict(self._counts)

    @property
    def missing(self):
        """Topics not recorded (yet): name -> reason."""
        reasons = dict(self._skipped)
        for topic in self._wanted:
            if topic not in self._subs and topic not in reasons:
                reasons[topic] = 'no publisher seen'
        return reasons

    def start(self):
        """Create the bag and subscribe: now where publishers or a type are known, else later."""
        writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._writer = writer
        self._discover(subscribe_typed=True)
        self._timer = self._node.create_timer(DISCOVERY_PERIOD_S, self._discover)
        return self

    def stop(self):
        """Close the bag (writes metadata.yaml), unsubscribe and return the counts.

        Safe to call twice, from any thread, and after the context was shut down.
        """
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is not None:
                writer.close()
            counts = dict(self._counts)
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = None
        for sub in self._subs.values():
            self._node.destroy_subscription(sub)
        return counts

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False

    def _discover(self, subscribe_typed=False):
        """Subscribe to wanted topics that have publishers now (typed ones too if asked)."""
        pending = [t for t in self._wanted if t not in self._subs and t not in self._skipped]
        if not pending:
            return
        graph = dict(self._node.get_topic_names_and_types())
        for topic in pending:
            given = self._wanted[topic]
            types = graph.get(topic, [])
            offers = [i.qos_profile for i in self._node.get_publishers_info_by_topic(topic)]
            if given is not None and types and given not in types:
                self._skip(topic, f"type {given} was given but the graph has {', '.join(types)}")
            elif offers and (given is not None or len(types) == 1):
                self._subscribe(topic, given or types[0], adapted_qos(offers), offers)
            elif offers and len(types) > 1:
                self._skip(topic, f"several types on the topic: {', '.join(types)}")
            elif given is not None and subscribe_typed:
                # No publisher to match yet: the interface's QoS, stored as the offered one.
                hint = QOS_HINTS.get(_relative(topic), _DEFAULT_QOS)
                self._subscribe(topic, given, hint, [hint])

    def _skip(self, topic, reason):
        self._skipped[topic] = reason
        self._node.get_logger().warning(f'not recording {topic}: {reason}')

    def _subscribe(self, topic, type_name, qos, offers):
        try:
            msg_class = import_message_type(type_name)
            if type_name not in _TYPESTORE.types:
                raise ValueError(f"type '{type_name}' unknown to the rosbags typestore")
        except ValueError as exc:
            self._skip(topic, str(exc))
            return
        with self._lock:
            if self._writer is None:
                return
            connection = self._writer.add_connection(
                topic, type_name, typestore=_TYPESTORE,
                offered_qos_profiles=[to_bag_qos(o) for o in offers])
            self._counts[topic] = 0

        def on_message(data, _topic=topic, _connection=connection):
            stamp = self._node.get_clock().now().nanoseconds
            with self._lock:
                if self._writer is not None:
                    self._writer.write(_connection, stamp, data)
                    self._counts[_topic] += 1

        self._subs[topic] = self._node.create_subscription(
            msg_class, topic, on_message, qos, raw=True)
        self._node.get_logger().info(
            f'recording {topic} [{type_name}] '
            f'({qos.reliability.name.lower()}, {qos.durability.name.lower()})')


def format_summary(path, counts, missing):
    """Human-readable per-topic message counts."""
    lines = [f'bag: {path}']
    width = max([len(t) for t in list(counts) + list(missing)] + [5])
    for topic, count in sorted(counts.items()):
        lines.append(f'  {topic:<{width}}  {count:>7d} msgs')
    for topic, reason in sorted(missing.items()):
        lines.append(f'  {topic:<{width}}  {"-":>7}       ({reason})')
    lines.append(f'  total: {sum(counts.values())} messages')
    return '\n'.join(lines)


def _topic_spec(text):
    """``name`` or ``name:pkg/msg/Type``."""
    name, _, kind = text.partition(':')
    if not name:
        raise argparse.ArgumentTypeError(f"bad topic '{text}'")
    return name, kind or None


def add_arguments(parser):
    """Arguments of ``cnn_ibvs record``."""
    parser.add_argument(
        'topics', nargs='*', type=_topic_spec, metavar='TOPIC[:TYPE]',
        help='topics to record; relative names resolve in --namespace; the type (pkg/msg/Type) '
             'is found in the graph unless given (default: the servo topics: '
             + ', '.join(SERVO_TOPICS) + ')')
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='bag directory to create; never overwritten '
                             '(default: ./cnn_ibvs_YYYY_MM_DD-HH_MM_SS)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop after S seconds (default: until Ctrl-C)')
    parser.add_argument('--images', action='store_true',
                        help='also record ' + ', '.join(IMAGE_TOPICS) + ' (large)')
    parser.add_argument('-n', '--namespace', default='',
                        help='namespace the relative topic names resolve in (default: none)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='stamp messages with /clock time instead of system time')


def drain(executor, recorder, idle_spins=5, max_s=2.0):
    """Spin until ``idle_spins`` spins in a row write nothing: takes what has arrived already."""
    deadline = time.monotonic() + max_s
    idle, total = 0, sum(recorder.counts.values())
    while idle < idle_spins and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
        before, total = total, sum(recorder.counts.values())
        idle = idle + 1 if total == before else 0


def run(args):
    """``cnn_ibvs record``: record until Ctrl-C/SIGTERM or --duration, then print a summary.

    The first Ctrl-C stops recording, writes what was already received and closes the bag;
    a second one skips that drain (the bag is still closed).
    """
    if args.duration is not None and args.duration <= 0:
        print(f'error: --duration must be > 0 (got {args.duration})')
        return 2
    topics = dict(args.topics) if args.topics else dict.fromkeys(SERVO_TOPICS)
    if args.images:
        topics.update((t, None) for t in IMAGE_TOPICS if t not in topics)
    out = args.output or Path(default_bag_name())
    if out.exists():
        print(f'error: {out} exists already; refusing to overwrite a bag')
        return 1

    stop = threading.Event()

    def request_stop(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(
        'cnn_ibvs_recorder', namespace=args.namespace,
        parameter_overrides=[Parameter('use_sim_time', value=args.use_sim_time)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    recorder = None
    try:
        recorder = BagRecorder(node, out, topics)
        until = 'for %.1f s' % args.duration if args.duration else 'until Ctrl-C'
        print(f'recording {len(recorder.topics)} topics to {out} {until}', flush=True)
        recorder.start()
        deadline = time.monotonic() + args.duration if args.duration else None
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.1)
        drain(executor, recorder)
    except KeyboardInterrupt:
        pass
    except (BagExistsError, ValueError) as exc:
        print(f'error: {exc}')
        return 1
    finally:
        if recorder is not None:
            counts = recorder.stop()
            print(format_summary(out, counts, recorder.missing), flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
