"""Frame gaps are found from the stamps alone, whatever the rate."""
from cnn_ibvs_ros.core.frame_gaps import FrameGapDetector


def test_a_steady_stream_has_no_gaps_and_the_period_is_learnt():
    gaps = FrameGapDetector()
    assert sum(gaps.update(i / 30) for i in range(100)) == 0
    assert abs(gaps.period - 1 / 30) < 1e-9 and gaps.gaps == 0


def test_missing_frames_are_counted():
    gaps = FrameGapDetector()
    stamps = [i / 30 for i in range(40)] + [i / 30 for i in range(43, 60)] + [70 / 30]
    found = [gaps.update(t) for t in stamps]
    assert found[40] == 3 and found[-1] == 10      # frames 40-42, then 60-69
    assert gaps.missing == 13 and gaps.gaps == 2


def test_another_rate_and_a_restart():
    gaps = FrameGapDetector()
    for i in range(20):
        gaps.update(i / 10)          # 10 Hz camera: 0.1 s apart is no gap
    assert gaps.missing == 0
    gaps.update(0.0)                 # the source restarted: stamps begin again
    assert gaps.update(0.1) == 0 and gaps.update(0.2) == 0 and gaps.missing == 0
    assert gaps.update(0.2) == 0 and gaps.update(0.3) == 0   # a repeated frame is no restart
    assert abs(gaps.period - 0.1) < 1e-9
