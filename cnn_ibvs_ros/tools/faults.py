"""``cnn_ibvs faults``: fault injection on the running loop, and a soak mode.

Starts the three nodes as processes (:mod:`cnn_ibvs_ros.tools.processes`) and drives them from this
process (:class:`~cnn_ibvs_ros.tools.loop_client.LoopClient`) through scenarios, each measured on the
simulator's ground truth:

* ``garbage``        -- 1 s each of noise, black and white frames on ``camera/image_raw`` at the
  goal (converged): the arm must not move (target < 2 mm).
* ``bad-commands``   -- NaN, infinite, wrong-frame, future-stamped and expired ``cmd_twist``
  with the controller disabled: the arm must not move.
* ``kill-estimator`` / ``kill-controller`` -- SIGKILL mid-servo (saturated speed): travel after
  the kill (target < 15 mm); restart it: time until estimates flow again, no motion until
  re-enabled (the controller latches a fault), then convergence after re-enable.
* ``restart-sim``    -- SIGKILL the simulator mid-servo and start it again: the new arm (at
  home) must not move until re-enabled.
* ``clock-stop``     -- SIGSTOP the simulator mid-servo (``/clock`` stops): time until the
  controller reports a fault on wall time, diagnostics rate during the outage, travel after
  SIGCONT.
* ``restarts``       -- ``--restarts`` times: SIGKILL the estimator and start it again; time
  until its estimates arrive here (from its start, and from its "model loaded" line).
* ``delay``          -- ``--trials`` servo trials each as the machine is, and with two CPU hogs,
  with delay compensation on and off: estimates to convergence (steps) and overshoot.

``--soak MINUTES`` instead repeats teach / move / servo cycles with a fault injected every
third cycle, and reports crashes, resident memory of each node and image -> command latency.
"""
import argparse
import json
import math
import random
import signal
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Bool

from cnn_ibvs_ros.nodes.image_conversion import rgb_to_image_msg
from cnn_ibvs_ros.tools.loop_client import CONTROLLER_STATUS, LoopClient
from cnn_ibvs_ros.nodes.msg_conversions import (pose4_to_pose_stamped, pose_stamped_to_pose4,
                                                stamp_to_seconds)
from cnn_ibvs_ros.core.pose import pose_error
from cnn_ibvs_ros.tools.processes import NodeGroup
from cnn_ibvs_ros.core.timing import latency_stats

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SCENARIOS = ('garbage', 'bad-commands', 'kill-estimator', 'kill-controller', 'restart-sim',
             'clock-stop', 'restarts', 'delay')
GOAL = np.array([0.40, 0.0, 0.36, 0.0])               # base_link, inside the trained range
FAR = np.array([0.03, -0.03, 0.06, math.radians(20)])  # start offset: saturated for a while
TELEPORT_TOLERANCE = 2e-4
KILL_SETTLE = 1.0       # s of sim time after a kill over which its travel is measured
RANGE_MARGIN = 0.1
# a line each node logs once it is up (its subscriptions and publishers exist)
READY_LINES = {'pose_estimator': b'model loaded', 'servo_controller': b'servo_controller ready',
               'mh5_sim': b'MH5 simulator up'}


def controller_parameters(model=''):
    """Controller parameters that suit the checkpoint: its reference frame and trained range."""
    from cnn_ibvs_ros.learning.checkpoint import load_estimator

    estimator = load_estimator(model or None, 'cpu')
    low, high = [], []
    for name in ('x', 'y', 'z', 'rz'):
        lo, hi = estimator.pose_ranges[name]
        margin = RANGE_MARGIN * (hi - lo)
        low.append(lo - margin)
        high.append(hi + margin)
    if high[3] - low[3] >= 2 * math.pi:
        low[3], high[3] = -math.pi, math.pi
    # Only the part-relative models mark garbage invalid: re-anchoring after a jump is safe there.
    return {'reference_frame': estimator.reference_frame, 'trusted_min': low,
            'trusted_max': high, 'reanchor_after': 3 if estimator.reference_frame == 'part' else 0}


