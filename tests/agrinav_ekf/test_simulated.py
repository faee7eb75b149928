"""The EKF on simulated runs (agrinav.sim through the real front end): consistency of its
covariance with the error against truth, the colored-noise states' value, outage bridging
and the RTS pass."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from agrinav_ekf import EkfBackend, EkfConfig
from compare import metrics as m

# Tuning fitted to the simulator's sensors, used where a test judges the model rather than
# the paper's hand-tuned numbers: the simulated accelerometer keeps a bias of about
# 0.05 m/s^2 after the front end (the paper's model has no state for it), which Table I's
# 0.03 m/s per sqrt(s) velocity noise turns into a 2-3 deg sideways velocity; and the
# simulated wheel slips 2-10 % (over-reads by about 5 %) while the radar is good to a few
# cm/s, the reverse of Table II's trust (wheel 0.25, radar 0.5 m/s).
SIM_TUNED = {"q_vel_mps": (0.2, 0.2, 0.05), "r_wheel_mps": 1.0, "r_radar_mps": 0.1}


def _lever_free_gps(case):
    """Raw GPS at the tractor origin (lever arm removed with the true heading): the
    'cheap GPS' track the relative path is built from."""
    g = case.stream.gps_pos
    _, psi = case.truth_at(g.t_s)
    lev = np.asarray(case.stream.vehicle.gps_antenna_m)
    off = np.column_stack([np.cos(psi) * lev[0] - np.sin(psi) * lev[1],
                           np.sin(psi) * lev[0] + np.cos(psi) * lev[1]])
    return g.t_s, g.pos_enu_m[:, :2] - off


@pytest.mark.slow
def test_nees_inside_its_95_percent_band(sim):
    """Position NEES, formed as ``e^T (P_EN + sigma_b^2 I)^-1 e`` with ``e`` the horizontal
    error against truth and ``sigma_b`` the receiver model's per-run bias sigma (a constant
    offset no filter can observe: it is not in the model, so it is added to the filter's
    covariance rather than hidden). Sampled every 120 s (about twice the slowest GPS error
    pole, so roughly independent) after a 60 s start-up, over four seeds; the mean over the
    N samples must lie in the two-sided 95 % band of chi2(2N)/N. Tuning: SIM_TUNED (with
    the paper's Table I the velocity noise is too small for the simulated accelerometer
    bias and the NEES is too large in turns)."""
    samples = []
    for seed in (1, 2, 3, 4):
        case = sim(duration_s=540.0, seed=seed)
        traj = EkfBackend(config=EkfConfig(**SIM_TUNED)).run(case.stream)
        sb2 = case.stream.receiver.bias_sigma_m ** 2
        t_k = np.arange(60.0, traj.t_s[-1], 120.0)
        i = np.searchsorted(traj.t_s, t_k)
        pos, _ = case.truth_at(traj.t_s[i])
        e = traj.pos_enu_m[i, :2] - pos[:, :2]
        var = traj.sigma_en_m[i] ** 2 + sb2
        samples.extend((e ** 2 / var).sum(axis=1).tolist())
    n = len(samples)
    mean = float(np.mean(samples))
    lo, hi = chi2.ppf(0.025, 2 * n) / n, chi2.ppf(0.975, 2 * n) / n
    print(f"NEES mean {mean:.2f} over {n} samples, 95% band [{lo:.2f}, {hi:.2f}]")
    assert lo <= mean <= hi


@pytest.mark.slow
def test_colored_noise_states_improve_relative_cep95(sim):
    case = sim(duration_s=900.0, seed=7)
    gt, gps = _lever_free_gps(case)
    path = m.relative_path(case.truth_t_s, case.truth_pos_enu_m[:, :2], gt, gps,
                           sigma_s=m.DEFAULT_SIGMA_S)
    scores = {}
    for colored in (True, False):
        traj = EkfBackend(config=EkfConfig(colored_noise=colored, **SIM_TUNED)).run(
            case.stream)
        rel = m.relative_errors(traj.t_s, traj.pos_enu_m[:, :2], path)
        ab = m.absolute_errors(traj.t_s, traj.pos_enu_m[:, :2], case.truth_t_s,
                               case.truth_pos_enu_m[:, :2])
        scores[colored] = (m.cep95_m(rel.err_enu_m[rel.valid, :2]),
                           m.cep95_m(ab.err_enu_m[ab.valid, :2]))
    grel = m.relative_errors(gt, gps, path)
    g95 = m.cep95_m(grel.err_enu_m[grel.valid, :2])
    print(f"relative CEP95 (sigma {m.DEFAULT_SIGMA_S:g} s): GPS {g95:.2f} m, colored "
          f"{scores[True][0]:.2f} m, white {scores[False][0]:.2f} m; absolute: colored "
          f"{scores[True][1]:.2f} m, white {scores[False][1]:.2f} m")
    assert scores[True][0] < 0.9 * scores[False][0]
    assert scores[True][0] < g95


@pytest.mark.slow
def test_sixty_second_outage_is_bridged(sim):
    case = sim(duration_s=300.0, seed=3, outages=((150.0, 60.0),))
    traj = EkfBackend().run(case.stream)
    inside = (traj.t_s >= 150.0) & (traj.t_s < 210.0)
    # estimates continue through the outage at the output rate, flagged dead reckoning
    assert np.all(np.diff(traj.t_s[inside]) < 0.11)
    assert traj.dead_reckoning[inside][-1] and not traj.dead_reckoning[traj.t_s < 140].any()
    pos, _ = case.truth_at(traj.t_s)
    err = np.hypot(*(traj.pos_enu_m[:, :2] - pos[:, :2]).T)
    j0 = np.searchsorted(traj.t_s, 150.0)
    j1 = np.flatnonzero(inside)[-1]
    drift = err[j1] - err[j0]
    print(f"60 s outage: horizontal error {err[j0]:.2f} m at its start, {err[j1]:.2f} m at "
          f"its end (drift {drift:.2f} m over {traj.t_s[j1] - traj.t_s[j0]:.0f} s)")
    # the filter's sigma grows through the outage and says so
    assert traj.sigma_en_m[j1].max() > traj.sigma_en_m[j0].max()
    # the drift depends on the run's accelerometer and gyro errors: judged over three
    # drives (one lucky seed once passed a front end that drifted 70-130 m on others)
    ends = [err[j1]]
    for seed in (1, 5):
        c = sim(duration_s=300.0, seed=seed, outages=((150.0, 60.0),))
        tr = EkfBackend().run(c.stream)
        p, _ = c.truth_at(tr.t_s)
        k = np.searchsorted(tr.t_s, 209.9)
        ends.append(float(np.hypot(*(tr.pos_enu_m[k, :2] - p[k, :2]))))
    print(f"60 s outage, end errors over seeds 3, 1, 5: {np.round(ends, 1)} m")
    assert np.mean(ends) < 25.0 and max(ends) < 40.0


def test_rts_pass_reduces_error(sim):
    case = sim(duration_s=300.0, seed=3, outages=((150.0, 60.0),))
    errs = {}
    for smooth in (False, True):
        traj = EkfBackend(smooth=smooth).run(case.stream)
        assert traj.name == ("ekf-smooth" if smooth else "ekf")
        pos, psi = case.truth_at(traj.t_s)
        errs[smooth] = np.hypot(*(traj.pos_enu_m[:, :2] - pos[:, :2]).T)
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in errs.items()}
    print(f"RMS horizontal error: filter {rms[False]:.2f} m, RTS {rms[True]:.2f} m")
    assert rms[True] < rms[False]
    out = (case.truth_t_s >= 150) & (case.truth_t_s < 210)
    assert out.any()


def test_parked_start_with_unknown_heading(sim):
    """A parked receiver never gives a heading: after init_max_wait_s the filter starts with
    an unknown heading and still estimates the position."""
    case = sim(scenario="stationary", duration_s=120.0, seed=2)
    b = EkfBackend()
    traj = b.run(case.stream)
    pos, _ = case.truth_at(traj.t_s)
    err = np.hypot(*(traj.pos_enu_m[:, :2] - pos[:, :2]).T)
    assert traj.t_s[0] <= 35.0 and len(traj) > 800
    assert np.all(np.isfinite(traj.pos_enu_m)) and np.quantile(err, 0.95) < 12.0


def test_unknown_start_heading_is_found_once_moving(sim):
    from agrinav_ekf.filter import forward_pass

    case = sim(duration_s=300.0, seed=3, outages=((150.0, 60.0),))
    cfg = EkfConfig(init_max_wait_s=0.0, init_parked_speed_mps=10.0)
    fp, _ = forward_pass(case.stream, cfg)
    assert fp.init.heading_source == "unknown"
    traj = EkfBackend(config=cfg).run(case.stream)
    _, psi = case.truth_at(traj.t_s)
    herr = np.abs((traj.heading_rad - psi + np.pi) % (2 * np.pi) - np.pi)
    later = traj.t_s > traj.t_s[0] + 60.0
    assert np.quantile(herr[later & (traj.t_s < 150)], 0.9) < np.radians(10.0)
