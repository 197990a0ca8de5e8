"""``cnn_ibvs bench-align``: the fine stage (method cnn_aligned) against the CNN, pair by pair.

For each scenario (:data:`cnn_ibvs_ros.control.trials.SCENARIOS` but ``no_part``) and trial of
:func:`~cnn_ibvs_ros.control.trials.draw_scenario_trials`: render the goal image in the nominal
scene, change the scene as the scenario does, render a current image at the goal's pose
relative to the part plus a random offset (``--offset`` m, m, m, deg per axis), and estimate
the motion between the two with the CNN alone and with the fine stage.  Prints, per scenario,
how often the alignment counted and the median / p90 / max of the TRUE motion error of both
(millimetres, degrees), plus the time of a ``cnn_aligned`` estimate (CNN and alignment).  No
ROS; in-process.
"""
import argparse
import json
import math
import time

import numpy as np
from tqdm import tqdm

from cnn_ibvs_ros.control.trials import SCENARIOS, draw_scenario_trials
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning.checkpoint import load_estimator
from cnn_ibvs_ros.learning.part_alignment import PartAlignedEstimator, relative_motion
from cnn_ibvs_ros.simulation.sim import MH5Sim, add_camera_noise, pose_from_part_relative

UNITS = np.array([1e3, 1e3, 1e3, 180.0 / math.pi])   # m, m, m, rad -> mm, mm, mm, deg


def _stats(errors):
    a = np.abs(np.asarray(errors, float)) * UNITS
    if not len(a):
        return None
    return {k: np.round(f(a, axis=0), 3).tolist() for k, f in
            (('median', np.median), ('p90', lambda x, axis: np.percentile(x, 90, axis=axis)),
             ('max', np.max))}


def measure(scenarios, trials, seed, offset, model='', progress=True):
    """{scenario: figures} of the CNN alone and of the fine stage on rendered pairs."""
    sim = MH5Sim()
    cnn = load_estimator(model or None, 'cpu')
    aligned = PartAlignedEstimator(cnn)
    rng = np.random.default_rng(seed)
    results = {}
    plan = [(s, t) for s in scenarios for t in draw_scenario_trials(s, trials, seed, sim.block_xy_yaw)]
    rows = {s: {'cnn': [], 'aligned': [], 'counted': 0, 'pairs': 0, 'seconds': []} for s in scenarios}
    try:
        for scenario, trial in tqdm(plan, unit='pair', disable=not progress):
            sim.reset_scene()
            sim.reset()
            goal = np.array(trial.goal_rel)
            sim.place(pose_from_part_relative(goal, sim.part_pose(), sim.block_top_z))
            goal_image = sim.render().copy()
            goal_estimate = aligned.estimate_goal(goal_image)
            sim.set_part_pose(*trial.part_after)
            if trial.randomize_lights:
                sim.randomize_appearance(rng, 'eval')
            if trial.distractors[1]:
                sim.place_distractors(rng, int(rng.integers(*trial.distractors, endpoint=True)))
            start = goal + rng.uniform(-1, 1, 4) * offset
            try:
                sim.place(pose_from_part_relative(start, sim.part_pose(), sim.block_top_z))
            except ValueError:    # outside the workspace: skip the pair
                continue
            image = sim.render().copy()
            if trial.noise_std:
                image = add_camera_noise(image, rng, trial.noise_std)
            truth = relative_motion(sim.part_relative_camera_pose(), goal)
            row = rows[scenario]
            row['pairs'] += 1
            cnn_estimate = cnn.estimate(image)
            aligned._track = None          # each pair on its own: no tracking across pairs
            t0 = time.perf_counter()
            estimate = aligned.estimate(image)
            row['seconds'].append(time.perf_counter() - t0)
            if not (goal_estimate.valid and cnn_estimate.valid):
                continue
            row['counted'] += bool(aligned.last_stats['aligned'])
            for key, e in (('cnn', cnn_estimate), ('aligned', estimate)):
                error = relative_motion(e.pose, goal_estimate.pose) - truth
                error[3] = wrap_angle(error[3])
                row[key].append(error)
    finally:
        sim.close()
    for scenario, row in rows.items():
        seconds = np.array(row['seconds']) * 1e3
        results[scenario] = {
            'pairs': row['pairs'], 'counted': row['counted'],
            'cnn_error': _stats(row['cnn']), 'aligned_error': _stats(row['aligned']),
            'ms_p50': round(float(np.median(seconds)), 2) if len(seconds) else None,
            'ms_p90': round(float(np.percentile(seconds, 90)), 2) if len(seconds) else None}
    return results


def add_arguments(parser):
    """Options of ``cnn_ibvs bench-align``."""
    choices = [s for s in SCENARIOS if s != 'no_part']
    parser.add_argument('--scenario', action='append', choices=choices + ['all'],
                        help='scenario (repeatable, or all; default all)')
    parser.add_argument('--trials', type=int, default=20, help='pairs per scenario (default 20)')
    parser.add_argument('--seed', type=int, default=21, help='seed of the draws (default 21)')
    parser.add_argument('--offset', type=float, nargs=4, default=(10.0, 10.0, 25.0, 10.0),
                        metavar=('X_MM', 'Y_MM', 'Z_MM', 'RZ_DEG'),
                        help='largest |current - goal| per axis (default 10 10 25 mm, 10 deg)')
    parser.add_argument('--model', default='', help="checkpoint ('' = shipped model)")
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')


def run(args):
    """Print the fine stage's figures per scenario."""
    if args.trials < 1:
        raise SystemExit('bench-align: --trials must be at least 1')
    choices = [s for s in SCENARIOS if s != 'no_part']
    scenarios = choices if not args.scenario or 'all' in args.scenario else args.scenario
    offset = np.array(args.offset, float) / UNITS
    results = measure(scenarios, args.trials, args.seed, offset, args.model,
                      progress=not args.json)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print('median / p90 / max |TRUE motion error| x, y, z mm, Rz deg; counted = pairs the '
          'alignment refined')
    for scenario, r in results.items():
        print(f"{scenario}: {r['counted']}/{r['pairs']} counted; cnn_aligned estimate (CNN + "
              f"alignment) {r['ms_p50']} ms p50, {r['ms_p90']} ms p90")
        for key in ('cnn_error', 'aligned_error'):
            s = r[key]
            if s:
                print(f"  {key.split('_')[0]:8s} median {s['median']}  p90 {s['p90']}  max {s['max']}")
    return 0