class FaultDriver(LoopClient):
    """Ground truth, controller state and estimate arrivals; garbage and bad-command sources."""

    def __init__(self, check=None, **kwargs):
        super().__init__('cnn_ibvs_faults', check, **kwargs)
        self.truths = []                 # (wall, sim stamp, pose4), the last 2000
        self.truth_count = 0             # every one received
        self.states = []                 # (wall, state, message)
        self.diag_times = []
        self.estimate_times = []
        self.converged = False
        self.images, self.commands = {}, {}   # stamp key -> wall arrival (latency)
        # depth 1, best effort: the newest pose only, so a busy driver does not measure from a
        # stale one
        self.create_subscription(PoseStamped, 'ground_truth/camera_pose', self._on_truth,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_subscription(PoseWithCovarianceStamped, 'pose_estimate/current',
                                 lambda m: self.estimate_times.append(time.monotonic()), 10)
        self.create_subscription(Bool, 'servo/converged', self._on_converged, LATCHED)
        self.create_subscription(CameraInfo, 'camera/camera_info', self._stamp_in(self.images),
                                 qos_profile_sensor_data)
        self.create_subscription(TwistStamped, 'servo/error', self._on_error, 10)
        self.errors = []                 # servo/error of the current trial
        self.image_pub = self.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        self.cmd_pub = self.create_publisher(TwistStamped, 'cmd_twist', 10)
        self.teleport_pub = self.create_publisher(PoseStamped, 'mh5_sim/teleport', 10)
        self._record_command = self._stamp_in(self.commands)
        self.params_client = self.create_client(SetParameters, 'servo_controller/set_parameters')

    def set_controller(self, **values):
        """Set controller parameters at run time; RuntimeError if refused."""
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        for result in self.call(self.params_client, request).results:
            if not result.successful:
                raise RuntimeError(f'servo_controller refused {values}: {result.reason}')

    # -- callbacks -----------------------------------------------------------------------
    def _on_truth(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        self.truths.append((time.monotonic(), stamp, pose_stamped_to_pose4(msg)))
        self.truth_count += 1
        del self.truths[:-2000]

    def on_diagnostic_status(self, status):
        if status.name.endswith(CONTROLLER_STATUS):
            state = next((kv.value for kv in status.values if kv.key == 'state'), '')
            self.states.append((time.monotonic(), state, status.message))
            self.diag_times.append(time.monotonic())
            del self.states[:-500]

    def _on_converged(self, msg):
        self.converged = msg.data

    def _on_error(self, msg):
        self._record_command(msg)
        t = msg.twist
        self.errors.append(np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.z]))

    def _stamp_in(self, table):
        def record(msg):
            key = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            table.setdefault(key, time.monotonic())
        return record

    # -- helpers -------------------------------------------------------------------------
    @property
    def state(self):
        return self.states[-1][1] if self.states else ''

    def truth_after(self, wall):
        return [pose for t, _, pose in self.truths if t >= wall]

    def travel_mm(self, reference, wall):
        """Largest distance (mm) of the camera from ``reference`` in the truths after ``wall``."""
        poses = self.truth_after(wall)
        if not poses:
            return None
        return float(1e3 * max(np.linalg.norm(p[:3] - reference[:3]) for p in poses))

    def next_truth(self, timeout=20.0):
        """Wait for a fresh ground-truth frame; return its pose."""
        count = self.truth_count
        self.spin_until(lambda: self.truth_count > count, timeout, 'a ground-truth frame')
        return self.truths[-1][2]

    def teleport(self, pose, timeout=10.0):
        self.teleport_pub.publish(pose4_to_pose_stamped(pose))
        self.spin_until(lambda: self.truths and np.abs(pose_error(self.truths[-1][2], pose)).max()
                        < TELEPORT_TOLERANCE, timeout, f'the arm at {np.round(pose, 3).tolist()}')
        for _ in range(2):
            self.next_truth()

    def prepare(self, offset, goal=GOAL):
        """Goal image at ``goal``, start at goal + offset, enabled; returns the start pose."""
        self.set_enabled(False)
        self.teleport(goal)
        self.request_goal_capture(timeout=30.0)
        self.spin_for(0.3)
        start = goal + offset
        self.teleport(start)
        self.converged = False
        self.set_enabled(True)
        return start

    def wait_moving(self, start, distance=0.01, timeout=10.0):
        self.spin_until(lambda: self.truths and
                        np.linalg.norm(self.truths[-1][2][:3] - start[:3]) > distance,
                        timeout, 'the arm to move')

    def wait_state(self, states, since, timeout):
        """Wall seconds from ``since`` until the controller reports one of ``states``."""
        def seen():
            return next((t for t, s, _ in self.states if t >= since and s in states), None)
        self.spin_until(lambda: seen() is not None, timeout, f'controller state {states}')
        return seen() - since

    def converge(self, timeout=30.0):
        self.spin_until(lambda: self.converged, timeout, 'servo/converged')

    def publish_garbage(self, kind, seconds, shape=(360, 480), rate=30.0):
        rng = np.random.default_rng(0)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if kind == 'noise':
                image = rng.integers(0, 256, shape + (3,), dtype=np.uint8)
            else:
                image = np.full(shape + (3,), 0 if kind == 'black' else 255, dtype=np.uint8)
            msg = rgb_to_image_msg(image, frame_id='camera_optical_frame')
            msg.header.stamp = _stamp(self.truths[-1][1])
            self.image_pub.publish(msg)
            self.spin_for(1.0 / rate)


