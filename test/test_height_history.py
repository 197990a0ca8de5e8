"""The camera's height at an image's stamp, from the arm's joint states (core.height_history)."""
import pytest

from cnn_ibvs_ros.core.height_history import HeightHistory


def test_the_height_is_interpolated_between_samples_and_extrapolated_a_little():
    h = HeightHistory(max_ahead=0.1)
    assert h.newest == float('-inf')
    for t in (1.0, 1.1, 1.2):
        h.add(t, 0.3 + 0.1 * (t - 1.0))          # rising at 0.1 m/s
    assert h.at(1.0) == 0.3 and h.newest == 1.2
    assert h.at(1.15) == pytest.approx(0.315)
    assert h.at(1.25) == pytest.approx(0.325)    # past the newest: the last two's rate
    assert h.at(1.31) is None                    # beyond max_ahead
    assert h.at(0.99) is None                    # before the oldest


def test_a_gap_an_old_stamp_and_the_span_leave_the_height_unknown():
    h = HeightHistory(span=1.0, max_gap=0.2)
    h.add(1.0, 0.30)
    assert h.at(1.05) is None                    # one sample: no rate to extrapolate with
    h.add(1.5, 0.31)
    assert h.at(1.2) is None                     # across a gap of 0.5 s
    assert h.at(1.55) is None                    # extrapolated from two 0.5 s apart
    h.add(1.6, 0.32)
    assert h.at(1.55) == pytest.approx(0.315)
    h.add(2.7, 0.40)                             # the span drops what is 1 s older
    assert len(h) == 1 and h.at(1.6) is None
    h.add(0.5, 0.20)                             # the clock went back: afresh
    assert len(h) == 1 and h.at(0.5) == 0.20
    h.add(0.5, 0.21)                             # the same stamp again: replaced
    assert len(h) == 1 and h.at(0.5) == 0.21
    h.add(float('nan'), 0.3)                     # ignored
    assert len(h) == 1
    h.add(0.6, float('nan'))                     # no height: unknown there
    assert h.at(0.6) is None and h.at(0.55) is None


def test_the_height_function_runs_only_for_the_samples_a_lookup_uses():
    calls = []
    h = HeightHistory(height=lambda joints: calls.append(joints) or 0.3 + joints[0])
    for i in range(100):                         # a 1 kHz driver: 0.1 s of joint states
        h.add(1.0 + i * 0.001, (i * 0.001,))
    assert h.at(1.0505) == pytest.approx(0.3505)
    assert [round(j[0], 6) for j in calls] == [0.05, 0.051]
    assert h.at(1.0502) == pytest.approx(0.3502) and len(calls) == 2      # (cached)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        HeightHistory(span=0.0)
    with pytest.raises(ValueError):
        HeightHistory(max_ahead=-1.0)
