"""Servo trials of the demo: how goals and starts are drawn, and how results are summarised.

No ROS here.  A trial is a goal pose (where the goal image is taken) and a start pose offset
from it; offsets are drawn uniformly within the bounds of the issue's targets (+-30 mm in x/y,
+-60 mm in z, +-20 deg in Rz), then kept inside the poses the shipped model was trained on.
"""
import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from cnn_ibvs_ros.pose import pose_error, to_display_units

DEG = math.pi / 180.0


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
    train_rz: float = 34 * DEG


@dataclass
class Trial:
    """One trial: goal and start poses (x, y, z, rz) in base_link."""

    index: int
    goal: list
    start: list


def draw_trials(count, seed, block_xy, block_top_z, ranges=None):
    """``count`` trials drawn from ``seed`` (trial i depends only on (seed, i))."""
    r = ranges or TrialRanges()
    trials = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        goal = np.array([
            block_xy[0] + rng.uniform(-r.goal_xy, r.goal_xy),
            block_xy[1] + rng.uniform(-r.goal_xy, r.goal_xy),
            block_top_z + rng.uniform(*r.goal_standoff),
            rng.uniform(-r.goal_rz, r.goal_rz)])
        offset = rng.uniform(-1, 1, 4) * [r.start_xy, r.start_xy, r.start_z, r.start_rz]
        lo = [block_xy[0] - r.train_xy, block_xy[1] - r.train_xy,
              block_top_z + r.train_standoff[0], -r.train_rz]
        hi = [block_xy[0] + r.train_xy, block_xy[1] + r.train_xy,
              block_top_z + r.train_standoff[1], r.train_rz]
        start = np.clip(goal + offset, lo, hi)
        trials.append(Trial(i, goal.tolist(), start.tolist()))
    return trials


@dataclass
class TrialResult:
    """What one trial measured; errors are (x, y, z, rz) in m / rad."""

    index: int
    converged: bool
    steps: int                   # control updates until |e| was within tolerance for good
                                 # (the controller confirms over converge_cycles more)
    seconds: float               # simulated seconds from enabling to convergence (or the end)
    final_estimated_error: list  # last servo/error, e = r_c - r* as the network sees it
    final_true_error: list       # ground truth: camera pose minus goal pose
    goal: list
    start: list
    reason: str = ''
    steps_series: dict = field(default=None, repr=False)

    @property
    def initial_true_error(self):
        return pose_error(self.start, self.goal).tolist()


def true_error(current, goal):
    """Ground-truth error (x, y, z, rz) with Rz wrapped."""
    return pose_error(current, goal).tolist()


def summarize(results):
    """Convergence rate and medians over the trials, in display units (mm, deg)."""
    if not results:
        return {'trials': 0}
    conv = [r for r in results if r.converged]
    final = np.abs(to_display_units([r.final_true_error for r in results]))
    summary = {
        'trials': len(results),
        'converged': len(conv),
        'convergence_rate': len(conv) / len(results),
        'median_final_true_error': dict(zip(('x_mm', 'y_mm', 'z_mm', 'rz_deg'),
                                            np.median(final, axis=0).round(4).tolist())),
        'max_final_true_error': dict(zip(('x_mm', 'y_mm', 'z_mm', 'rz_deg'),
                                         final.max(axis=0).round(4).tolist())),
    }
    if conv:
        summary['median_steps'] = float(np.median([r.steps for r in conv]))
        summary['median_seconds'] = float(np.median([r.seconds for r in conv]))
    return summary


def _fmt4(err):
    e = to_display_units(err)
    return f'{e[0]:+7.2f} {e[1]:+7.2f} {e[2]:+7.2f} {e[3]:+6.2f}'


def format_table(results):
    """Per-trial table (one line each) and the summary, for the terminal."""
    head = (f"{'trial':>5} {'conv':>4} {'steps':>5} {'sec':>5}  "
            f"{'start offset x,y,z mm / Rz deg':>31}  {'final est. error':>31}  {'final TRUE error':>31}")
    lines = [head, '-' * len(head)]
    for r in results:
        lines.append(f'{r.index:5d} {"yes" if r.converged else "NO":>4} {r.steps:5d} {r.seconds:5.2f}  '
                     f'{_fmt4(r.initial_true_error):>31}  {_fmt4(r.final_estimated_error):>31}  '
                     f'{_fmt4(r.final_true_error):>31}' + (f'  ({r.reason})' if r.reason else ''))
    s = summarize(results)
    lines.append('-' * len(head))
    med = s['median_final_true_error']
    lines.append(f"converged {s['converged']}/{s['trials']} ({100 * s['convergence_rate']:.0f} %), "
                 f"median steps {s.get('median_steps', float('nan')):.0f}, "
                 f"median seconds {s.get('median_seconds', float('nan')):.2f}")
    lines.append(f"median |final TRUE error|: x {med['x_mm']:.2f} mm, y {med['y_mm']:.2f} mm, "
                 f"z {med['z_mm']:.2f} mm, Rz {med['rz_deg']:.2f} deg")
    return '\n'.join(lines)


def results_json(results):
    """JSON text of the summary and every trial (series left out)."""
    trials = []
    for r in results:
        d = asdict(r)
        d.pop('steps_series')
        trials.append(d)
    return json.dumps({'summary': summarize(results), 'trials': trials}, indent=2)
