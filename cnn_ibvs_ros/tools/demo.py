"""``cnn_ibvs demo``: the closed loop of the paper's Fig. 3 over DDS, scenario after scenario.

Starts ``mh5_sim``, ``pose_estimator`` and ``servo_controller`` as separate processes
(:mod:`cnn_ibvs_ros.tools.processes`), then drives them from this process exactly as a task
stack would, for every scenario (:data:`cnn_ibvs_ros.control.trials.SCENARIOS`), estimator method
(``cnn``, ``orb``) and trial: reset the scene, teleport the arm to the goal pose relative to the
part, take the goal image with ``/pose_estimator/capture_goal``, change the scene (move the
part, new light, distractors, noise, part taken away), teleport to the start pose relative to
the part as it now lies, enable the controller with ``/servo_controller/enable``, wait for
``servo/converged``, and compare the final camera pose *relative to the part* with the taught
one from the simulator's ground truth.  Prints a table per trial and per scenario, writes
error-curve plots, optionally records a bag; exit status 1 if any trial failed.
"""
import argparse
import math
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from cnn_ibvs_ros.tools.bag_plot import ServoSeries, plot_servo_run
from cnn_ibvs_ros.tools.loop_client import LoopClient
from cnn_ibvs_ros.nodes.msg_conversions import (pose4_to_pose_stamped, pose_stamped_to_pose4,
                                          stamp_to_seconds, twist_stamped_to_twist4)
from cnn_ibvs_ros.core.pose import pose_error, to_display_units
from cnn_ibvs_ros.tools.processes import NodeGroup
from cnn_ibvs_ros.simulation.sim import SimConfig, part_relative_pose, pose_from_part_relative
from cnn_ibvs_ros.control.trials import (SCENARIO_HELP, SCENARIOS, TrialRanges, TrialResult, clip_start,
                                 draw_scenario_trials, format_table, results_json)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TELEPORT_TOLERANCE = 2e-4   # m / rad: the arm has arrived at a teleport target
METHODS = ('cnn', 'cnn_aligned', 'orb')
# The controller's reference frame and trust range for each estimator method (the estimator's
# `method` and the controller's `reference_frame` must agree; see docs/nodes.md).
METHOD_CONTROLLER_PARAMS = {
    'cnn': {'reference_frame': 'part', 'trusted_min': [-0.06, -0.06, 0.20, -math.pi],
            'trusted_max': [0.06, 0.06, 0.45, math.pi]},
    'orb': {'reference_frame': 'goal_camera', 'trusted_min': [-0.06, -0.06, -0.10, -math.pi],
            'trusted_max': [0.06, 0.06, 0.10, math.pi]},
}
METHOD_CONTROLLER_PARAMS['cnn_aligned'] = METHOD_CONTROLLER_PARAMS['cnn']   # also part-relative
NO_PART_WAIT_S = 2.0        # wall seconds the arm is watched in the no_part scenario
NO_PART_TRAVEL_MM = 2.0     # the no_part scenario passes when the camera moved less


