"""Plots of the demo's scenario suite: one PNG per scenario, the methods side by side."""
from pathlib import Path

import numpy as np

from cnn_ibvs_ros.core.pose import DISPLAY_UNITS, DOF_NAMES, to_display_units


def plot_scenarios(results, out_dir):
    """Write ``scenario_<name>.png`` for every scenario in ``results``; return the paths.

    Left: the final |TRUE error| relative to the part per DOF and method (one dot a trial, the
    bar the median); right: steps to converge per method (the camera's travel for no_part).
    """
    from matplotlib.figure import Figure
    scenarios = list(dict.fromkeys(r.scenario for r in results))
    paths = []
    for scenario in scenarios:
        rows = [r for r in results if r.scenario == scenario]
        methods = list(dict.fromkeys(r.method for r in rows))
        fig = Figure(figsize=(12, 4.5), layout='constrained')
        ax_err, ax_steps = fig.subplots(1, 2, gridspec_kw={'width_ratios': [3, 1]})
        width = 0.8 / len(methods)
        labels = []
        for m, method in enumerate(methods):
            mine = [r for r in rows if r.method == method]
            err = np.abs(to_display_units([r.final_true_error for r in mine]))
            x = np.arange(len(DOF_NAMES)) + (m - (len(methods) - 1) / 2) * width
            jitter = np.linspace(-0.25, 0.25, len(mine)) * width if len(mine) > 1 else [0.0]
            for d in range(len(DOF_NAMES)):
                ax_err.scatter(x[d] + np.asarray(jitter), err[:, d], s=10, color=f'C{m}',
                               alpha=0.7, label=method if d == 0 else None)
                ax_err.hlines(np.median(err[:, d]), x[d] - width / 2, x[d] + width / 2,
                              color=f'C{m}')
            converged = sum(r.reached for r in mine)
            if scenario == 'no_part':
                values, what = [r.travel_mm for r in mine], 'camera travel (mm)'
            else:
                values, what = [r.steps for r in mine if r.converged], 'steps to converge'
            ax_steps.scatter(np.full(len(values), m) + np.linspace(-0.2, 0.2, len(values)),
                             values, s=10, color=f'C{m}')
            ax_steps.set_ylabel(what)
            labels.append(f'{method}\n{converged}/{len(mine)} reached')
        ax_err.set_xticks(np.arange(len(DOF_NAMES)),
                          [f'{n} ({u})' for n, u in zip(DOF_NAMES, DISPLAY_UNITS)])
        ax_err.set_yscale('symlog', linthresh=0.1)
        ax_err.set_ylim(bottom=0.0)
        ax_err.set_ylabel('final |TRUE error| relative to the part')
        ax_err.legend(fontsize=8)
        ax_err.grid(alpha=0.3)
        ax_steps.set_xticks(range(len(methods)), labels)
        ax_steps.set_xlim(-0.5, len(methods) - 0.5)
        ax_steps.grid(alpha=0.3)
        fig.suptitle(f'scenario {scenario}: {len(rows)} trials')
        path = Path(out_dir) / f'scenario_{scenario}.png'
        fig.savefig(path, dpi=90)
        paths.append(path)
    return paths
