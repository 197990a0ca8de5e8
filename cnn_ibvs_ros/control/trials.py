"""Servo trials of the demo: scenarios, how goals and starts are drawn, how results are summarised.

No ROS here.  A trial teaches the goal image with the part at its nominal pose (the goal is a
camera pose relative to the part), changes the scene as its scenario says (part moved and
turned, new light, distractors, sensor noise, part taken away), then starts at the goal's pose
relative to the part *as it now lies*, offset uniformly within the bounds of the targets
(+-30 mm in x/y, +-60 mm in z, +-20 deg in Rz by default), kept inside the offsets from the
part the shipped model was trained on.  Errors are true part-relative errors from ground truth.
"""
import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from cnn_ibvs_ros.core.pose import pose_error, to_display_units

DEG = math.pi / 180.0
# A trial *reached* the taught view when it converged with a final TRUE part-relative error
# within these (the targets: 1 mm, 0.5 deg); no_part trials reach it by not moving.
REACHED_TOLERANCE = (0.001, 0.001, 0.001, 0.5 * DEG)


@dataclass
class TrialRanges:
    """Bounds of the demo's draws (m, rad); goals are relative to the block."""

    goal_xy: float = 0.010            # |goal x/y - block x/y|
    goal_standoff: tuple = (0.28, 0.34)
    goal_rz: float = 10 * DEG
    start_xy: float = 0.030           # |start - goal| per axis
    start_z: float = 0.060
    start_rz: float = 20 * DEG
    # the trained pose range (config/dataset.yaml): starts are kept inside it
    train_xy: float = 0.048
    train_standoff: tuple = (0.235, 0.415)
    train_rz: float = 34 * DEG   # base-frame models only; part-relative models: any Rz


SCENARIOS = ('nominal', 'part_moved', 'light_changed', 'distractors', 'noise', 'combined',
             'no_part')
SCENARIO_HELP = {
    'nominal': 'nothing changes between teaching and servoing',
    'part_moved': 'the part is moved up to 30 mm and turned to any yaw',
    'light_changed': 'lights, ambient, part and platform colours and surface are redrawn',
    'distractors': '3 to 5 distractor objects are put on the platform',
    'noise': 'Gaussian sensor noise (std 8 grey levels) on every frame',
    'combined': 'part moved and turned, new light, distractors and noise together',
    'no_part': 'the part is taken away: the arm must not move',
}


@dataclass
class ScenarioTrial:
    """One scenario trial: teach at ``goal_rel`` with the part at its nominal pose, change the
    scene, start at the goal's pose relative to the part ``part_after`` plus ``start_offset``.

    goal_rel: goal camera pose in the part frame (x, y, z above the part top, rz), m / rad.
    start_offset: start - goal in base axes (m, m, m, rad).
    part_after: (x, y, yaw) of the part while servoing.
    scene_seed: the simulator's ``scene_seed`` for the trial: its new light, distractors and
        sensor noise, the same for every method and every run of (seed, scenario, index).
    """

    scenario: str
    index: int
    goal_rel: list
    start_offset: list
    part_after: list
    randomize_lights: bool = False
    distractors: tuple = (0, 0)
    noise_std: float = 0.0
    remove_part: bool = False
    scene_seed: int = -1


def draw_scenario_trials(scenario, count, seed, part_xy_yaw, ranges=None, part_move=0.030):
    """``count`` trials of ``scenario``; trial i depends only on (seed, scenario, i)."""
    if scenario not in SCENARIOS:
        raise ValueError(f'unknown scenario {scenario!r}; one of {", ".join(SCENARIOS)}')
    r = ranges or TrialRanges()
    moved = scenario in ('part_moved', 'combined')
    trials = []
    for i in range(count):
        rng = np.random.default_rng([seed, SCENARIOS.index(scenario), i])
        goal_rel = [rng.uniform(-r.goal_xy, r.goal_xy), rng.uniform(-r.goal_xy, r.goal_xy),
                    rng.uniform(*r.goal_standoff), rng.uniform(-r.goal_rz, r.goal_rz)]
        offset = (rng.uniform(-1, 1, 4) * [r.start_xy, r.start_xy, r.start_z, r.start_rz]).tolist()
        part = list(part_xy_yaw)
        if moved:
            angle, radius = rng.uniform(-math.pi, math.pi), part_move * math.sqrt(rng.uniform())
            part = [part[0] + radius * math.cos(angle), part[1] + radius * math.sin(angle),
                    rng.uniform(-math.pi, math.pi)]
        trials.append(ScenarioTrial(
            scenario, i, goal_rel, offset, part,
            randomize_lights=scenario in ('light_changed', 'combined'),
            distractors=(3, 5) if scenario in ('distractors', 'combined') else (0, 0),
            noise_std=8.0 if scenario in ('noise', 'combined') else 0.0,
            remove_part=scenario == 'no_part',
            scene_seed=int(rng.integers(2 ** 31))))   # drawn last: the draws above stay as they were
    return trials


def clip_start(start, part_xy_yaw, part_top_z, ranges=None):
    """Keep a start pose (base_link) inside the trained offsets from the part (x, y, standoff)."""
    r = ranges or TrialRanges()
    start = np.array(start, dtype=float)
    start[:2] = np.clip(start[:2], np.array(part_xy_yaw[:2]) - r.train_xy,
                        np.array(part_xy_yaw[:2]) + r.train_xy)
    start[2] = np.clip(start[2], part_top_z + r.train_standoff[0], part_top_z + r.train_standoff[1])
    return start


