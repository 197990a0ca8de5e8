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
with its stamp came.  Where the time goes: the estimator's and the controller's own stage
timings (``... ms p50/p99`` on their ``/diagnostics``, over their last 1800 frames); the rest of
image -> estimate is the image's transport and deserialisation.

``--camera-sizes WxH ...`` measures the estimator alone at a real camera's frame sizes: for
each size a fresh estimator process gets a simulator frame resized to that size from this
process at the camera rate (sensor-data QoS, the package's DDS profile) for ``--duration``
seconds; latency = this process's ``publish`` call -> the estimate's arrival here, so it
includes serialising the frame; frames without an estimate are those the estimator skipped
(busy) or never received.
"""
import argparse
import json
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from cnn_ibvs_ros.tools.faults import controller_parameters
from cnn_ibvs_ros.tools.loop_client import LoopClient
from cnn_ibvs_ros.tools.processes import NodeGroup
from cnn_ibvs_ros.core.realtime import DEFAULT_OPENCV_THREADS, DEFAULT_PRIORITY, MAX_PRIORITY
from cnn_ibvs_ros.core.timing import latency_stats


STAGE_SUFFIX = ' ms p50/p99'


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
        self.stages = {}     # node role ('estimator', 'servo') -> {stage: 'p50/p99'}

    def on_diagnostic_status(self, status):
        role = status.name.rpartition(': ')[2]
        stages = {kv.key[:-len(STAGE_SUFFIX)]: kv.value for kv in status.values
                  if kv.key.endswith(STAGE_SUFFIX)}
        if stages:
            self.stages[role] = stages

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


def measure(duration=60.0, model='', warmup=5.0, log=print, thread_priority=DEFAULT_PRIORITY,
            method='cnn', crop_model='', opencv_threads=DEFAULT_OPENCV_THREADS):
    """Run the loop for ``duration`` s after ``warmup`` s; return the figures.

    ``thread_priority``: the estimator's and the controller's (0 = normal scheduling);
    ``method``: the estimator's (cnn or cnn_aligned: both part-relative with the shipped model);
    ``crop_model``: its ``crop_model_path`` ('' = the shipped crop stage, 'none' = none);
    ``opencv_threads``: its ``opencv_threads`` (0 = OpenCV's default pool).
    """
    params = {'pose_estimator': {'use_sim_time': True, 'model_path': model, 'method': method,
                                 'crop_model_path': crop_model,
                                 'thread_priority': thread_priority,
                                 'opencv_threads': opencv_threads},
              'servo_controller': dict(controller_parameters(model), use_sim_time=True,
                                       thread_priority=thread_priority)}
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
    figures['thread_priority'] = thread_priority
    figures['method'] = method
    figures['crop_model'] = crop_model
    figures['opencv_threads'] = opencv_threads
    figures['stages_ms_p50_p99'] = probe.stages
    return figures


def measure_camera_size(width, height, duration=20.0, model='', rate=30.0, warmup=3.0,
                        thread_priority=DEFAULT_PRIORITY,
                        opencv_threads=DEFAULT_OPENCV_THREADS):
    """The estimator alone fed ``width`` x ``height`` frames at ``rate`` Hz; its figures."""
    import cv2
    from cnn_ibvs_ros.nodes.image_conversion import rgb_to_image_msg
    from cnn_ibvs_ros.simulation.sim import MH5Sim

    sim = MH5Sim()
    frame = cv2.resize(sim.render(), (width, height), interpolation=cv2.INTER_LINEAR)
    sim.close()
    params = {'pose_estimator': {'model_path': model, 'thread_priority': thread_priority,
                                 'opencv_threads': opencv_threads}}
    with NodeGroup(params, nodes=('pose_estimator',)) as nodes:
        rclpy.init()
        probe = LatencyProbe(check=nodes.check_alive)
        publisher = probe.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        sent = {}
        try:
            probe.spin_until(lambda: publisher.get_subscription_count() > 0, 30.0,
                             'the estimator to subscribe')
            start = time.perf_counter()
            for k in range(int((warmup + duration) * rate)):
                probe.recording = k >= warmup * rate
                msg = rgb_to_image_msg(frame, frame_id='camera_optical_frame')
                msg.header.stamp.sec, msg.header.stamp.nanosec = k, 0
                if probe.recording:
                    sent[_key(msg.header)] = time.perf_counter()
                publisher.publish(msg)
                probe.spin_for(max(0.0, start + (k + 1) / rate - time.perf_counter()))
            probe.spin_for(1.5)      # the last estimates, and a diagnostics period
        finally:
            probe.destroy_node()
            rclpy.try_shutdown()
    estimates = probe.arrivals['estimate']
    return {'width': width, 'height': height, 'rate_hz': rate, 'frames_sent': len(sent),
            'frames_estimated': len(set(sent) & set(estimates)),
            'frame_to_estimate': latency_stats(
                [1e3 * (estimates[k] - t) for k, t in sent.items() if k in estimates]),
            'stages_ms_p50_p99': probe.stages.get('estimator', {})}


def _size(text):
    try:
        width, height = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected WIDTHxHEIGHT, got {text!r}') from None
    if width < 8 or height < 8:
        raise argparse.ArgumentTypeError(f'frame size {text!r} is too small (8x8 at least)')
    return width, height


def add_arguments(parser):
    """Options of ``cnn_ibvs bench-loop``."""
    parser.add_argument('--duration', type=float, default=60.0, help='seconds measured (default 60)')
    parser.add_argument('--model', default='', help="checkpoint ('' = shipped model)")
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--method', choices=('cnn', 'cnn_aligned'), default='cnn',
                        help="the estimator's method (default cnn)")
    parser.add_argument('--crop-model', default='',
                        help="the estimator's crop stage ('' = the shipped one, 'none' = none)")
    parser.add_argument('--thread-priority', type=int, default=DEFAULT_PRIORITY,
                        choices=range(MAX_PRIORITY + 1), metavar=f'0..{MAX_PRIORITY}',
                        help="the estimator's and the controller's thread_priority (SCHED_FIFO; "
                             f'0 = normal scheduling; default {DEFAULT_PRIORITY})')
    parser.add_argument('--opencv-threads', type=int, default=DEFAULT_OPENCV_THREADS,
                        choices=range(65), metavar='0..64',
                        help="the estimator's opencv_threads (1 = OpenCV on its callers' "
                             "threads; 0 = OpenCV's own pool, one per core; default "
                             f'{DEFAULT_OPENCV_THREADS})')
    parser.add_argument('--camera-sizes', nargs='+', type=_size, metavar='WxH',
                        help='instead of the loop: the estimator alone at these frame sizes '
                             '(e.g. 640x480 1280x720 1920x1080), --duration s each')


def _run_camera_sizes(args):
    results = []
    for width, height in args.camera_sizes:
        if not args.json:
            print(f'{width}x{height}: estimator alone, {args.duration:g} s ...', file=sys.stderr)
        f = measure_camera_size(width, height, args.duration, args.model,
                                thread_priority=args.thread_priority,
                                opencv_threads=args.opencv_threads)
        results.append(f)
        if not args.json:
            lat = f['frame_to_estimate']
            print(f"{width}x{height}: {f['frames_estimated']} of {f['frames_sent']} frames estimated; "
                  f"frame -> estimate p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms; "
                  'stages (ms p50/p99) ' +
                  ', '.join(f'{k} {v}' for k, v in f['stages_ms_p50_p99'].items()), flush=True)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def run(args):
    """Print loop latency and drop figures (or the estimator's at ``--camera-sizes``)."""
    if args.camera_sizes:
        return _run_camera_sizes(args)
    figures = measure(args.duration, args.model, log=(lambda *a: None) if args.json else print,
                      thread_priority=args.thread_priority, method=args.method,
                      crop_model=args.crop_model, opencv_threads=args.opencv_threads)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print(f"over {figures['duration_s']:g} s at the camera rate (method {figures['method']}, "
          f"crop stage {figures['crop_model'] or 'shipped'}, "
          f"thread_priority {figures['thread_priority']}, opencv_threads "
          f"{figures['opencv_threads']}): {figures['frames_published']} frames "
          f"published, {figures['frames_dropped']} without an estimate, "
          f"{figures['commands_missing']} without a command")
    for name in ('image_to_estimate', 'image_to_command'):
        f = figures[name]
        if f['samples']:
            print(f"  {name.replace('_', ' '):18s}: p50 {f['p50_ms']:6.2f} ms   p99 {f['p99_ms']:6.2f} ms"
                  f"   max {f['max_ms']:6.2f} ms   ({f['samples']} samples)")
    for role, stages in figures['stages_ms_p50_p99'].items():
        print(f'  {role} stages (ms p50/p99): ' +
              ', '.join(f'{stage} {value}' for stage, value in stages.items()))
    return 0
