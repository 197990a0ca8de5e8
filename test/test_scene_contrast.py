"""``cnn_ibvs scene-contrast`` (tools.scene_contrast): each demo trial's outline contrast."""
import json

import numpy as np
import pytest

from cnn_ibvs_ros.control.trials import draw_scenario_trials
from cnn_ibvs_ros.learning.part_alignment import LOW_CONTRAST, outline_contrast
from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig, pose_from_part_relative
from cnn_ibvs_ros.tools import scene_contrast
from cnn_ibvs_ros.tools.cli import main

SEED = 5


def _result(scenario, index, converged, error=0.0):
    return {'scenario': scenario, 'index': index, 'method': 'cnn_aligned',
            'converged': converged, 'final_true_error': [error, 0.0, 0.0, 0.0]}


@pytest.fixture
def results(tmp_path):
    trials = [_result('nominal', 0, True), _result('nominal', 1, True, error=0.002),
              _result('light_changed', 1, False), _result('no_part', 0, True)]
    path = tmp_path / 'results.json'
    path.write_text(json.dumps({'seed': SEED, 'trials': trials}))
    return path


def test_each_trial_is_rebuilt_at_its_taught_view_and_measured(results):
    rows = scene_contrast.measure([(SEED, json.loads(results.read_text()))], progress=False)
    assert [(r['scenario'], r['index'], r['reached']) for r in rows] == [
        ('nominal', 0, True), ('nominal', 1, False), ('light_changed', 1, False)]   # no no_part
    sim = MH5Sim()                       # nominal trial 0 by hand: the goal view, nominal scene
    try:
        trial = draw_scenario_trials('nominal', 1, SEED, SimConfig().block_xy_yaw)[0]
        sim.place(pose_from_part_relative(trial.goal_rel, sim.part_pose(), sim.block_top_z))
        expected = outline_contrast(sim.render(), sim.part_relative_camera_pose(),
                                    sim.intrinsics())
    finally:
        sim.close()
    assert rows[0]['contrast'] == pytest.approx(expected, abs=0.01) and expected > LOW_CONTRAST
    report = scene_contrast.format_report(rows)
    assert 'contrast >= 10: 1 of' in report and 'seed 5 light_changed 1' in report


def test_the_command_prints_the_bands_and_plots_them(results, tmp_path, capsys):
    plot = tmp_path / 'contrast.png'
    assert main(['scene-contrast', str(results), '--plot', str(plot)]) == 0
    out = capsys.readouterr().out
    assert 'trials  missed' in out and 'missed:' in out
    assert plot.stat().st_size > 10_000
    assert main(['scene-contrast', str(results), '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 3 and all(np.isfinite(r['contrast']) for r in rows)


def test_results_without_a_seed_are_refused_clearly(tmp_path, capsys):
    path = tmp_path / 'old.json'
    path.write_text(json.dumps({'trials': [_result('nominal', 0, True)]}))
    assert main(['scene-contrast', str(path)]) == 2
    assert "does not say its seed: pass the demo's --seed" in capsys.readouterr().err
    assert main(['scene-contrast', str(path), str(path), '--seed', '1', '--seed', '2',
                 '--seed', '3']) == 2
    assert 'one per results file' in capsys.readouterr().err
    assert main(['scene-contrast', str(tmp_path / 'missing.json'), '--seed', '1']) == 2
