"""``cnn_ibvs scene-contrast``: how much the part stood out in each trial of a demo run, and
whether the trial reached the taught view.

For every trial of one or more ``cnn_ibvs demo --json`` results (``results.json``), the trial's
scene is rebuilt in process as the demo's simulator built it (the part moved, the scene change
drawn from its ``scene_seed``) and rendered without sensor noise at the taught view relative to
the part; :func:`~cnn_ibvs_ros.learning.part_alignment.outline_contrast` there says how far the
part's outline stands out (grey levels).  Prints the trials and misses per contrast band, the
misses one by one, and plots both distributions (``--plot``).  No ROS.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cnn_ibvs_ros.control.trials import draw_scenario_trials, reached
from cnn_ibvs_ros.learning.part_alignment import LOW_CONTRAST, outline_contrast
from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig, pose_from_part_relative

BANDS = (0.0, 5.0, LOW_CONTRAST, 15.0, 20.0, 30.0, 50.0, float('inf'))   # grey levels


def goal_view_contrast(sim, trial):
    """``outline_contrast`` of ``trial``'s scene after its change, seen from the taught view
    relative to the moved part (no sensor noise).  Leaves ``sim`` in that scene."""
    sim.reset_scene()
    sim.reset()
    x, y, yaw = sim.part_pose()
    top = sim.block_top_z
    sim.place(pose_from_part_relative(trial.goal_rel, (x, y, yaw), top))
    goal_rel = sim.part_relative_camera_pose()
    sim.set_part_pose(*trial.part_after)
    sim.change_scene(np.random.default_rng([trial.scene_seed, 1]), trial.randomize_lights,
                     trial.distractors)
    sim.place(pose_from_part_relative(goal_rel, tuple(trial.part_after), top))
    return outline_contrast(sim.render(), sim.part_relative_camera_pose(), sim.intrinsics())


def measure(runs, progress=True):
    """Rows (seed, scenario, method, index, reached, contrast) of every trial with the part in
    ``runs``: (seed, results.json dict) pairs.  A scene several methods ran in is rendered once."""
    plan = [(seed, t) for seed, results in runs for t in results['trials']
            if t['scenario'] != 'no_part']
    part = SimConfig().block_xy_yaw
    contrasts = {}      # (seed, scenario, index) -> contrast
    sim = MH5Sim()
    try:
        for seed, t in tqdm(plan, unit='trial', disable=not progress):
            key = (seed, t['scenario'], t['index'])
            if key not in contrasts:     # (trial i depends on (seed, scenario, i) alone)
                trial = draw_scenario_trials(t['scenario'], t['index'] + 1, seed, part)[-1]
                contrasts[key] = round(goal_view_contrast(sim, trial), 2)
    finally:
        sim.close()
    return [dict(seed=seed, scenario=t['scenario'], method=t['method'], index=t['index'],
                 reached=reached(t['converged'], t['final_true_error']),
                 contrast=contrasts[(seed, t['scenario'], t['index'])]) for seed, t in plan]


def bands(rows):
    """[(low, high, trials, missed)] per contrast band of :data:`BANDS`."""
    out = []
    for low, high in zip(BANDS[:-1], BANDS[1:]):
        inside = [r for r in rows if low <= r['contrast'] < high]
        out.append((low, high, len(inside), sum(not r['reached'] for r in inside)))
    return out


def format_report(rows):
    """The table per band and the misses, as text."""
    lines = [f"{'contrast (grey levels)':<24}{'trials':>7}{'missed':>8}{'rate':>7}"]
    for low, high, n, missed in bands(rows):
        label = f'{low:g}-{high:g}' if np.isfinite(high) else f'>= {low:g}'
        lines.append(f'{label:<24}{n:>7}{missed:>8}{(missed / n if n else 0.0):>7.0%}')
    low = [r for r in rows if r['contrast'] < LOW_CONTRAST]
    high = [r for r in rows if r['contrast'] >= LOW_CONTRAST]
    for name, group in ((f'< {LOW_CONTRAST:g}', low), (f'>= {LOW_CONTRAST:g}', high)):
        lines.append(f'contrast {name}: {sum(r["reached"] for r in group)} of {len(group)} reached')
    lines.append('missed:')
    lines += [f"  seed {r['seed']} {r['scenario']} {r['index']} ({r['method']}): contrast "
              f"{r['contrast']:.1f}" for r in sorted(rows, key=lambda r: r['contrast'])
              if not r['reached']]
    return '\n'.join(lines)


def plot(rows, path):
    """Histogram of the contrast of the reached and the missed trials to ``path`` (PNG)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    values = np.array([max(r['contrast'], 1.0) for r in rows])
    edges = np.geomspace(1.0, max(300.0, values.max() * 1.1), 30)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for ok, colour, label in ((True, '0.6', 'reached'), (False, 'tab:red', 'missed')):
        chosen = values[[r['reached'] == ok for r in rows]]
        ax.hist(chosen, edges, color=colour, alpha=0.85,
                label=f'{label} ({len(chosen)})')
    ax.axvline(LOW_CONTRAST, color='k', ls='--', lw=1)
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel("part's outline contrast at the taught view after the change (grey levels)")
    ax.set_ylabel('trials')
    rate = ax.twinx()       # the share missed per band (BANDS), on the right
    for low, high, n, missed in bands(rows):
        if n:
            rate.hlines(100.0 * missed / n, max(low, 1.0), min(high, edges[-1]), color='tab:red',
                        lw=2)
    rate.set_ylim(0.0, 100.0)
    rate.set_ylabel('missed per band (%)', color='tab:red')
    ax.legend(loc='upper left')
    ax.set_title('scenario trials by how much the part stood out')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser):
    parser.add_argument('results', nargs='+', type=Path,
                        help='results.json of `cnn_ibvs demo` (or its --json output)')
    parser.add_argument('--seed', type=int, action='append', default=None,
                        help="the demo's --seed, for results written without one (one per "
                             "file, or one for all)")
    parser.add_argument('--plot', type=Path, default=None, help='write the histogram here (PNG)')
    parser.add_argument('--json', action='store_true', help='print the rows as JSON')
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter


def _runs(args):
    seeds = args.seed or []
    if len(seeds) not in (0, 1, len(args.results)):
        raise ValueError(f'give one --seed, or one per results file ({len(args.results)})')
    runs = []
    for i, path in enumerate(args.results):
        results = json.loads(path.read_text())
        seed = seeds[i] if len(seeds) > 1 else (seeds[0] if seeds else results.get('seed'))
        if seed is None:
            raise ValueError(f'{path} does not say its seed: pass the demo\'s --seed')
        runs.append((seed, results))
    return runs


def run(args):
    try:
        runs = _runs(args)
    except (OSError, ValueError, KeyError) as exc:
        print(f'cnn_ibvs scene-contrast: error: {exc}', file=sys.stderr)
        return 2
    rows = measure(runs, progress=not args.json)
    if args.plot:
        plot(rows, args.plot)
    print(json.dumps(rows, indent=1) if args.json else format_report(rows))
    return 0
