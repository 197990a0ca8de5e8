"""Demo trials: draws stay within the targets and the training range; summaries are right."""
import math

import numpy as np

from cnn_ibvs_ros.trials import TrialRanges, TrialResult, draw_trials, format_table, results_json, summarize

BLOCK, TOP = (0.40, 0.0), 0.062


def test_draws_are_deterministic_and_within_bounds():
    r = TrialRanges()
    a = draw_trials(50, 7, BLOCK, TOP)
    assert [t.start for t in a] == [t.start for t in draw_trials(50, 7, BLOCK, TOP)]
    assert [t.start for t in a] != [t.start for t in draw_trials(50, 8, BLOCK, TOP)]
    assert draw_trials(5, 7, BLOCK, TOP)[3].start == a[3].start      # trial i depends on (seed, i) only
    for t in a:
        off = np.subtract(t.start, t.goal)
        assert np.all(np.abs(off) <= [r.start_xy, r.start_xy, r.start_z, r.start_rz])
        assert abs(t.start[0] - BLOCK[0]) <= r.train_xy and abs(t.start[1] - BLOCK[1]) <= r.train_xy
        assert r.train_standoff[0] <= t.start[2] - TOP <= r.train_standoff[1]
        assert abs(t.start[3]) <= r.train_rz


def _result(i, converged, steps, final):
    return TrialResult(i, converged, steps, steps / 30, [0.0] * 4, final, [0.4, 0, 0.4, 0],
                       [0.41, 0, 0.4, 0.1], '' if converged else 'timed out')


def test_summary_medians_and_rate():
    results = [_result(0, True, 10, [0.001, 0, 0, 0]), _result(1, True, 14, [-0.003, 0, 0, math.radians(1)]),
               _result(2, False, 300, [0.0, 0.002, 0, 0])]
    s = summarize(results)
    assert s['converged'] == 2 and s['trials'] == 3
    assert s['median_steps'] == 12
    assert s['median_final_true_error']['x_mm'] == 1.0
    assert s['max_final_true_error']['rz_deg'] == 1.0
    table = format_table(results)
    assert 'NO' in table and 'converged 2/3' in table and 'timed out' in table
    assert '"convergence_rate"' in results_json(results)
