"""Do camera frames of a given size get from one process to another?  (``cnn_ibvs stream-check``)

A child process publishes ``frames`` rgb8 images of ``width`` x ``height`` at ``rate`` Hz with
sensor-data QoS once this process's subscriber (the pose estimator's image QoS: best effort,
keep last 1) has matched; this process counts what arrives.  Run it with and without
``FASTRTPS_DEFAULT_PROFILES_FILE`` to see what the transport profile changes.
"""
import json
import os
import subprocess
import sys
import time

PUBLISHER_NODE = 'cnn_ibvs_stream_publisher'


def _publish(width, height, frames, rate, topic):
    """Child process: wait for a subscriber, then publish the frames at ``rate``."""
    import numpy as np
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    from cnn_ibvs_ros.nodes.image_conversion import rgb_to_image_msg
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node(PUBLISHER_NODE)
    pub = node.create_publisher(Image, topic, qos_profile_sensor_data)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)                      # let the match settle on both sides
    image = np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)
    start = time.monotonic()
    for k in range(frames):
        msg = rgb_to_image_msg(image)
        msg.header.stamp.sec, msg.header.stamp.nanosec = k, 0
        pub.publish(msg)
        time.sleep(max(0.0, start + (k + 1) / rate - time.monotonic()))
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()


def measure(width, height, frames=60, rate=30.0, topic='stream_check/image_raw', env=None,
            timeout=60.0):
    """Frames received of ``frames`` sent across processes: {'sent', 'received', 'seconds'}."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from cnn_ibvs_ros.nodes.pose_estimator_node import IMAGE_QOS

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('cnn_ibvs_stream_check', context=context)
    received = set()
    node.create_subscription(Image, topic, lambda m: received.add(m.header.stamp.sec), IMAGE_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    code = ('import sys; from cnn_ibvs_ros.tools.stream_check import _publish; '
            f'_publish({width}, {height}, {frames}, {rate}, {topic!r})')
    child = subprocess.Popen([sys.executable, '-c', code], env=env or dict(os.environ))
    start = time.monotonic()
    try:
        while child.poll() is None and time.monotonic() - start < timeout:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return {'width': width, 'height': height, 'sent': frames, 'received': len(received),
            'seconds': round(time.monotonic() - start, 2),
            'profile': (env or os.environ).get('FASTRTPS_DEFAULT_PROFILES_FILE', '')}


def add_arguments(parser):
    """Options of ``cnn_ibvs stream-check``."""
    parser.add_argument('--sizes', nargs='+', default=['640x480', '1280x720', '1920x1080'],
                        help='WIDTHxHEIGHT of the frames (default: 640x480 1280x720 1920x1080)')
    parser.add_argument('--frames', type=int, default=60, help='frames per size (default 60)')
    parser.add_argument('--rate', type=float, default=30.0, help='Hz (default 30)')


def run(args):
    """Print one JSON line per size: frames sent and received."""
    sizes = []
    for size in args.sizes:
        try:
            width, height = (int(v) for v in size.lower().split('x'))
        except ValueError:
            print(f'cnn_ibvs stream-check: expected WIDTHxHEIGHT, got {size!r}', file=sys.stderr)
            return 2
        sizes.append((width, height))
    for width, height in sizes:
        print(json.dumps(measure(width, height, args.frames, args.rate)), flush=True)
    return 0
