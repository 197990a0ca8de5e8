"""``cnn_ibvs bench-loop``: its options; ``--camera-sizes``: the estimator alone at a camera's
frame size."""
import argparse

import pytest

from cnn_ibvs_ros.tools.bench_loop import _size, add_arguments, measure_camera_size


def test_sizes_are_parsed_and_bad_ones_refused():
    assert _size('1280x720') == (1280, 720) and _size('640X480') == (640, 480)
    for bad in ('1280', '1280x', 'x720', '4x4', 'axb'):
        with pytest.raises(argparse.ArgumentTypeError):
            _size(bad)


def test_opencv_threads_default_to_the_nodes_and_bad_ones_are_refused(capsys):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args([]).opencv_threads == 1
    assert parser.parse_args(['--opencv-threads', '0']).opencv_threads == 0
    with pytest.raises(SystemExit):
        parser.parse_args(['--opencv-threads', '-1'])
    assert 'opencv-threads' in capsys.readouterr().err


def test_the_estimator_estimates_frames_of_another_size_and_reports_its_stages():
    figures = measure_camera_size(320, 240, duration=1.0, warmup=0.5)
    assert figures['frames_sent'] == 30
    assert figures['frames_estimated'] >= 25
    assert figures['frame_to_estimate']['samples'] == figures['frames_estimated']
    assert set(figures['stages_ms_p50_p99']) == {'queue', 'decode', 'joints', 'inference', 'publish',
                                                'total'}
