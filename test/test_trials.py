"""Demo scenario trials: draws stay within the targets and the training range; summaries are right."""
import json
import math

import numpy as np
import pytest

from cnn_ibvs_ros.control.trials import (SCENARIOS, TrialRanges, TrialResult, clip_start,
                                 draw_scenario_trials, format_suite, format_table, results_json,
                                 summarize, summarize_groups)

PART, TOP = (0.40, 0.0, 0.0), 0.062


def test_draws_are_deterministic_and_within_bounds():
    r = TrialRanges()
    a = draw_scenario_trials('part_moved', 50, 7, PART)
    assert a == draw_scenario_trials('part_moved', 50, 7, PART)
    assert a != draw_scenario_trials('part_moved', 50, 8, PART)
    assert draw_scenario_trials('part_moved', 5, 7, PART)[3] == a[3]   # depends on (seed, i) only
    for t in a:
        assert np.all(np.abs(t.start_offset) <= [r.start_xy, r.start_xy, r.start_z, r.start_rz])
        assert math.hypot(t.part_after[0] - PART[0], t.part_after[1] - PART[1]) <= 0.030
        assert abs(t.goal_rel[0]) <= r.goal_xy and r.goal_standoff[0] <= t.goal_rel[2] <= r.goal_standoff[1]
    yaws = [t.part_after[2] for t in a]
    assert max(yaws) - min(yaws) > math.pi          # any yaw, not a narrow band


def test_each_trial_carries_its_own_scene_seed():
    """The simulator's scene (light, distractors, noise) of a trial depends on (seed, scenario,
    index) alone, not on the trials or methods run before it."""
    seeds = {(name, seed): [t.scene_seed for t in draw_scenario_trials(name, 20, seed, PART)]
             for name in ('light_changed', 'combined') for seed in (20, 21)}
    assert len({s for v in seeds.values() for s in v}) == 80          # all different
    assert all(s >= 0 for v in seeds.values() for s in v)
    assert draw_scenario_trials('combined', 5, 21, PART)[3].scene_seed == seeds['combined', 21][3]


def test_each_scenario_changes_what_it_says():
    by_name = {name: draw_scenario_trials(name, 3, 0, PART)[0] for name in SCENARIOS}
    assert by_name['nominal'].part_after == list(PART) and not by_name['nominal'].randomize_lights
    assert by_name['part_moved'].part_after != list(PART)
    assert by_name['light_changed'].randomize_lights and by_name['light_changed'].distractors == (0, 0)
    assert by_name['distractors'].distractors[0] >= 3
    assert by_name['noise'].noise_std > 0
    combined = by_name['combined']
    assert combined.randomize_lights and combined.noise_std > 0 and combined.part_after != list(PART)
    assert by_name['no_part'].remove_part
    with pytest.raises(ValueError, match='unknown scenario'):
        draw_scenario_trials('rain', 1, 0, PART)


def test_starts_are_kept_inside_the_trained_offsets_from_the_part():
    r = TrialRanges()
    start = clip_start([0.40 + 0.2, -0.3, 0.9, 2.5], PART, TOP)
    assert abs(start[0] - PART[0]) <= r.train_xy and abs(start[1] - PART[1]) <= r.train_xy
    assert start[2] - TOP == pytest.approx(r.train_standoff[1])
    assert start[3] == 2.5                            # any heading relative to the part


def _result(i, converged, steps, final, scenario='nominal', method='cnn', travel=5.0):
    return TrialResult(i, converged, steps, steps / 30, [0.0] * 4, final, [0.0, 0, 0.3, 0],
                       [0.01, 0, 0.3, 0.1], '' if converged else 'timed out', None, scenario,
                       method, travel)


def test_summary_medians_and_rate():
    results = [_result(0, True, 10, [0.001, 0, 0, 0]),
               _result(1, True, 14, [-0.003, 0, 0, math.radians(1)]),
               _result(2, False, 300, [0.0, 0.002, 0, 0]),
               _result(0, True, 20, [0.0, 0, 0, 0], 'no_part', 'orb', travel=0.4)]
    s = summarize(results[:3])
    assert s['converged'] == 2 and s['trials'] == 3
    assert s['reached'] == 1            # converged AND within 1 mm / 0.5 deg of the taught view
    assert s['median_steps'] == 12
    assert s['median_final_true_error']['x_mm'] == 1.0
    assert s['max_final_true_error']['rz_deg'] == 1.0
    groups = summarize_groups(results)
    assert [(g['scenario'], g['method'], g['trials']) for g in groups] == [
        ('nominal', 'cnn', 3), ('no_part', 'orb', 1)]
    assert groups[1]['max_travel_mm'] == 0.4
    table = format_table(results)
    assert 'NO' in table and 'timed out' in table and 'no_part' in format_suite(results)
    assert '"convergence_rate"' in results_json(results) and '"groups"' in results_json(results)
    assert json.loads(results_json(results, 12))['seed'] == 12      # (what scene-contrast reads)
