"""The smoother's divergence monitor (agrinav_fg.integrity) on hand-made innovations."""

from __future__ import annotations

from agrinav_fg.integrity import DivergenceMonitor


def _monitor() -> DivergenceMonitor:
    return DivergenceMonitor(13.8, 10.8, divergence_s=10.0, window=10, window_mean=6.0)


def test_a_speed_outside_the_gate_for_the_whole_span_is_a_divergence():
    m = _monitor()
    # 7 m/s too fast against a 0.5 m/s sigma, every second: a divergence at 10 s
    out = [m.speed(float(t), 7.0, 0.25) for t in range(12)]
    assert out[:10] == [None] * 10 and out[10] is not None and "+7.0 m/s" in out[10]


def test_an_interrupted_failure_is_no_divergence():
    m = _monitor()
    for t in range(40):
        # out of the gate four epochs in five: the good one restarts the count
        assert m.speed(float(t), 0.1 if t % 5 == 4 else 7.0, 0.25) is None
        assert m.position(float(t), 0.5, 0.5, 1.0) is None


def test_the_windowed_mean_nis_catches_a_track_along_the_gate_edge():
    m = _monitor()
    # NIS 12.5 each epoch: inside the 13.8 gate, but a mean of 12.5 over ten fixes is not
    # chi-square(2) (mean 2)
    out = [m.position(float(t), 2.5, 2.5, 1.0) for t in range(10)]
    assert out[:9] == [None] * 9 and "mean position NIS 12.5" in out[9]
    m.clear()
    assert m.position(10.0, 2.5, 2.5, 1.0) is None
