"""The EKF on synthetic streams with known truth: gating, streaming vs batch, start-up,
heading wrap-around, bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agrinav.backend import BatchEstimator, StreamingEstimator, StreamSetup
from agrinav.errors import EstimationError
from agrinav_ekf import EkfBackend, EkfConfig, EkfStreaming
from agrinav_ekf.core import EkfCore, Startup
from agrinav_ekf.filter import forward_pass, layout_for
from agrinav_ekf.update import innovation


def _err(traj, truth, synth_truth_at):
    pos, _ = synth_truth_at(truth, traj.t_s)
    return np.hypot(*(traj.pos_enu_m[:, :2] - pos[:, :2]).T)


def test_protocols_and_names():
    assert isinstance(EkfBackend(), BatchEstimator)
    assert EkfBackend(smooth=True).name == "ekf-smooth"


def test_radar_spikes_are_gated_out(synth, synth_truth_at):
    clean, _ = synth(300.0, seed=4)
    stream, truth = synth(300.0, seed=4, radar_spikes=25)  # the same run plus 4-8 m/s spikes
    b = EkfBackend()
    traj = b.run(stream)
    assert b.last_counts.rejected.get("radar", 0) >= 25
    assert b.last_counts.rejected.get("wheel", 0) <= 2
    ref = EkfBackend().run(clean)
    traj_u = EkfBackend(config=EkfConfig(gate_speed=None)).run(stream)
    near = np.zeros(traj.t_s.size, dtype=bool)
    for ts in truth.radar_spike_t_s:
        near |= (traj.t_s >= ts) & (traj.t_s < ts + 1.0)
    dv = np.abs(np.hypot(*traj.vel_enu_mps[near, :2].T) - np.hypot(*ref.vel_enu_mps[near, :2].T))
    dv_u = np.abs(np.hypot(*traj_u.vel_enu_mps[near, :2].T)
                  - np.hypot(*ref.vel_enu_mps[near, :2].T))
    print(f"radar spikes: speed moved by at most {dv.max():.3f} m/s gated, "
          f"{dv_u.max():.3f} m/s ungated")
    assert dv.max() < 0.05 < dv_u.max()
    e, e_u = _err(traj, truth, synth_truth_at), _err(traj_u, truth, synth_truth_at)
    assert np.quantile(e, 0.95) <= np.quantile(e_u, 0.95) + 0.05


def test_gps_jumps_are_gated_out(synth, synth_truth_at):
    truth_at = synth_truth_at
    stream, truth = synth(300.0, seed=5, gps_jumps=6)
    b = EkfBackend()
    traj = b.run(stream)
    assert b.last_counts.rejected.get("gps_position", 0) >= 6
    traj_u = EkfBackend(config=EkfConfig(gate_gps_position=None)).run(stream)
    e, e_u = _err(traj, truth, truth_at), _err(traj_u, truth, truth_at)
    near = np.zeros(traj.t_s.size, dtype=bool)
    for tj in truth.gps_jump_t_s:
        near |= (traj.t_s >= tj) & (traj.t_s < tj + 3.0)
    print(f"after 25 m GPS jumps: max error gated {e[near].max():.2f} m, "
          f"ungated {e_u[near].max():.2f} m")
    assert e[near].max() < 0.5 * e_u[near].max()


def test_streaming_and_batch_agree(synth, streaming_vs_batch):
    stream, truth = synth(80.0, seed=6)
    batch = EkfBackend().run(stream)
    st = EkfStreaming(StreamSetup.of(stream))
    assert isinstance(st, StreamingEstimator)
    ests = []
    for rec in stream.records():
        e = st.push(rec)
        if e is not None:
            ests.append(e)
    assert st.latest() is ests[-1]
    d, ib, is_ = streaming_vs_batch(batch, ests)
    print(f"streaming vs batch: max position difference {d.max() * 100:.2f} cm over "
          f"{ib.size} estimates")
    assert d.max() < 0.05
    hd = np.abs((batch.heading_rad[ib] - np.array([e.heading_rad for e in ests])[is_]
                 + np.pi) % (2 * np.pi) - np.pi)
    assert hd.max() < np.radians(0.2)


def test_streaming_skips_time_going_backwards(synth):
    stream, _ = synth(30.0, seed=2)
    st = EkfStreaming(StreamSetup.of(stream))
    recs = list(stream.records())
    for r in recs[:500]:
        st.push(r)
    assert st.push(recs[10]) is None
    assert st.counts.skipped.get("time going backwards or not finite") == 1


def test_startup_heading_sources(synth):
    with_mag, truth = synth(200.0, seed=8, mag=True)
    no_mag = replace(with_mag, mag_heading=None)
    # the first source available wins: the magnetometer reads while still parked
    for stream, cfg, source in ((with_mag, EkfConfig(), "magnetometer"),
                                (no_mag, EkfConfig(), "course"),
                                (no_mag, EkfConfig(use_gps_course=False), "displacement")):
        fp, _ = forward_pass(stream, cfg)
        assert fp.init.heading_source == source
        i = int(np.rint(fp.init.t_s / 0.01))
        err = (fp.init.x[6] - truth.heading_rad[i] + np.pi) % (2 * np.pi) - np.pi
        sigma = np.sqrt(fp.init.p[6, 6])
        assert abs(err) < 3 * sigma + np.radians(2), (source, np.degrees(err))


def test_startup_needs_some_heading(synth):
    stream, _ = synth(30.0, seed=9)
    still = replace(stream, gps_vel=None, wheel=None, radar=None,
                    gps_pos=replace(stream.gps_pos,
                                    pos_enu_m=np.repeat(stream.gps_pos.pos_enu_m[:1],
                                                        len(stream.gps_pos), axis=0)))
    with pytest.raises(EstimationError, match="could not start"):
        EkfBackend().run(still)


def test_no_measurements_is_a_clear_error(synth):
    stream, _ = synth(10.0, seed=9)
    with pytest.raises(EstimationError, match="no usable measurements"):
        EkfBackend().run(replace(stream, gps_pos=None, gps_vel=None, wheel=None, radar=None))


def test_nan_rows_are_counted_not_fatal(synth):
    stream, _ = synth(60.0, seed=10)
    pos = stream.gps_pos.pos_enu_m.copy()
    pos[20] = np.nan
    radar = stream.radar.speed_mps.copy()
    radar[100:103] = np.nan
    bad = replace(stream, gps_pos=replace(stream.gps_pos, pos_enu_m=pos),
                  radar=replace(stream.radar, speed_mps=radar))
    b = EkfBackend()
    traj = b.run(bad)
    assert np.all(np.isfinite(traj.pos_enu_m))
    sk = b.last_counts.skipped
    assert sk["gps_position non-finite, no fix or dead-reckoned"] == 1
    assert sk["radar flagged invalid or non-finite"] == 3


def test_heading_residual_wraps():
    r = innovation(np.array([-3.1]), np.array([3.1]), (0,))
    assert r[0] == pytest.approx(2 * np.pi - 6.2)


def test_heading_update_across_pi(synth):
    stream, _ = synth(30.0, seed=3)
    cfg = EkfConfig()
    lay = layout_for(stream.receiver, cfg)
    st = Startup(cfg, stream.vehicle, lay)
    st.add_fix(0.0, np.array([0.0, 0.0, 0.0]), 1.0, 1.5)
    init = st.add_heading(0.0, np.pi - 0.02)
    core = EkfCore(cfg, lay, stream.vehicle, init)
    core.magnetometer(-np.pi + 0.02)  # 0.04 rad away across the wrap, not 6.24
    assert core.counts.accepted.get("magnetometer") == 1
    assert abs((core.x[6] - np.pi + np.pi) % (2 * np.pi) - np.pi) < 0.03
    assert np.all(np.linalg.eigvalsh(core.p) > 0)


def test_covariance_stays_symmetric_positive_definite(synth):
    stream, _ = synth(120.0, seed=12)
    fp, core = forward_pass(stream, EkfConfig(), keep=True)
    for p in fp.p_post[::50]:
        assert np.allclose(p, p.T, atol=1e-9)
        assert np.linalg.eigvalsh(0.5 * (p + p.T)).min() > 0


def test_config_validation():
    from agrinav.errors import ConfigError

    with pytest.raises(ConfigError, match="gate_speed"):
        EkfConfig(gate_speed=1.5)
    with pytest.raises(ConfigError, match="q_heading_rad"):
        EkfConfig(q_heading_rad=float("nan"))
    with pytest.raises(ConfigError, match="output_rate_hz"):
        EkfConfig(output_rate_hz=0.0)