def _stamp(seconds):
    from builtin_interfaces.msg import Time
    sec, ns = divmod(int(round(seconds * 1e9)), 10**9)
    return Time(sec=sec, nanosec=ns)


def memory_mb(pid):
    """``{'rss', 'private', 'shared_memory'}`` in MB from /proc/<pid>/status, or None if gone.

    ``private`` is RssAnon (heap, Python objects: where a leak grows); ``shared_memory`` is
    RssShmem, the pages of DDS shared-memory segments (this process's and its peers') it has
    touched, bounded by the profile's segment size per live participant.
    """
    fields = {'VmRSS:': 'rss', 'RssAnon:': 'private', 'RssShmem:': 'shared_memory'}
    try:
        lines = Path(f'/proc/{pid}/status').read_text().splitlines()
    except OSError:
        return None
    values = {fields[line.split()[0]]: int(line.split()[1]) / 1024.0
              for line in lines if line.split() and line.split()[0] in fields}
    return values if len(values) == len(fields) else None


def scenario_garbage(driver, nodes):
    driver.prepare(np.zeros(4))
    driver.converge()
    driver.spin_for(0.5)
    result = {}
    for kind in ('noise', 'black', 'white'):
        reference = driver.next_truth()
        since = time.monotonic()
        driver.publish_garbage(kind, 1.0)
        driver.spin_for(0.5)
        states = sorted({s for t, s, _ in driver.states if t >= since})
        result[kind] = {'motion_mm': driver.travel_mm(reference, since), 'states': states}
    return result


def scenario_bad_commands(driver, nodes):
    driver.set_enabled(False)
    driver.spin_for(0.3)
    reference = driver.next_truth()
    since = time.monotonic()
    end = since + 1.0
    kinds = ('nan', 'inf', 'frame', 'future', 'expired')
    k = 0
    while time.monotonic() < end:
        kind = kinds[k % len(kinds)]
        k += 1
        msg = TwistStamped()
        msg.header.frame_id = 'tool0' if kind == 'frame' else 'base_link'
        sim_now = driver.truths[-1][1]
        if kind == 'future':
            msg.header.stamp = _stamp(sim_now + 1e6)
        elif kind == 'expired':
            msg.header.stamp = _stamp(max(sim_now - 1.0, 1e-3))
        msg.twist.linear.x = {'nan': math.nan, 'inf': math.inf}.get(kind, 0.2)
        driver.cmd_pub.publish(msg)
        driver.spin_for(1.0 / 60.0)
    driver.spin_for(0.3)
    return {'motion_mm': driver.travel_mm(reference, since), 'commands_sent': k}


def _kill_mid_servo(driver, nodes, name):
    """(reference pose, wall time of the kill, travel after it in mm, longest wall-time gap
    between the simulator's frames after it in s)."""
    start = driver.prepare(FAR)
    driver.wait_moving(start)
    reference = driver.next_truth()            # kill right after a frame: nothing in flight
    sim_kill = driver.truths[-1][1]
    t_kill = time.monotonic()
    nodes.kill(name)
    # Wait on sim time, not wall time: the simulator can stall after a participant dies (on a
    # loaded machine, or its writers waiting on the dead reader), and the command in force
    # then finishes its command_timeout after the stall.
    driver.spin_until(lambda: driver.truths[-1][1] >= sim_kill + KILL_SETTLE, 30.0,
                      f'the simulator {KILL_SETTLE:g} s of sim time past the kill')
    walls = [t_kill] + [t for t, _, _ in driver.truths if t >= t_kill]
    return reference, t_kill, driver.travel_mm(reference, t_kill), float(np.diff(walls).max())


