"""The yaw-rate bias tracked from the GPS course, and the speed-proportional position noise."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import agrinav_ekf.filter as ekf_filter
from agrinav.backend import StreamSetup
from agrinav_ekf import EkfBackend, EkfConfig, EkfStreaming
from agrinav_ekf.core import EkfCore
from agrinav_ekf.filter import layout_for
from agrinav_ekf.gyro_bias import GyroBiasTracker


def _feed(tr, t, course, w, speed, rev=None):
    out = []
    for i in range(t.size):
        out.append(tr.add(float(t[i]), float(course[i]), float(w[i]), float(speed[i]),
                          bool(rev[i]) if rev is not None else False))
    return np.array(out)


def test_tracker_finds_the_bias_and_waits_for_enough_span():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 400.0, 1.0)
    heading = 0.5 + 0.4 * np.sin(t / 30.0) + 3.0 * t / 400.0  # turns through +-pi
    bias = 0.0012  # rad/s: the gyro reads high
    w = heading - 0.5 + bias * t  # raw yaw integral
    course = (heading + rng.normal(0, math.radians(2.0), t.size) + np.pi) % (2 * np.pi) - np.pi
    tr = GyroBiasTracker(tau_s=300.0, min_span_s=15.0, min_speed_mps=1.5)
    b = _feed(tr, t, course, w, np.full(t.size, 2.5))
    assert np.all(b[:40] == 0.0)  # a 40 s span has a std of 11.5 s < 15 s: not yet
    assert b[60] != 0.0
    print(f"tracked {b[-1] * 1e3:.3f} mrad/s, true {bias * 1e3:.3f}")
    assert abs(b[-1] - bias) < 0.1 * bias
    assert np.all(np.abs(b[100:] - bias) < 0.35 * bias)


def test_tracker_ignores_slow_and_reversing_courses():
    t = np.arange(0.0, 200.0, 1.0)
    w = 0.002 * t
    course = np.zeros(t.size)
    speed = np.full(t.size, 2.0)
    junk = np.zeros(t.size, dtype=bool)
    junk[::3] = True
    bad = np.where(junk, 2.5, course)  # what a slow or reversing course might say
    for kw in ("slow", "reversing"):
        tr = GyroBiasTracker(300.0, 15.0, 1.5)
        if kw == "slow":
            b = _feed(tr, t, bad, w, np.where(junk, 0.5, speed))
        else:
            b = _feed(tr, t, bad, w, speed, rev=junk)
        assert abs(b[-1] - 0.002) < 1e-9


@pytest.mark.slow
def test_filter_tracks_the_synthetic_gyro_bias_and_heading_improves(synth, synth_truth_at):
    """The synthetic IMU's yaw rate reads 0.001 rad/s high; with a stiff heading (small
    q_psi) the untracked bias turns into a heading error that the tracker removes; batch and
    streaming see the same tracked bias."""
    stream, truth = synth(600.0, seed=8)
    base = replace(EkfConfig(), q_heading_rad=0.001)
    tracked = replace(base, gyro_bias_tau_s=300.0, gyro_bias_min_span_s=15.0)
    ev = ekf_filter._events(stream, tracked, ekf_filter.UpdateCounts())
    imu = ekf_filter._Imu.of(stream, ekf_filter.UpdateCounts())
    bt, bv, t_on = ekf_filter.gyro_bias_track(stream, ev, imu, tracked)
    assert 40.0 < t_on < 120.0
    print(f"tracked bias at the end {bv[-1] * 1e3:.3f} mrad/s (true 1.000)")
    assert abs(bv[-1] - 0.001) < 0.0002

    def heading_rms_deg(cfg):
        traj = EkfBackend(config=cfg).run(stream)
        late = traj.t_s > 120.0
        _, psi = synth_truth_at(truth, traj.t_s[late])
        e = (traj.heading_rad[late] - psi + np.pi) % (2 * np.pi) - np.pi
        return float(np.degrees(np.sqrt(np.mean(e**2))))

    off, on = heading_rms_deg(base), heading_rms_deg(tracked)
    print(f"heading RMS after 120 s: {off:.2f} deg untracked, {on:.2f} deg tracked")
    assert on < 0.8 * off

    st = EkfStreaming(StreamSetup.of(stream), tracked)
    for rec in stream.records():
        st.push(rec)
    assert abs(st._gyro.bias_radps - bv[-1]) < 1e-6


def test_position_noise_grows_with_speed_and_rts_sees_the_same(synth):
    stream, _ = synth(30.0, seed=2)
    cfg0 = EkfConfig()
    cfg = replace(cfg0, q_pos_per_speed=0.05)
    init = ekf_filter._start(stream, ekf_filter._events(stream, cfg0, ekf_filter.UpdateCounts()),
                             ekf_filter._Imu.of(stream, ekf_filter.UpdateCounts()), cfg0,
                             layout_for(stream.receiver, cfg0))[0]
    x = init.x.copy()
    x[3], x[4] = 6.0, 8.0  # 10 m/s
    init = replace(init, x=x)
    lay = layout_for(stream.receiver, cfg)
    a = EkfCore(cfg0, lay, stream.vehicle, init)
    b = EkfCore(cfg, lay, stream.vehicle, init)
    for c in (a, b):
        c.predict(0.1, 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    extra = 0.05**2 * 100.0 * 0.1
    np.testing.assert_allclose(b.p[0, 0] - a.p[0, 0], extra, rtol=1e-9)
    np.testing.assert_allclose(b.p[1, 1] - a.p[1, 1], extra, rtol=1e-9)
    np.testing.assert_allclose(b.p[2, 2], a.p[2, 2])
    _, q_a = a.segment_model(x, 0.1, np.zeros(3), np.zeros(3))
    _, q_b = b.segment_model(x, 0.1, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(q_b[0, 0] - q_a[0, 0], extra, rtol=1e-9)


@pytest.mark.slow
def test_streaming_and_batch_agree_with_the_tracked_gyro(synth, streaming_vs_batch):
    """The named tuning (tracker, untracked heading noise, speed term) is the same filter in
    both modes."""
    stream, _ = synth(150.0, seed=6)
    cfg = EkfConfig.tracked_gyro()
    batch = EkfBackend(config=cfg).run(stream)
    st = EkfStreaming(StreamSetup.of(stream), cfg)
    ests = [e for e in (st.push(r) for r in stream.records()) if e is not None]
    assert st._gyro.active
    d, ib, is_ = streaming_vs_batch(batch, ests)
    print(f"tracked-gyro streaming vs batch: max {d.max() * 100:.2f} cm")
    assert d.max() < 0.05
