"""Integrity around the paper's EKF (issue 11.1): NIS windows, inflation after rejected
fixes, re-initialisation from the receiver, bounded scales; every action an event, in the
batch filter, the RTS smoother and the streaming filter alike. Each mechanism is switched
off once to show what it prevents."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agrinav.backend import StreamSetup
from agrinav.config import VehicleConfig
from agrinav.trajectory import EventKind
from agrinav_ekf import EkfBackend, EkfConfig, EkfStreaming
from agrinav_ekf.core import EkfCore, InitialState
from agrinav_ekf.filter import fill_node_gaps, forward_pass
from agrinav_ekf.integrity import Action, NisMonitor
from agrinav_ekf.model import StateLayout

OFF = EkfConfig(integrity=False)


def _err(traj, truth, truth_at, offset_e_m=0.0):
    pos, _ = truth_at(truth, traj.t_s)
    return np.hypot(traj.pos_enu_m[:, 0] - pos[:, 0] - offset_e_m,
                    traj.pos_enu_m[:, 1] - pos[:, 1])


def _at(traj, err, t_s):
    return float(np.interp(t_s, traj.t_s, err))


def _kinds(traj):
    return [e.kind for e in traj.events]


# ------------------------------------------------------------------ the monitor itself


def test_monitor_is_quiet_on_a_consistent_filter():
    rng = np.random.default_rng(1)
    mon = NisMonitor("GPS fix", 3, (3, 10), 0.9999, 3, 6, 21.1, 1e4)
    acts = [mon.add(float(v), True).action for v in rng.chisquare(3, 3000)]
    # windows of chi-square values: a false alarm is a 1e-4 event per window
    assert acts.count(Action.ADAPT) <= 2
    assert Action.INFLATE not in acts and Action.RESET not in acts


def test_monitor_adapts_on_a_growing_nis_and_relaxes_after():
    mon = NisMonitor("GPS velocity", 2, (3, 10), 0.9999, 3, None, 18.4, 1e4)
    acts = [mon.add(v, True) for v in (1.0, 2.0, 1.5, 8.0, 12.0, 15.0)]
    assert acts[-1].action is Action.ADAPT and acts[-1].factor == pytest.approx(35 / 3 / 2)
    assert all(a.action is Action.NONE for a in acts[:-1])
    rel = [mon.add(0.5, True) for _ in range(10)]
    assert rel[-1].action is Action.RELAX and rel[-1].factor == 0.5


def test_monitor_run_of_rejections_inflates_then_resets():
    mon = NisMonitor("GPS fix", 3, (3, 10), 0.9999, 3, 6, 21.1, 1e4)
    acts = [mon.add(300.0, False) for _ in range(6)]
    assert [a.action for a in acts] == [Action.NONE, Action.NONE, Action.INFLATE,
                                        Action.NONE, Action.NONE, Action.RESET]
    # after dead reckoning the first rejection already inflates, by NIS / dof
    v = NisMonitor("GPS fix", 3, (3, 10), 0.9999, 3, 6, 21.1, 1e4).add(300.0, False, True)
    assert v.action is Action.INFLATE and v.factor == pytest.approx(100.0)


# ------------------------------------------------------------ the filter with it


def test_a_receiver_step_is_followed_at_once_not_after_seconds(synth, synth_truth_at):
    # the receiver's fixes jump 30 m and stay (re-convergence): the filter is the one that
    # is off now; gated, then taken ungated with a tiny covariance, the paper's filter
    # creeps over for many seconds
    stream, truth = synth(400.0, seed=21, gps_step_m=30.0, gps_step_t_s=250.0)
    on, off = EkfBackend().run(stream), EkfBackend(config=OFF).run(stream)
    e_on, e_off = (_err(t, truth, synth_truth_at, 30.0) for t in (on, off))
    print(f"4 s after the step: {_at(on, e_on, 254):.1f} m with integrity, "
          f"{_at(off, e_off, 254):.1f} m without; 10 s: {_at(on, e_on, 260):.1f} / "
          f"{_at(off, e_off, 260):.1f} m")
    assert _at(on, e_on, 254) < 6.0 < 15.0 < _at(off, e_off, 254)
    assert _at(on, e_on, 260) < 5.0 < _at(off, e_off, 260)
    inf = [e for e in on.events if e.kind is EventKind.INFLATION]
    assert inf and 250.0 <= inf[0].t_s <= 253.0 and "GPS fix" in inf[0].detail
    assert not off.events


def test_after_an_outage_the_first_fix_pulls_the_drift_back(synth, synth_truth_at):
    # no speed sensor and a 0.15 m/s^2 acceleration bias: the 30 s of dead reckoning end
    # tens of metres off; the first fix after it must bring the track back
    stream, truth = synth(300.0, seed=22, speeds=False, accel_bias_mps2=(0.15, 0.05),
                          outage=(150.0, 30.0))
    on, off = EkfBackend().run(stream), EkfBackend(config=OFF).run(stream)
    e_on, e_off = (_err(t, truth, synth_truth_at) for t in (on, off))
    print(f"end of outage {_at(on, e_on, 179.9):.1f} m; 1 s after: {_at(on, e_on, 181.0):.1f} "
          f"m with integrity, {_at(off, e_off, 181.0):.1f} m without")
    assert _at(on, e_on, 179.9) > 20.0  # the outage drifted
    assert _at(on, e_on, 181.0) < 8.0 < 15.0 < _at(off, e_off, 181.0)
    assert any(e.kind is EventKind.INFLATION and 180.0 <= e.t_s <= 181.5 for e in on.events)


def test_an_inconsistent_model_adapts_its_noise_and_tracks_the_receiver(synth, synth_truth_at):
    # a car without speed sensors whose level acceleration is 0.3 m/s^2 off (2 deg of
    # pitch): with Table I's noise the paper's filter trusts it and walks off the fixes
    stream, truth = synth(300.0, seed=23, speeds=False, accel_bias_mps2=(0.3, -0.2))
    on, off = EkfBackend().run(stream), EkfBackend(config=OFF).run(stream)
    g = stream.gps_pos
    pos, _ = synth_truth_at(truth, g.t_s)
    gps95 = np.percentile(np.hypot(*(g.pos_enu_m[:, :2] - pos[:, :2]).T), 95)
    on95, off95 = (np.percentile(_err(t, truth, synth_truth_at)[t.t_s > 30], 95)
                   for t in (on, off))
    print(f"95 % error: receiver {gps95:.1f} m, with integrity {on95:.1f} m, without "
          f"{off95:.1f} m; events: {[e.line() for e in on.events][:3]}")
    # it learns the noise it needs within the first minute (those seconds set the 95 %),
    # and then follows the receiver
    assert on95 < 1.6 * gps95 and off95 > 5.0 * gps95
    assert any("process noise" in e.detail for e in on.events)


def test_reset_from_the_receiver_when_inflation_cannot_help(synth, synth_truth_at):
    # inflation disabled (factor 1): the run of rejections goes on and re-initialises
    cfg = EkfConfig(max_inflation=1.0)
    stream, truth = synth(300.0, seed=24, gps_step_m=80.0, gps_step_t_s=200.0)
    tr = EkfBackend(config=cfg).run(stream)
    resets = [e for e in tr.events if e.kind is EventKind.RESET]
    assert len(resets) == 1 and resets[0].t_s == pytest.approx(205.0)  # the 6th fix
    assert "re-initialised from the receiver (79 m" in resets[0].detail  # the 80 m step
    e = _err(tr, truth, synth_truth_at, 80.0)
    never = EkfBackend(config=replace(cfg, reset_after_rejects=10**6)).run(stream)
    e0 = _err(never, truth, synth_truth_at, 80.0)
    assert _at(tr, e, 207.0) < 6.0 < 30.0 < _at(never, e0, 207.0)
    # the smoother does not carry the jump back across the reset
    fp, _ = forward_pass(stream, cfg, keep=True)
    j = int(np.flatnonzero(fp.restart)[0])
    sm = EkfBackend(smooth=True, config=cfg).run(stream)
    assert [ev.kind for ev in sm.events] == _kinds(tr)
    before = sm.t_s < fp.node_t_s[j] - 1.0
    fwd = tr.pos_enu_m[np.isin(np.round(tr.t_s, 6), np.round(sm.t_s[before], 6))]
    # before the reset the smoothed track stays with the old fixes (within metres of the
    # forward track), not dragged 80 m towards the new ones
    assert np.abs(sm.pos_enu_m[before, 0][-50:] - fwd[-50:, 0]).max() < 5.0


def test_streaming_reports_the_same_events(synth):
    stream, _ = synth(300.0, seed=21, gps_step_m=30.0, gps_step_t_s=150.0)
    batch = EkfBackend().run(stream)
    st = EkfStreaming(StreamSetup.of(stream))
    for rec in stream.records():
        st.push(rec)
    assert batch.events and [(round(e.t_s, 3), e.kind, e.detail) for e in st.events] == [
        (round(e.t_s, 3), e.kind, e.detail) for e in batch.events]


# ------------------------------------------------------------------------ the rest


def test_wheel_and_speed_scales_stay_bounded():
    cfg = EkfConfig(colored_noise=False, wheel_slip_tau_s=1.0, speed_scale_tau_s=1.0)
    lay = StateLayout(None)
    x = np.zeros(lay.n)
    x[3] = 3.0
    core = EkfCore(cfg, lay, VehicleConfig(), InitialState(0.0, x, np.eye(lay.n), "test"))
    for k in range(300):  # a radar reading 40 % of the wheel: a fault, not slip
        core.t_s = 0.1 * k
        core._observe_slip(3.0, 1.2)
        core._learn_speed_scale(6.0, 3.0)  # the GPS says twice the prediction
    assert core.wheel_scale == pytest.approx(cfg.wheel_scale_bounds[0])
    assert core.speed_scale == pytest.approx(cfg.speed_scale_bounds[1])


def test_outage_without_speed_sensors_gets_nodes_and_rts_smooths_inside(synth,
                                                                        synth_truth_at):
    nodes, ev = fill_node_gaps(np.array([0.0, 1.0, 5.5, 6.0]), np.array([1, 2, 3]), 1.0)
    np.testing.assert_allclose(nodes, [0, 1, 1.9, 2.8, 3.7, 4.6, 5.5, 6.0])
    assert ev.tolist() == [1, 6, 7]
    stream, truth = synth(300.0, seed=25, speeds=False, accel_bias_mps2=(0.05, 0.03),
                          outage=(150.0, 30.0))
    fp, _ = forward_pass(stream, EkfConfig(), keep=True)
    inside = (fp.node_t_s > 150.5) & (fp.node_t_s < 179.5)
    assert inside.sum() >= 28 and np.diff(fp.node_t_s).max() <= 1.0 + 1e-9
    fwd = EkfBackend().run(stream)
    sm = EkfBackend(smooth=True).run(stream)
    mid = (sm.t_s > 160) & (sm.t_s < 170)
    e_sm = _err(sm, truth, synth_truth_at)[mid]
    e_fw = _err(fwd, truth, synth_truth_at)[(fwd.t_s > 160) & (fwd.t_s < 170)]
    print(f"outage middle: forward {e_fw.mean():.1f} m, smoothed {e_sm.mean():.1f} m")
    assert e_sm.mean() < 0.5 * e_fw.mean()


def test_integrity_config_is_checked():
    from agrinav.errors import ConfigError

    for bad in (dict(nis_windows=()), dict(nis_windows=(0, 3)), dict(reset_after_rejects=0),
                dict(nis_window_probability=1.0), dict(max_inflation=0.5),
                dict(wheel_scale_bounds=(1.1, 1.2)), dict(speed_scale_bounds=(0.0, 1.1))):
        with pytest.raises(ConfigError):
            replace(EkfConfig(), **bad)


def test_rts_keeps_an_after_outage_correction_inside_the_outage(synth, synth_truth_at,
                                                                monkeypatch):
    # no speed sensor, 0.15 m/s^2 of acceleration bias: the first fix after the 30 s outage
    # is ~90 m off. The forward pass's inflation is the outage's velocity noise in the RTS
    # priors: the correction bends the track inside the outage with the shape of a drift,
    # and does not leak through Table I's small noise into the minutes before it
    import agrinav_ekf.smoother as smoother

    stream, truth = synth(300.0, seed=22, speeds=False, accel_bias_mps2=(0.15, 0.05),
                          outage=(150.0, 30.0))
    fwd = EkfBackend().run(stream)
    ev = [e for e in fwd.events if e.kind is EventKind.INFLATION and 179.0 < e.t_s < 182.0]
    assert ev and "dead reckoning drifted" in ev[0].detail
    with_q = EkfBackend(smooth=True).run(stream)
    monkeypatch.setattr(smoother, "integrity_noise", lambda fp, core: ({}, fp.p_post))
    without = EkfBackend(smooth=True).run(stream)
    figs = {}
    for name, tr in (("forward", fwd), ("rts", with_q), ("rts without", without)):
        e = _err(tr, truth, synth_truth_at)
        figs[name] = (e[(tr.t_s > 100) & (tr.t_s < 148)].mean(),
                      e[(tr.t_s > 150) & (tr.t_s < 180)].max())
    print({k: f"before the outage mean {a:.1f} m, in it max {b:.1f} m" for k, (a, b)
           in figs.items()})
    assert figs["rts"][0] < 4.5 < 7.0 < figs["rts without"][0]  # 3.0 vs 8.4 m
    assert figs["rts"][1] < 12.0 < 15.0 < figs["rts without"][1]  # 10.4 vs 15.9 m
    assert figs["rts"][1] < 0.2 * figs["forward"][1]  # the forward drift: 86 m