def restart_until_data(driver, nodes, name, timeout=60.0):
    """Restart node ``name``; (s from its start, s from its 'up' log line) to the next estimate."""
    log = nodes.processes[name].log_path
    offset = log.stat().st_size if log.exists() else 0
    ready = []

    def up():
        if not ready:
            with open(log, 'rb') as stream:
                stream.seek(offset)
                if READY_LINES[name] in stream.read():
                    ready.append(time.monotonic())
        return ready

    t_start = time.monotonic()
    nodes.restart(name)
    estimates = len(driver.estimate_times)
    driver.spin_until(lambda: up() and len(driver.estimate_times) > estimates
                      and driver.estimate_times[-1] > ready[0], timeout,
                      f'estimates after restarting {name}')
    first = next(t for t in driver.estimate_times[estimates:] if t > ready[0])
    return round(first - t_start, 2), round(first - ready[0], 2)


def _restart_and_recover(driver, nodes, name, recapture):
    before = driver.truths[-1][2]
    from_start, from_ready = restart_until_data(driver, nodes, name)
    settle = time.monotonic()
    driver.spin_for(3.0)
    result = {'data_flow_s': from_start, 'data_flow_after_ready_s': from_ready,
              'state_after_restart': driver.state,
              'travel_after_restart_mm': driver.travel_mm(before, settle)}
    driver.set_enabled(True)
    if recapture:
        driver.request_goal_capture(timeout=30.0)
    driver.converged = False
    t0 = time.monotonic()
    driver.converge()
    result['recovered_after_enable_s'] = round(time.monotonic() - t0, 2)
    return result


def scenario_kill(name):
    def run(driver, nodes):
        _, _, travel, gap = _kill_mid_servo(driver, nodes, name)
        result = {'travel_after_kill_mm': travel, 'frame_gap_after_kill_s': round(gap, 3)}
        result.update(_restart_and_recover(driver, nodes, name,
                                           recapture=name == 'pose_estimator'))
        return result
    return run


def scenario_restart_sim(driver, nodes):
    start = driver.prepare(FAR)
    driver.wait_moving(start)
    nodes.kill('mh5_sim')
    t_start = time.monotonic()
    nodes.restart('mh5_sim')
    truths = driver.truth_count
    driver.spin_until(lambda: driver.truth_count > truths, 60.0, 'the new simulator')
    first = driver.truths[-1]
    estimates = len(driver.estimate_times)
    driver.spin_until(lambda: any(t > first[0] for t in driver.estimate_times[estimates:]), 30.0,
                      'estimates from the new simulator')
    flow = next(t for t in driver.estimate_times[estimates:] if t > first[0]) - t_start
    driver.spin_for(3.0)
    return {'data_flow_s': round(flow, 2), 'state_after_restart': driver.state,
            'travel_after_restart_mm': driver.travel_mm(first[2], first[0])}


def scenario_clock_stop(driver, nodes):
    start = driver.prepare(FAR)
    driver.wait_moving(start)
    reference = driver.next_truth()
    t_stop = time.monotonic()
    nodes.kill('mh5_sim', signal.SIGSTOP)
    try:
        detect = driver.wait_state(('fault', 'stale_input'), t_stop, 5.0)
        driver.spin_for(2.0)
        outage = [t for t in driver.diag_times if t >= t_stop + detect]
        rate = (len(outage) - 1) / (outage[-1] - outage[0]) if len(outage) > 1 else 0.0
    finally:
        nodes.processes['mh5_sim'].process.send_signal(signal.SIGCONT)
        nodes.killed.discard('mh5_sim')
    t_cont = time.monotonic()
    driver.spin_for(1.5)
    return {'fault_detected_after_s': round(detect, 3), 'diagnostics_hz_in_outage': round(rate, 2),
            'travel_after_resume_mm': driver.travel_mm(reference, t_cont),
            'state_after_resume': driver.state}


def scenario_restarts(driver, nodes, count):
    """SIGKILL the estimator while frames stream, restart it, time until estimates flow: x count."""
    tries = []
    for _ in range(count):
        nodes.kill('pose_estimator')
        driver.spin_for(0.2)
        tries.append(restart_until_data(driver, nodes, 'pose_estimator'))
    after_ready = [ready for _, ready in tries]
    return {'tries': count, 'start_to_data_s': [start for start, _ in tries],
            'ready_to_data_s': after_ready, 'max_ready_to_data_s': max(after_ready),
            'within_5_s': sum(t <= 5.0 for t in after_ready)}


