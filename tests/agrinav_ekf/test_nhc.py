"""The ``ekf-nhc`` tuning (issue 11.2): bias states, the non-holonomic and zero-velocity
constraints, the mounting-yaw state; their Jacobians against central differences and each
mechanism against a run that lacks it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agrinav.config import load_receiver
from agrinav.stream import GpsVelocityBlock, ImuBlock
from agrinav_ekf import EkfBackend, EkfConfig
from agrinav_ekf.core import EkfCore, InitialState
from agrinav_ekf.filter import forward_pass
from agrinav_ekf.model import (
    PSI,
    BiasIncrements,
    ColoredDiscretizer,
    ColoredNoise,
    StateLayout,
    bias_increments,
    cumulative_inputs,
    predict_mean,
    process_noise,
    segment_increments,
    transition,
)
from agrinav_ekf.standstill import standstill_at

NHC = EkfConfig.nhc_tuning()


def _numjac(fun, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.fixture(scope="module")
def bias_layout():
    return StateLayout(ColoredNoise.of(load_receiver("haicom-hi204e")), bias=True)


def _segment_with_bias(seed=3, k=40):
    rng = np.random.default_rng(seed)
    dt = np.full(k, 0.01) + rng.uniform(0, 0.004, k)
    acc = rng.normal(0, 0.6, (k, 3))
    yaw = rng.normal(0, 0.3, k)
    w, a, pa = cumulative_inputs(dt, acc, yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    s, e = np.array([0]), np.array([k])
    inc = segment_increments(w, a, pa, grid, s, e)
    bi = bias_increments(w, dt, grid, s, e)
    return dt, acc, yaw, inc, BiasIncrements(bi.mv[0], bi.mp[0])


def test_layout_puts_the_bias_states_after_the_papers(bias_layout):
    lay = bias_layout
    assert lay.n == lay.n_paper + 4 == 17
    assert (lay.ba, lay.bg, lay.my) == (slice(13, 15), 15, 16)
    assert StateLayout(lay.colored).n == 13 and StateLayout(lay.colored).ba is None


def test_bias_increments_are_a_unit_acceleration_through_the_same_sums():
    dt, _, yaw, inc, bias = _segment_with_bias()
    w, a, pa = cumulative_inputs(dt, np.tile([1.0, 0.0, 0.0], (dt.size, 1)), yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    unit = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    np.testing.assert_allclose(bias.mv, unit.dv_mps[0, :2], atol=1e-14)
    np.testing.assert_allclose(bias.mp, unit.dp_m[0, :2], atol=1e-14)


def test_a_constant_level_bias_is_taken_off_the_increments(bias_layout):
    # the same segment with the input biased by b and the state's bias b: the same mean
    dt, acc, yaw, inc, bias = _segment_with_bias()
    lay = bias_layout
    b = np.array([0.2, -0.1])
    w, a, pa = cumulative_inputs(dt, acc + [*b, 0.0], yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    biased = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    x0 = np.zeros(lay.n)
    x0[3:5], x0[6] = [2.0, 0.5], 0.7
    x1 = x0.copy()
    x1[lay.ba] = b
    t, dpsi = float(inc.t_s[0]), float(inc.dpsi_rad[0])
    phi = ColoredDiscretizer(lay.colored, exact=False)(t)
    clean = predict_mean(x0, t, dpsi, inc.dv_mps[0], inc.dp_m[0], phi[0], phi[1], lay, bias)
    corr = predict_mean(x1, t, dpsi, biased.dv_mps[0], biased.dp_m[0], phi[0], phi[1], lay,
                        bias)
    np.testing.assert_allclose(corr[:6], clean[:6], atol=1e-12)


def test_transition_with_bias_states_is_the_jacobian_of_the_mean(bias_layout):
    _, _, _, inc, bias = _segment_with_bias(5)
    lay = bias_layout
    t, dpsi, dv, dp = float(inc.t_s[0]), float(inc.dpsi_rad[0]), inc.dv_mps[0], inc.dp_m[0]
    phi_dx, phi_dy, _, _ = ColoredDiscretizer(lay.colored, exact=True)(t)
    rng = np.random.default_rng(9)
    x0 = rng.normal(size=lay.n)
    x0[lay.ba] = [0.15, -0.08]
    x0[lay.bg] = 0.02
    f = transition(x0, t, dv, dp, phi_dx, phi_dy, lay, bias)
    num = _numjac(lambda x: predict_mean(x, t, dpsi, dv, dp, phi_dx, phi_dy, lay, bias), x0)
    np.testing.assert_allclose(f, num, atol=1e-8)
    q = process_noise(f, t, np.ones(3), np.ones(3), 0.1, None, None,
                      StateLayout(None, bias=True), (4e-6, 4e-10))
    assert q[7, 7] == pytest.approx(4e-6 * t) and q[9, 9] == pytest.approx(4e-10 * t)


def _core(cfg, lay, x, p_diag):
    from agrinav.config import VehicleConfig

    return EkfCore(cfg, lay, VehicleConfig(gps_antenna_m=(0.0, 0.0, 0.0)),
                   InitialState(0.0, x, np.diag(p_diag), "test"))


def test_nhc_and_zupt_rows_against_central_differences():
    from agrinav_ekf.model import forward_speed_rows

    lay = StateLayout(None, bias=True)
    x = np.zeros(lay.n)
    x[3:6], x[6], x[lay.my] = [3.0, 1.0, 0.1], 0.4, 0.05
    core = _core(NHC, lay, x, np.full(lay.n, 0.01))
    seen = {}

    def grab(kind, resid, h, r_diag, gate, c0=0):
        seen[kind] = (np.asarray(resid), np.asarray(h), c0)
        return True

    core._apply = grab
    core.nhc(0.2, 0.03, -0.02)
    resid, h, c0 = seen["nhc"]

    def lateral(xx):
        z, _ = forward_speed_rows(xx[3], xx[4], xx[5], xx[6] + xx[lay.my], 0.03, -0.02)
        return np.array([z[1]])

    np.testing.assert_allclose(h, _numjac(lateral, x), atol=1e-8)
    assert resid[0] == pytest.approx(0.2 * NHC.nhc_axle_offset_m - lateral(x)[0])
    core.zupt(0.01)
    assert np.allclose(seen["zupt"][0], -x[3:6]) and seen["zupt"][2] == 3
    assert seen["zaru"][0][0] == pytest.approx(0.01) and seen["zaru"][2] == lay.bg


def test_nhc_waits_for_a_known_heading():
    lay = StateLayout(None, bias=True)
    x = np.zeros(lay.n)
    x[3] = 2.0
    core = _core(NHC, lay, x, np.r_[np.full(6, 1.0), np.radians(40.0) ** 2,
                                    np.full(lay.n - 7, 0.01)])
    # the velocity (sigma 1 m/s at 2 m/s) no better known: not its angular form either
    assert not core.nhc(0.0, 0.0, 0.0)
    assert core.counts.skipped["nhc while the heading and the velocity are unknown"] == 1


def test_standstill_from_imu_and_gps_speed():
    # 20 s parked, 20 s driving at 5 m/s, 20 s parked, then 10 s turning on the spot
    t = np.arange(0.0, 70.0, 0.01)
    rng = np.random.default_rng(4)
    moving = (t >= 20) & (t < 40)
    turning = t >= 60
    f = np.column_stack([rng.normal(0, 0.03, t.size) + np.where(moving, 0.5 * np.sin(t), 0),
                         rng.normal(0, 0.03, t.size), 9.81 + rng.normal(0, 0.03, t.size)])
    gyr = rng.normal(0, 0.002, (t.size, 3)) + np.where(moving, 0.05, 0.0)[:, None]
    yaw = np.where(turning, 0.3, 0.0) + rng.normal(0, 0.002, t.size)
    gyr[:, 2] += np.where(turning, 0.3, 0.0)
    z = np.zeros(t.size)
    imu = ImuBlock(t, f, gyr, z, z, f - [0, 0, 9.81], yaw)
    gt = np.arange(0.0, 70.0, 1.0)
    sp = np.where((gt >= 20) & (gt < 40), 5.0, 0.05)
    gv = GpsVelocityBlock(gt, sp, np.zeros(gt.size), np.column_stack([sp, 0 * sp]), 0.0)
    epochs = np.arange(2.0, 70.0, 0.5)
    still = standstill_at(epochs, imu, gv, None, None, load_receiver("generic"), 1.0, 0.3)
    truth = (epochs < 20) | ((epochs >= 41) & (epochs < 60))
    assert not np.any(still & ~truth)  # never "still" while driving or turning
    assert still[truth].mean() > 0.85


def _nhc_synth(synth, **kw):
    stream, truth = synth(300.0, seed=31, speeds=False, **kw)
    return stream, truth


def _err95(traj, truth, truth_at, t_from=40.0):
    pos, _ = truth_at(truth, traj.t_s)
    e = np.hypot(*(traj.pos_enu_m[:, :2] - pos[:, :2]).T)
    return float(np.percentile(e[traj.t_s > t_from], 95))


def test_the_tuning_learns_an_acceleration_bias_the_paper_cannot(synth, synth_truth_at):
    # no speed sensor, 0.17 m/s^2 forward (a degree of pitch) and 0.1 left: the bias
    # states take it, so an outage late in the run stays close
    stream, truth = _nhc_synth(synth, accel_bias_mps2=(0.17, 0.1), outage=(240.0, 30.0))
    fp, core = forward_pass(stream, NHC)
    lay = core.layout
    j = np.searchsorted(fp.node_t_s, 235.0)
    print(f"accel bias learned by t=235 s: {fp.x_post[j, lay.ba]} m/s^2")
    np.testing.assert_allclose(fp.x_post[j, lay.ba], [0.17, 0.1], atol=0.05)
    nhc = EkfBackend(config=NHC).run(stream)
    paper = EkfBackend().run(stream)
    pos_n, _ = synth_truth_at(truth, nhc.t_s)
    pos_p, _ = synth_truth_at(truth, paper.t_s)
    out_n = (nhc.t_s > 240) & (nhc.t_s < 270)
    out_p = (paper.t_s > 240) & (paper.t_s < 270)
    drift_n = np.hypot(*(nhc.pos_enu_m[out_n, :2] - pos_n[out_n, :2]).T).max()
    drift_p = np.hypot(*(paper.pos_enu_m[out_p, :2] - pos_p[out_p, :2]).T).max()
    print(f"30 s outage: max error {drift_n:.1f} m with the tuning, {drift_p:.1f} m paper")
    assert drift_n < 12.0 < 30.0 < drift_p


def test_nhc_holds_the_lateral_drift_in_an_outage(synth, synth_truth_at):
    stream, truth = _nhc_synth(synth, accel_bias_mps2=(0.0, 0.15), outage=(200.0, 30.0))
    on = EkfBackend(config=NHC).run(stream)
    off = EkfBackend(config=replace(NHC, nhc=False)).run(stream)
    e_on = _err95(on, truth, synth_truth_at, 200.0)
    e_off = _err95(off, truth, synth_truth_at, 200.0)
    print(f"95 % after 200 s (30 s outage): {e_on:.1f} m with NHC, {e_off:.1f} m without")
    assert e_on < 0.8 * e_off


def test_zupt_holds_a_parked_car(synth, synth_truth_at):
    # parked from 140 s for 20 s: the zero-velocity update keeps it there
    stream, truth = _nhc_synth(synth, accel_bias_mps2=(0.05, 0.05), park=(140.0, 20.0))
    on = EkfBackend(config=NHC).run(stream)
    off = EkfBackend(config=replace(NHC, zupt=False)).run(stream)
    fp, _ = forward_pass(stream, NHC)
    assert fp.counts.accepted.get("zupt", 0) > 20
    still = (on.t_s > 150.0) & (on.t_s < 158.0)
    sp_on = np.hypot(*on.vel_enu_mps[still, :2].T).max()
    sp_off = np.hypot(*off.vel_enu_mps[still, :2].T).max()
    print(f"speed while parked: {sp_on:.3f} m/s with ZUPT, {sp_off:.3f} m/s without")
    assert sp_on < 0.05 < sp_off


def test_mounting_yaw_state_finds_a_misaligned_imu(synth):
    # the IMU turned 4 deg against the vehicle: heading and course disagree by 4 deg, and
    # the lateral constraint would drag the track; the mounting-yaw state takes the angle
    stream, _ = _nhc_synth(synth, accel_bias_mps2=(0.0, 0.0))
    a = np.radians(4.0)
    imu = stream.imu
    c, s = np.cos(a), np.sin(a)
    acc = imu.accel_level_mps2.copy()
    acc[:, 0], acc[:, 1] = c * acc[:, 0] + s * acc[:, 1], -s * acc[:, 0] + c * acc[:, 1]
    mis = replace(stream, imu=replace(imu, accel_level_mps2=acc))
    # the IMU's axes 4 deg left of the vehicle's: its yaw rate is the same, its
    # acceleration turned; the state psi follows the IMU, psi + mount_yaw the vehicle, so
    # the mounting yaw is -4 deg
    fp, core = forward_pass(mis, NHC)
    j = np.searchsorted(fp.node_t_s, 280.0)
    print(f"mounting yaw learned: {np.degrees(fp.x_post[j, core.layout.my]):.2f} deg")
    assert np.degrees(fp.x_post[j, core.layout.my]) == pytest.approx(-4.0, abs=1.0)


def _velocity_nis(cfg, course_err_rad, speed_mps=15.0):
    """NIS of GPS velocities whose course is off by ``course_err_rad`` (rad, each one)
    against a core that holds the true velocity, at the same covariance each time."""
    lay = StateLayout(None, bias=True)
    x = np.zeros(lay.n)
    x[3] = speed_mps
    core = _core(cfg, lay, x, np.r_[np.full(6, 0.01), np.radians(1.0) ** 2,
                                    np.full(lay.n - 7, 1e-4)])
    core.set_course_sigma(load_receiver("generic").course_sigma_deg)
    x0, p0 = core.x.copy(), core.p.copy()
    nis = []
    for e in course_err_rad:
        core.x, core.p = x0.copy(), p0.copy()
        vel = speed_mps * np.array([np.cos(e), np.sin(e)])
        core.gps_velocity(vel, speed_mps, float(e), np.zeros(2), 0.0)
        nis.append(core.last_nis)
    return float(np.mean(nis))


def test_gps_velocity_across_the_track_carries_the_course_noise():
    # a receiver's 2 deg course noise is 0.5 m/s across a 15 m/s car's track: with it in
    # R the cross-track residual is within its sigma (NIS about 0.7 on that one degree of
    # freedom); Table II's isotropic 0.3 m/s makes it 2.7, a filter gone wrong to the
    # integrity checks, which then inflate the covariance
    err = np.random.default_rng(5).normal(0.0, np.radians(2.0), 200)
    cfg = replace(NHC, use_gps_course=False, integrity=False)  # the velocity's NIS alone
    with_noise = _velocity_nis(cfg, err)
    without = _velocity_nis(replace(cfg, gps_velocity_course_noise=False), err)
    print(f"mean GPS velocity NIS at 15 m/s: {with_noise:.2f} with the course noise, "
          f"{without:.2f} without")
    assert with_noise < 1.0 < 2.0 < without


def test_without_a_course_the_velocitys_direction_tells_an_unknown_heading():
    # a slow rover with a receiver without velocity: its velocity (from the fixes) is
    # known, its heading 60 deg off and unknown (sigma 40 deg); the lateral row waits
    # for a known heading, so it stays off; the angular form turns it to the velocity's
    # course, wrapped, without the linearization's error at 60 deg
    lay = StateLayout(None, bias=True)

    def heading_after(cfg):
        x = np.zeros(lay.n)
        x[3], x[PSI] = 0.4, np.radians(60.0)
        core = _core(cfg, lay, x, np.r_[np.full(3, 1.0), np.full(3, 0.003),
                                        np.radians(40.0) ** 2, np.full(lay.n - 7, 1e-6)])
        for _ in range(50):
            core.nhc(0.0, 0.0, 0.0)
        return np.degrees(core.x[PSI] + core.x[lay.my]), core.counts

    on, counts = heading_after(NHC)
    off, counts_off = heading_after(replace(NHC, nhc_course_when_unknown=False))
    print(f"vehicle heading after 5 s: {on:.1f} deg with the angular form, {off:.1f} deg "
          "without (truth 0)")
    assert counts.accepted.get("nhc_course", 0) > 0
    assert abs(on) < 10.0 and off == pytest.approx(60.0)
    assert counts_off.skipped["nhc while the heading is unknown"] == 50