@dataclass
class TrialResult:
    """What one trial measured; errors are (x, y, z, rz) in m / rad."""

    index: int
    converged: bool
    steps: int                   # control updates until |e| was within tolerance for good
                                 # (the controller confirms over converge_cycles more)
    seconds: float               # simulated seconds from enabling to convergence (or the end)
    final_estimated_error: list  # last servo/error, e = r_c - r* as the network sees it
    final_true_error: list       # ground truth, part frame: camera pose minus the taught pose
    goal: list                   # taught camera pose in the part frame (ground truth)
    start: list                  # start camera pose in the part frame (ground truth)
    reason: str = ''
    steps_series: dict = field(default=None, repr=False)
    scenario: str = 'nominal'
    method: str = 'cnn'
    travel_mm: float = 0.0       # largest camera displacement from the start during the trial
    moved: bool = True           # whether any motion command was sent

    @property
    def reached(self):
        """Converged and within REACHED_TOLERANCE of the taught view (TRUE, part-relative)."""
        return reached(self.converged, self.final_true_error)

    @property
    def initial_true_error(self):
        return pose_error(self.start, self.goal).tolist()


def reached(converged, final_true_error):
    """Whether a trial that ``converged`` (or not) with ``final_true_error`` (x, y, z, rz; m,
    rad) reached the taught view: converged within REACHED_TOLERANCE."""
    return bool(converged and np.all(np.abs(final_true_error) <= REACHED_TOLERANCE))


def true_error(current, goal):
    """Ground-truth error (x, y, z, rz) with Rz wrapped."""
    return pose_error(current, goal).tolist()


def summarize(results):
    """Convergence rate, medians and the largest travel over the trials (mm, deg)."""
    if not results:
        return {'trials': 0}
    conv = [r for r in results if r.converged]
    final = np.abs(to_display_units([r.final_true_error for r in results]))
    summary = {
        'trials': len(results),
        'converged': len(conv),
        'convergence_rate': len(conv) / len(results),
        'reached': sum(r.reached for r in results),
        'reached_rate': sum(r.reached for r in results) / len(results),
        'median_final_true_error': dict(zip(('x_mm', 'y_mm', 'z_mm', 'rz_deg'),
                                            np.median(final, axis=0).round(4).tolist())),
        'max_final_true_error': dict(zip(('x_mm', 'y_mm', 'z_mm', 'rz_deg'),
                                         final.max(axis=0).round(4).tolist())),
        'max_travel_mm': round(float(max(r.travel_mm for r in results)), 3),
    }
    if conv:
        summary['median_steps'] = float(np.median([r.steps for r in conv]))
        summary['median_seconds'] = float(np.median([r.seconds for r in conv]))
    return summary


def summarize_groups(results):
    """:func:`summarize` per (scenario, method), in the order they first appear."""
    groups = {}
    for r in results:
        groups.setdefault((r.scenario, r.method), []).append(r)
    return [dict(scenario=k[0], method=k[1], **summarize(v)) for k, v in groups.items()]


def _fmt4(err):
    e = to_display_units(err)
    return f'{e[0]:+7.2f} {e[1]:+7.2f} {e[2]:+7.2f} {e[3]:+6.2f}'


def format_suite(results):
    """One line per (scenario, method): convergence, median steps, median |TRUE error|, travel."""
    head = (f"{'scenario':<14}{'method':<7}{'converged':>10}{'reached':>9}{'steps':>7}  "
            f"{'median |TRUE error| x, y, z mm / Rz deg':>40}{'max travel mm':>15}")
    lines = [head, '-' * len(head)]
    for g in summarize_groups(results):
        med = g['median_final_true_error']
        err = f"{med['x_mm']:6.2f} {med['y_mm']:6.2f} {med['z_mm']:6.2f} / {med['rz_deg']:5.2f}"
        lines.append(f"{g['scenario']:<14}{g['method']:<7}{g['converged']:>5}/{g['trials']:<4}"
                     f"{g['reached']:>4}/{g['trials']:<4}"
                     f"{g.get('median_steps', float('nan')):>7.1f}  {err:>40}"
                     f"{g['max_travel_mm']:>15.1f}")
    lines.append('reached: converged with a final TRUE error relative to the part within 1 mm and '
                 '0.5 deg (no_part: the arm held still)')
    return '\n'.join(lines)


def format_table(results):
    """Per-trial table (one line each) and the per-scenario summary, for the terminal."""
    head = (f"{'scenario':<14}{'method':<7}{'trial':>5} {'conv':>4} {'steps':>5} {'sec':>5}  "
            f"{'start offset x,y,z mm / Rz deg':>31}  {'final est. error':>31}  "
            f"{'final TRUE error':>31}")
    lines = [head, '-' * len(head)]
    for r in results:
        lines.append(f'{r.scenario:<14}{r.method:<7}{r.index:5d} '
                     f'{"yes" if r.converged else "NO":>4} {r.steps:5d} {r.seconds:5.2f}  '
                     f'{_fmt4(r.initial_true_error):>31}  {_fmt4(r.final_estimated_error):>31}  '
                     f'{_fmt4(r.final_true_error):>31}' + (f'  ({r.reason})' if r.reason else ''))
    lines += ['', format_suite(results)]
    return '\n'.join(lines)


def results_json(results, seed=None):
    """JSON text of the summaries (overall and per scenario / method), every trial and the
    trials' ``seed`` (that of :func:`draw_scenario_trials`; None: not said)."""
    trials = []
    for r in results:
        d = asdict(r)
        d.pop('steps_series')
        trials.append(d)
    return json.dumps({'summary': summarize(results), 'groups': summarize_groups(results),
                       'seed': seed, 'trials': trials}, indent=2)