class DemoDriver(LoopClient):
    """Drives the three nodes through trials; keeps the latest of every topic it needs."""

    def __init__(self, check=None, **kwargs):
        super().__init__('cnn_ibvs_demo', check, **kwargs)
        self.truth = None                 # (stamp_s, pose4) of the last ground truth
        self.part = None                  # (x, y, top z, yaw) of the part, None while removed
        self.truth_count = 0
        self.goal_estimates = 0
        self.converged_msgs = []          # (wall time, bool)
        self.errors, self.commands, self.truths = [], [], []
        self.create_subscription(PoseStamped, 'ground_truth/camera_pose', self._on_truth, 10)
        self.create_subscription(PoseStamped, 'ground_truth/part_pose', self._on_part, 10)
        self.create_subscription(TwistStamped, 'servo/error', self._on_error, 10)
        self.create_subscription(TwistStamped, 'cmd_twist', self._on_cmd, 10)
        self.create_subscription(Bool, 'servo/converged', self._on_converged, LATCHED)
        self.create_subscription(PoseStamped, 'pose_estimate/goal', self._on_goal, LATCHED)
        self.teleport_pub = self.create_publisher(PoseStamped, 'mh5_sim/teleport', 10)
        self.place_part_pub = self.create_publisher(PoseStamped, 'mh5_sim/place_part', 10)
        self.sim_services = {name: self.create_client(Trigger, f'mh5_sim/{name}')
                             for name in ('reset', 'remove_part', 'randomize_scene')}
        self.param_clients = {
            node: self.create_client(SetParametersAtomically, f'{node}/set_parameters_atomically')
            for node in ('mh5_sim', 'pose_estimator', 'servo_controller')}
        self.controller_params = self.create_client(GetParameters, 'servo_controller/get_parameters')
        self.tolerances = None

    # -- topic callbacks -----------------------------------------------------------------
    def _on_truth(self, msg):
        self.truth = (stamp_to_seconds(msg.header.stamp), pose_stamped_to_pose4(msg))
        self.truth_count += 1
        self.truths.append(self.truth)

    def _on_part(self, msg):
        self.part = pose_stamped_to_pose4(msg)

    def _on_error(self, msg):
        self.errors.append((stamp_to_seconds(msg.header.stamp), twist_stamped_to_twist4(msg)))

    def _on_cmd(self, msg):
        self.commands.append((stamp_to_seconds(msg.header.stamp), twist_stamped_to_twist4(msg)))

    def _on_converged(self, msg):
        self.converged_msgs.append((time.monotonic(), msg.data))

    def _on_goal(self, msg):
        self.goal_estimates += 1

    # -- helpers -------------------------------------------------------------------------
    def wait_frames(self, count, timeout=5.0):
        """Wait until ``count`` more ground-truth messages (camera frames) arrived."""
        target = self.truth_count + count
        self.spin_until(lambda: self.truth_count >= target, timeout, f'{count} camera frames')

    def teleport(self, pose, timeout=5.0):
        """Jump the arm to ``pose`` and wait until fresh frames show it there."""
        self.teleport_pub.publish(pose4_to_pose_stamped(pose))
        self.spin_until(lambda: self.truth is not None and
                        np.abs(pose_error(self.truth[1], pose)).max() < TELEPORT_TOLERANCE,
                        timeout, f'the arm at {np.round(pose, 4).tolist()}')
        self.wait_frames(2)

    def sim_service(self, name):
        """Call one of the simulator's Trigger services; RuntimeError if it fails."""
        reply = self.call(self.sim_services[name], Trigger.Request())
        if not reply.success:
            raise RuntimeError(f'mh5_sim/{name} failed: {reply.message}')
        self.wait_frames(2)
        return reply.message

    def set_params(self, node, **values):
        """Set parameters of ``node`` together (validated as one); RuntimeError if refused."""
        request = SetParametersAtomically.Request(parameters=[
            Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
        result = self.call(self.param_clients[node], request).result
        if not result.successful:
            raise RuntimeError(f'{node} refused {values}: {result.reason}')

    def place_part(self, x, y, yaw):
        """Move the part and wait until the ground truth shows it there."""
        self.place_part_pub.publish(pose4_to_pose_stamped([x, y, 0.0, yaw]))
        self.spin_until(lambda: self.part is not None and abs(self.part[0] - x) < 1e-6
                        and abs(self.part[1] - y) < 1e-6, 5.0, 'the part moved')
        self.wait_frames(2)

    def capture_goal(self, timeout=20.0):
        """Take the latest frame as the goal and wait for its estimate."""
        before = self.goal_estimates
        self.request_goal_capture(timeout)
        self.spin_until(lambda: self.goal_estimates > before, timeout, 'pose_estimate/goal')

    def read_tolerances(self):
        """The controller's convergence tolerances (its ``tolerances`` parameter)."""
        reply = self.call(self.controller_params, GetParameters.Request(names=['tolerances']))
        self.tolerances = np.array(reply.values[0].double_array_value)

    def steps_to_tolerance(self):
        """Control updates until |e| entered the tolerances for good (the paper's 'steps')."""
        outside = [i for i, (_, e) in enumerate(self.errors) if np.any(np.abs(e) >= self.tolerances)]
        return outside[-1] + 1 if outside else 0

    def relative_truth(self, part):
        """The camera's true pose in the frame of ``part`` (x, y, top z, yaw)."""
        return part_relative_pose(self.truth[1], (part[0], part[1], part[3]), part[2])

    # -- a trial -------------------------------------------------------------------------
    def run_trial(self, trial, method, timeout, ranges=None):
        """One :class:`~cnn_ibvs_ros.control.trials.ScenarioTrial` with estimator ``method``."""
        if self.tolerances is None:
            self.read_tolerances()
        self.set_enabled(False)
        self.set_params('mh5_sim', camera_noise_std=0.0, scene_seed=trial.scene_seed)
        self.sim_service('reset')   # home, nominal scene and part
        self.spin_until(lambda: self.part is not None, 5.0, 'ground_truth/part_pose')
        part0 = self.part.copy()
        top_z = part0[2]
        self.teleport(pose_from_part_relative(trial.goal_rel, (part0[0], part0[1], part0[3]), top_z))
        goal_rel = self.relative_truth(part0)
        self.capture_goal()
        # the change between teaching and servoing
        if not np.allclose(trial.part_after, [part0[0], part0[1], part0[3]], atol=1e-9):
            self.place_part(*trial.part_after)
        if trial.randomize_lights or trial.distractors != (0, 0):
            self.set_params('mh5_sim', randomize_lights=trial.randomize_lights,
                            distractors=list(trial.distractors))
            self.sim_service('randomize_scene')
        if trial.noise_std:
            self.set_params('mh5_sim', camera_noise_std=trial.noise_std)
        part = self.part.copy()
        if trial.remove_part:
            self.sim_service('remove_part')
        after = (part[0], part[1], part[3])
        start = clip_start(pose_from_part_relative(goal_rel, after, top_z)
                           + np.array(trial.start_offset), after, top_z, ranges)
        self.teleport(start)
        start_rel = self.relative_truth(part)
        self.errors.clear()
        self.commands.clear()
        self.truths[:] = [self.truth]      # the start pose, at t = 0 of the plots
        start_position = self.truth[1][:3].copy()
        enabled_at = time.monotonic()
        t_enable = self.truth[0]
        self.set_enabled(True)

        def converged():
            return any(t >= enabled_at and ok for t, ok in self.converged_msgs) and self.errors
        reason = ''
        if trial.remove_part:
            self.spin_for(NO_PART_WAIT_S)
        else:
            try:
                self.spin_until(converged, timeout, 'servo/converged')
            except TimeoutError as exc:
                reason = str(exc)
        travel = 1e3 * max(np.linalg.norm(p[:3] - start_position) for _, p in self.truths)
        moved = any(np.any(c != 0.0) for _, c in self.commands)
        if trial.remove_part and travel >= NO_PART_TRAVEL_MM:
            reason = f'the arm moved {travel:.1f} mm without a part in view'
        steps = self.steps_to_tolerance() if not reason else len(self.errors)
        t_end = self.truth[0]
        final_est = self.errors[-1][1] if self.errors else np.full(4, np.nan)
        final_true = (np.zeros(4) if trial.remove_part
                      else pose_error(self.relative_truth(part), goal_rel))
        series = self._series(goal_rel, part, t_enable, f'{trial.scenario} / {method}, '
                              f'trial {trial.index}')
        series['converged_t'] = None if reason or trial.remove_part else t_end - t_enable
        self.set_enabled(False)
        self.converged_msgs.clear()
        return TrialResult(trial.index, not reason, steps, t_end - t_enable, final_est.tolist(),
                           final_true.tolist(), list(goal_rel), list(start_rel), reason, series,
                           trial.scenario, method, round(travel, 3), moved)

    def _series(self, goal_rel, part, t0, title):
        def split(rows):
            if not rows:
                return np.zeros(0), np.zeros((0, 4))
            t, v = zip(*rows)
            return np.array(t) - t0, np.array(v)
        error_t, error = split(self.errors)
        cmd_t, cmd = split(self.commands)
        gt_t, gt = split(self.truths)
        gt_error = (pose_error(part_relative_pose(gt, (part[0], part[1], part[3]), part[2]),
                               goal_rel) if len(gt) else gt)
        return {'error_t': error_t, 'error': error, 'cmd_t': cmd_t, 'cmd': cmd,
                'gt_t': gt_t, 'gt_error': gt_error, 'title': title}


def _override(text):
    """'node.param=value' -> (node, param, value), value parsed as YAML."""
    key, sep, value = text.partition('=')
    node, dot, param = key.partition('.')
    if not (sep and dot and node and param):
        raise argparse.ArgumentTypeError(f'expected NODE.PARAM=VALUE, got {text!r}')
    return node, param, yaml.safe_load(value)


def _scenarios(text):
    names = list(SCENARIOS) if text == 'all' else [text]
    for name in names:
        if name not in SCENARIOS:
            raise argparse.ArgumentTypeError(
                f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)} or all")
    return names


def _methods(text):
    names = [m.strip() for m in text.split(',') if m.strip()]
    bad = [m for m in names if m not in METHODS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"methods are a comma list of {', '.join(METHODS)}")
    return names


def add_arguments(parser):
    """Options of ``cnn_ibvs demo``."""
    parser.add_argument('--scenario', action='append', type=_scenarios, default=None,
                        metavar='NAME', help='scenario to run (repeatable, or all; default '
                        'nominal): ' + '; '.join(f'{k}: {v}' for k, v in SCENARIO_HELP.items()))
    parser.add_argument('--methods', type=_methods, default=['cnn'],
                        help="estimators to run each trial with, comma separated: cnn (the "
                             "network), cnn_aligned (the network refined by edge registration, "
                             "part-relative models), orb (the classical baseline) (default: cnn)")
    parser.add_argument('--trials', type=int, default=5,
                        help='random starts per scenario and method (default 5)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the goals and starts (default 0)')
    parser.add_argument('--model', default='', help="checkpoint for the estimator ('' = shipped model)")
    parser.add_argument('--crop-model', default='',
                        help="checkpoint of the estimator's crop stage ('' = the shipped one, "
                             "'none' = no crop stage)")
    parser.add_argument('--timeout', type=float, default=20.0,
                        help='seconds (wall) a trial may take to converge (default 20)')
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for plots, the JSON report and the bag (default runs/demo-<time>)')
    parser.add_argument('--bag', action='store_true', help='record the run as a rosbag2 (MCAP) bag in --out')
    parser.add_argument('--no-plots', action='store_true', help='do not write per-trial plots')
    parser.add_argument('--json', action='store_true',
                        help='print the results as JSON instead of the table (the plots are '
                             'written all the same; their paths go to stderr)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        type=_override, help='override a node parameter, e.g. '
                        "--set 'servo_controller.gains=[10.0, 10.0, 10.0, 10.0]' (repeatable)")
    defaults = TrialRanges()
    parser.add_argument('--offset-xy', type=float, default=defaults.start_xy,
                        help=f'max |start - goal| in x and y, m (default {defaults.start_xy})')
    parser.add_argument('--offset-z', type=float, default=defaults.start_z,
                        help=f'max |start - goal| in z, m (default {defaults.start_z})')
    parser.add_argument('--offset-rz-deg', type=float, default=math.degrees(defaults.start_rz),
                        help=f'max |start - goal| in Rz, deg, up to 180 = any '
                             f'(default {math.degrees(defaults.start_rz):g})')


def run(args):
    """Run the demo; exit status 0 when every trial converged."""
    if args.trials < 1:
        print('cnn_ibvs demo: --trials must be >= 1', file=sys.stderr)
        return 2
    try:
        return _run(args)
    except (RuntimeError, TimeoutError, OSError) as exc:
        print(f'cnn_ibvs demo: error: {exc}', file=sys.stderr)
        return 1


def _run(args):
    out = args.out or Path('runs') / datetime.now().strftime('demo-%Y%m%d-%H%M%S')
    out.mkdir(parents=True, exist_ok=True)
    scenarios = list(dict.fromkeys(n for names in (args.scenario or [['nominal']]) for n in names))
    ranges = TrialRanges(start_xy=args.offset_xy, start_z=args.offset_z,
                         start_rz=math.radians(args.offset_rz_deg))
    part = SimConfig().block_xy_yaw
    plan = [(trial, method) for scenario in scenarios
            for trial in draw_scenario_trials(scenario, args.trials, args.seed, part, ranges)
            for method in args.methods]
    params = {'pose_estimator': {'use_sim_time': True, 'model_path': args.model,
                                 'crop_model_path': args.crop_model,
                                 'method': args.methods[0]},     # (each trial sets its own)
              'servo_controller': {'use_sim_time': True}}
    for node, param, value in args.set:
        params.setdefault(node, {})[param] = value
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, flush=True))
    log(f'cnn_ibvs demo: scenarios {", ".join(scenarios)} x methods {", ".join(args.methods)} x '
        f'{args.trials} trial(s), seed {args.seed}; node logs and plots in {out}/')
    results = []
    with NodeGroup(params, log_dir=out / 'logs') as nodes:
        rclpy.init()
        driver = DemoDriver(check=nodes.check_alive)
        recorder = None
        try:
            if args.bag:
                from cnn_ibvs_ros.tools.bag_record import BagRecorder
                recorder = BagRecorder(driver, out / 'bag')
                recorder.start()
            driver.spin_until(lambda: driver.truth is not None, 60, 'the simulator')
            # The estimator serves parameter calls only once its constructor has loaded the
            # model, right after which it publishes the latched "no goal": wait for that.
            driver.spin_until(lambda: driver.goal_estimates > 0, 120,
                              'the pose estimator to load its model (pose_estimate/goal)')
            method_now = None
            for n, (trial, method) in enumerate(plan, 1):
                if method != method_now:
                    driver.set_params('pose_estimator', method=method)
                    if method == 'orb' or not args.model:   # another model: --set overrides
                        driver.set_params('servo_controller', **METHOD_CONTROLLER_PARAMS[method])
                    method_now = method
                result = driver.run_trial(trial, method, args.timeout, ranges)
                results.append(result)
                what = ('held still' if trial.remove_part and result.converged
                        else 'converged' if result.converged else 'FAILED')
                log(f'  [{n}/{len(plan)}] {trial.scenario} / {method} trial {trial.index}: '
                    f'{what} in {result.steps} steps, {result.seconds:.2f} s; travel '
                    f'{result.travel_mm:.1f} mm; final TRUE error '
                    + ', '.join(f'{v:+.2f}' for v in to_display_units(result.final_true_error))
                    + ' (mm, mm, mm, deg)' + (f' ({result.reason})' if result.reason else ''))
                if not args.no_plots and len(result.steps_series['error']):
                    plot_servo_run(ServoSeries(**result.steps_series),
                                   out / f'{trial.scenario}_{method}_{trial.index:03d}.png')
        except (KeyboardInterrupt, ExternalShutdownException):
            log(f'interrupted after {len(results)} trial(s); reporting those')
        finally:
            if recorder:
                recorder.stop()
            driver.destroy_node()
            rclpy.try_shutdown()
    if not results:
        return 1
    report = results_json(results, args.seed)
    (out / 'results.json').write_text(report)
    print(report if args.json else format_table(results))
    where = sys.stderr if args.json else sys.stdout     # (--json: stdout holds the JSON alone)
    print(f'plots and results.json in {out}/' + (f', bag in {out / "bag"}/' if args.bag else ''),
          file=where)
    if not args.no_plots:
        from cnn_ibvs_ros.tools.suite_plot import plot_scenarios
        print('scenario plots ' + ', '.join(str(p) for p in plot_scenarios(results, out)),
              file=where)
    return 0 if results and all(r.converged for r in results) else 1
