"""Stage timings of the nodes' diagnostics and the benchmarks' latency statistics."""
import time

import pytest

from cnn_ibvs_ros.core.timing import StageTimes, latency_stats


def test_each_mark_closes_the_stage_since_the_previous_one():
    stages = StageTimes(('wait', 'work'))
    stages.start(since=time.perf_counter() - 0.050)      # began 50 ms ago, elsewhere
    stages.mark('wait')
    time.sleep(0.02)
    stages.mark('work')
    summary = stages.summary()
    assert summary['wait']['samples'] == summary['work']['samples'] == 1
    assert 50.0 <= summary['wait']['p50_ms'] < 70.0
    assert 20.0 <= summary['work']['p50_ms'] < 40.0   # sleep() may overshoot, never undershoot


def test_the_window_keeps_only_the_last_frames_and_key_values_skip_empty_stages():
    stages = StageTimes(('a', 'b'), window=3)
    for ms in (100.0, 1.0, 2.0, 3.0):
        stages.record('a', ms)
    assert stages.summary()['a'] == latency_stats([1.0, 2.0, 3.0])
    assert stages.key_values() == [('a ms p50/p99', '2.00/2.98')]


def test_an_unknown_stage_is_an_error():
    with pytest.raises(KeyError):
        StageTimes(('a',)).record('b', 1.0)


def test_calls_can_be_spaced_like_camera_frames():
    from cnn_ibvs_ros.core.timing import time_calls
    start = time.perf_counter()
    stats = time_calls(lambda: None, runs=5, warmup=0, period=0.02)
    assert stats['samples'] == 5 and stats['max_ms'] < 20.0
    assert time.perf_counter() - start >= 5 * 0.02 - 1e-3
