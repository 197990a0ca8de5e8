"""``cnn_ibvs bench-loop``: latency of the loop across processes, and frames dropped.

Starts the three nodes as processes, takes a goal at the home pose and enables the
controller, then listens from this (fourth) process.  The estimator stamps each estimate
with its image's stamp and the controller stamps ``servo/error`` (published with each
``cmd_twist``) with the estimate's, so the same stamp ties an image to its estimate and its
command.  Latency = wall-clock arrival here of the estimate (or the command) minus arrival
here of the frame's ``camera/camera_info``, which the simulator publishes right after the
image with the same stamp: so the figure includes the image's transport to the estimator,
decoding, inference and the controller, but not this probe decoding 0.5 MB images itself.
A frame is dropped when the simulator published it (ground truth, reliable) and no estimate
with its stamp came.
"""
import json
import time

import rclpy
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo

from cnn_ibvs_ros.tools.faults import controller_parameters
from cnn_ibvs_ros.tools.loop_client import LoopClient
from cnn_ibvs_ros.tools.processes import NodeGroup
from cnn_ibvs_ros.core.timing import latency_stats


def _key(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class LatencyProbe(LoopClient):
    """Arrival times (wall, s) of images, estimates, commands and ground truth by stamp."""

    def __init__(self, check=None, **kwargs):
        super().__init__('cnn_ibvs_bench_loop', check, **kwargs)
        self.arrivals = {'image': {}, 'estimate': {}, 'command': {}, 'truth': {}}
        self.recording = False
        for kind, msg_type, topic, qos in (
                ('image', CameraInfo, 'camera/camera_info', qos_profile_sensor_data),
                ('estimate', PoseWithCovarianceStamped, 'pose_estimate/current', 10),
                ('command', TwistStamped, 'servo/error', 10),
                ('truth', PoseStamped, 'ground_truth/camera_pose', 10)):
            self.create_subscription(msg_type, topic, self._recorder(kind), qos)

    def _recorder(self, kind):
        table = self.arrivals[kind]

        def on_message(msg):
            if self.recording:
                table.setdefault(_key(msg.header), time.perf_counter())
        return on_message


def latency_figures(arrivals):
    """Latency percentiles and drop counts from a probe's arrival tables."""
    images, estimates, commands = arrivals['image'], arrivals['estimate'], arrivals['command']
    published = set(arrivals['truth'])
    to_estimate = [1e3 * (estimates[k] - images[k]) for k in estimates if k in images]
    to_command = [1e3 * (commands[k] - images[k]) for k in commands if k in images]
    return {
        'frames_published': len(published),
        'frames_dropped': len(published - set(estimates)),
        'commands_missing': len(published - set(commands)),
        'image_to_estimate': latency_stats(to_estimate),
        'image_to_command': latency_stats(to_command),
    }


def measure(duration=60.0, model='', warmup=5.0, log=print):
    """Run the loop for ``duration`` s after ``warmup`` s; return the figures."""
    params = {'pose_estimator': {'use_sim_time': True, 'model_path': model},
              'servo_controller': dict(controller_parameters(model), use_sim_time=True)}
    with NodeGroup(params) as nodes:
        rclpy.init()
        probe = LatencyProbe(check=nodes.check_alive)
        try:
            probe.request_goal_capture(timeout=60)
            probe.set_enabled(True)
            log(f'loop running; warming up {warmup:g} s, then measuring {duration:g} s ...')
            probe.spin_for(warmup)
            probe.recording = True
            probe.spin_for(duration)
            # let in-flight estimates for the last frames arrive, but count no new frames
            published = dict(probe.arrivals['truth'])
            probe.spin_for(0.5)
            probe.arrivals['truth'] = published
        finally:
            probe.destroy_node()
            rclpy.try_shutdown()
    figures = latency_figures(probe.arrivals)
    figures['duration_s'] = duration
    return figures


def add_arguments(parser):
    """Options of ``cnn_ibvs bench-loop``."""
    parser.add_argument('--duration', type=float, default=60.0, help='seconds measured (default 60)')
    parser.add_argument('--model', default='', help="checkpoint ('' = shipped model)")
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')


def run(args):
    """Print loop latency and drop figures."""
    figures = measure(args.duration, args.model, log=(lambda *a: None) if args.json else print)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print(f"over {figures['duration_s']:g} s at the camera rate: {figures['frames_published']} frames "
          f"published, {figures['frames_dropped']} without an estimate, "
          f"{figures['commands_missing']} without a command")
    for name in ('image_to_estimate', 'image_to_command'):
        f = figures[name]
        if f['samples']:
            print(f"  {name.replace('_', ' '):18s}: p50 {f['p50_ms']:6.2f} ms   p99 {f['p99_ms']:6.2f} ms"
                  f"   max {f['max_ms']:6.2f} ms   ({f['samples']} samples)")
    return 0