def _trial(driver, offset, tolerances, timeout=30.0):
    """One servo trial from goal + offset: (steps to stay in tolerance, overshoot in mm/deg)."""
    driver.prepare(offset)
    driver.errors.clear()
    try:
        driver.converge(timeout)
    except TimeoutError:
        return None, None
    errors = np.array(driver.errors)
    outside = [i for i, e in enumerate(errors) if np.any(np.abs(e) >= tolerances)]
    steps = outside[-1] + 1 if outside else 0
    first = errors[0]
    beyond = np.max(-errors * np.sign(first), axis=0)       # past the goal, per axis
    scale = np.array([1e3, 1e3, 1e3, 180.0 / math.pi])
    return steps, [round(float(v), 2) for v in np.maximum(beyond, 0.0) * scale]


def scenario_delay(driver, nodes, trials, seed=0):
    """Steps and overshoot: as the machine is / with two CPU hogs, compensation on / off."""
    import subprocess
    rng = np.random.default_rng(seed)
    offsets = [np.array([*rng.uniform(-0.03, 0.03, 2), rng.uniform(-0.06, 0.06),
                         math.radians(rng.uniform(-20, 20))]) for _ in range(trials)]
    tolerances = np.array([0.0005, 0.0005, 0.0005, math.radians(0.2)])
    result = {}
    for load in ('as_is', 'two_hogs'):
        hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                for _ in range(2 if load == 'two_hogs' else 0)]
        try:
            for compensation in (True, False):
                driver.set_controller(delay_compensation=compensation)
                runs = [_trial(driver, offset, tolerances) for offset in offsets]
                steps = [s for s, _ in runs if s is not None]
                result[f'{load}, compensation {"on" if compensation else "off"}'] = {
                    'converged': f'{len(steps)}/{trials}',
                    'median_steps': float(np.median(steps)) if steps else None,
                    'steps': steps,
                    'max_overshoot_mm_mm_mm_deg': np.max([o for _, o in runs if o], axis=0)
                    .tolist() if steps else None}
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()
    driver.set_controller(delay_compensation=True)
    return result


RUNNERS = {
    'garbage': scenario_garbage,
    'bad-commands': scenario_bad_commands,
    'kill-estimator': scenario_kill('pose_estimator'),
    'kill-controller': scenario_kill('servo_controller'),
    'restart-sim': scenario_restart_sim,
    'clock-stop': scenario_clock_stop,
    'restarts': scenario_restarts,
    'delay': scenario_delay,
}


# -- soak --------------------------------------------------------------------------------
def soak(driver, nodes, minutes, seed=0, log=print):
    """Teach / move / servo cycles with a fault every third cycle for ``minutes``."""
    rng = random.Random(seed)
    end = time.monotonic() + 60.0 * minutes
    cycles, failures, windows = 0, 0, []
    rss = {name: [] for name in nodes.processes}
    faults = ('garbage', 'kill-estimator', 'clock-stop')
    while time.monotonic() < end:
        offset = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02),
                           rng.uniform(-0.04, 0.04), math.radians(rng.uniform(-15, 15))])
        driver.images.clear()
        driver.commands.clear()
        fault = faults[(cycles // 3) % len(faults)] if cycles % 3 == 2 else ''
        try:
            start = driver.prepare(offset)
            if fault == 'garbage':
                driver.publish_garbage('noise', 0.5)
            elif fault == 'kill-estimator':
                driver.wait_moving(start, 0.005)
                nodes.kill('pose_estimator')
                driver.spin_for(0.5)
                nodes.restart('pose_estimator')
                estimates = len(driver.estimate_times)
                driver.spin_until(lambda: len(driver.estimate_times) > estimates, 60.0,
                                  'estimates after the restart')
                driver.set_enabled(True)
                driver.request_goal_capture(timeout=30.0)
            elif fault == 'clock-stop':
                nodes.kill('mh5_sim', signal.SIGSTOP)
                try:
                    driver.spin_for(0.5)
                finally:
                    nodes.processes['mh5_sim'].process.send_signal(signal.SIGCONT)
                    nodes.killed.discard('mh5_sim')
                driver.spin_for(0.3)
                driver.set_enabled(True)
            driver.converge(30.0)
        except TimeoutError as exc:
            failures += 1
            log(f'  cycle {cycles} ({fault or "no fault"}): {exc}')
        latencies = [1e3 * (driver.commands[k] - driver.images[k])
                     for k in driver.commands if k in driver.images]
        windows.append((time.monotonic(), latencies))
        for name, proc in nodes.processes.items():
            rss[name].append((proc.process.pid, memory_mb(proc.process.pid)))
        cycles += 1
    nodes.check_alive()
    return dict({'minutes': minutes, 'cycles': cycles, 'not_converged': failures, 'crashes': 0},
                **soak_summary(windows, rss))


def soak_summary(windows, samples_by_node):
    """Memory growth and latency of a soak.

    ``windows``: [(monotonic time, [image -> command ms, ...])] a cycle each;
    ``samples_by_node``: {node: [(pid, :func:`memory_mb` or None)]} a cycle each.  Memory is
    that of each node's longest-lived process, first against last sample, per kind.
    """
    memory = {}
    for name, samples in samples_by_node.items():
        pids = [pid for pid, mb in samples if mb is not None]
        if not pids:
            continue
        pid = max(set(pids), key=pids.count)
        values = [mb for p, mb in samples if p == pid and mb is not None]
        memory[name] = {'samples': len(values)}
        for kind in ('rss', 'private', 'shared_memory'):
            before, after = values[0][kind], values[-1][kind]
            memory[name][kind] = {'first_mb': round(before, 1), 'last_mb': round(after, 1),
                                  'growth_pct': round(100.0 * (after / before - 1.0), 1)
                                  if before else None}
    start, end = (windows[0][0], windows[-1][0]) if windows else (0.0, 0.0)
    return {'memory': memory,
            'latency_first_minute': latency_stats(
                [v for t, lat in windows if t - start < 60.0 for v in lat]),
            'latency_last_minute': latency_stats(
                [v for t, lat in windows if end - t < 60.0 for v in lat])}


# -- command line ------------------------------------------------------------------------
def add_arguments(parser):
    """Options of ``cnn_ibvs faults``."""
    parser.add_argument('--scenarios', nargs='+', default=list(SCENARIOS), choices=SCENARIOS,
                        metavar='NAME', help=f'scenarios to run (default all: {", ".join(SCENARIOS)})')
    parser.add_argument('--restarts', type=int, default=20,
                        help='estimator restarts of the restarts scenario (default 20)')
    parser.add_argument('--trials', type=int, default=5,
                        help='servo trials per condition of the delay scenario (default 5)')
    parser.add_argument('--soak', type=float, default=0.0, metavar='MINUTES',
                        help='instead of the scenarios, MINUTES of cycles with faults')
    parser.add_argument('--model', default='', help="checkpoint ('' = the shipped model)")
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='override a node parameter (repeatable), as in cnn_ibvs demo')
    parser.add_argument('--json', action='store_true', help='print only the JSON report')


def _parameters(args):
    import yaml
    controller = dict(controller_parameters(args.model), use_sim_time=True)
    estimator = {'use_sim_time': True, 'model_path': args.model}
    # The faults are under test, not the CNN's z: the method that converges in the nominal scene
    # (cnn_aligned, the shipped config's, needs a part-relative model).
    estimator['method'] = 'cnn_aligned' if controller['reference_frame'] == 'part' else 'cnn'
    params = {'pose_estimator': estimator, 'servo_controller': controller}
    for text in args.set:
        key, _, value = text.partition('=')
        node, _, param = key.partition('.')
        if not (node and param):
            raise argparse.ArgumentTypeError(f'expected NODE.PARAM=VALUE, got {text!r}')
        params.setdefault(node, {})[param] = yaml.safe_load(value)
    return params


def run(args):
    """Run the scenarios (or the soak); print the JSON report; status 1 on an error."""
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    report = {}
    with NodeGroup(_parameters(args)) as nodes:
        rclpy.init()
        driver = FaultDriver(check=nodes.check_alive)
        try:
            driver.spin_until(lambda: driver.truths, 60, 'the simulator')
            if args.soak:
                log(f'soak: {args.soak:g} min; node logs in {nodes.log_dir}')
                report['soak'] = soak(driver, nodes, args.soak, log=log)
            else:
                for name in args.scenarios:
                    log(f'{name} ...')
                    extra = {'restarts': (args.restarts,), 'delay': (args.trials,)}.get(name, ())
                    report[name] = RUNNERS[name](driver, nodes, *extra)
                    log(f'  {json.dumps(report[name])}')
        except (RuntimeError, TimeoutError) as exc:
            report['error'] = f'{exc} (node logs in {nodes.log_dir})'
        finally:
            driver.destroy_node()
            rclpy.try_shutdown()
    print(json.dumps(report, indent=None if args.json else 2))
    return 1 if 'error' in report else 0

