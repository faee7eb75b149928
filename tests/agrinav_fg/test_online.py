"""The online fixed-lag smoother and the batch pass on synthetic drives with exact truth:
accuracy, a 60 s GPS outage, GPS-only and no-speed runs, bad records, solver resets, the
smoother window and start-up."""

from __future__ import annotations

import math
from dataclasses import replace

import gtsam
import numpy as np
import pytest

from agrinav.backend import StreamSetup
from agrinav.stream import HeadingBlock, ImuRecord, SpeedRecord, SpeedSource
from agrinav_fg import FgBackend, FgConfig, FgStreaming


def _errors(traj, drive):
    truth = np.column_stack([np.interp(traj.t_s, drive.t_s, drive.origin_enu_m[:, i])
                             for i in range(2)])
    pos = np.hypot(*(traj.pos_enu_m[:, :2] - truth).T)
    hd = np.interp(traj.t_s, drive.t_s, np.unwrap(drive.heading_rad))
    head = np.abs((traj.heading_rad - hd + np.pi) % (2 * np.pi) - np.pi)
    return pos, head


def _gps95(drive) -> float:
    return float(np.percentile(np.hypot(*drive.gps_error_en_m.T), 95))


@pytest.fixture(scope="module")
def online(drive_120):
    return FgBackend().run(drive_120.stream)


def test_online_beats_raw_gps_and_reports_every_keyframe(drive_120, online):
    pos, head = _errors(online, drive_120)
    # keyframes at the configured rate over 120 s (start-up waits for a heading from GPS
    # displacement)
    rate_hz = FgConfig().keyframe_rate_hz
    assert 0.93 * 120 * rate_hz <= len(online) <= 120 * rate_hz
    np.testing.assert_allclose(np.diff(online.t_s), 1.0 / rate_hz, atol=1e-6)
    assert np.percentile(pos, 95) < 0.85 * _gps95(drive_120)
    assert np.rad2deg(np.percentile(head[10:], 95)) < 3.0
    assert np.all(np.isfinite(online.sigma_en_m)) and np.all(online.sigma_en_m > 0)
    assert not online.dead_reckoning.any()


def test_batch_smoothing_improves_on_online(drive_120, online):
    be = FgBackend(batch=True)
    batch = be.run(drive_120.stream)
    assert be.name == "fg-batch" and be.report.batch_iterations >= 1
    np.testing.assert_allclose(batch.t_s, online.t_s)
    pos_b, head_b = _errors(batch, drive_120)
    pos_o, head_o = _errors(online, drive_120)
    assert np.percentile(head_b[10:], 95) < np.percentile(head_o[10:], 95)
    assert np.percentile(pos_b, 95) < np.percentile(pos_o, 95)
    assert be.report.batch_error_after < be.report.batch_error_before


def test_sixty_second_outage_is_bridged(make_drive):
    d = make_drive(125.0, seed=2, outage=(40.0, 100.0))
    tr = FgBackend().run(d.stream)
    pos, _ = _errors(tr, d)
    out = (tr.t_s > 41.0) & (tr.t_s < 100.0)
    # keyframes go on at the configured rate through the outage, flagged as dead reckoning
    assert out.sum() >= FgConfig().keyframe_rate_hz * 58 - 1
    assert tr.dead_reckoning[(tr.t_s > 44.0) & (tr.t_s < 100.0)].all()
    assert not tr.dead_reckoning[tr.t_s < 39.0].any()
    # drift over the 60 s: measured 2.5-3 m at the end of the outage (IMU + speeds + NHC)
    assert pos[out].max() < 6.0
    assert pos[tr.t_s > 110.0].max() < 1.2 * _gps95(d)


def test_gps_only_run_uses_constant_velocity_model(make_drive):
    d = make_drive(60.0, seed=3, imu=False, speeds=False)
    eng = FgStreaming(StreamSetup.of(d.stream))
    returned = [e for r in d.stream.records() if (e := eng.push(r)) is not None]
    # one push may complete two keyframes (no IMU between fixes): all are kept
    assert not eng.imu_mode and len(returned) >= 55
    assert len(eng.estimates) > 55 * FgConfig().keyframe_rate_hz
    assert eng.counts.get("keyframe intervals without IMU (constant-velocity model)", 0) == 0
    tr = FgBackend().run(d.stream)
    pos, head = _errors(tr, d)
    assert np.percentile(pos, 95) < _gps95(d)
    # heading from the velocity direction (NHC) only
    assert np.rad2deg(np.percentile(head[20:], 95)) < 20.0


def test_imu_and_gps_without_speeds(make_drive):
    d = make_drive(60.0, seed=4, speeds=False)
    eng = FgStreaming(StreamSetup.of(d.stream))
    for r in d.stream.records():
        eng.push(r)
    assert eng.imu_mode and "keyframe intervals without IMU (constant-velocity model)" \
        not in eng.counts
    tr = FgBackend().run(d.stream)
    pos, head = _errors(tr, d)
    assert np.percentile(pos, 95) < _gps95(d)
    assert np.rad2deg(np.percentile(head[10:], 95)) < 3.0


def test_unflagged_radar_outliers_are_downweighted(make_drive):
    clean = make_drive(60.0, seed=5)
    spiky = make_drive(60.0, seed=5, radar_outliers=30)
    p_clean, _ = _errors(FgBackend().run(clean.stream), clean)
    p_spiky, _ = _errors(FgBackend().run(spiky.stream), spiky)
    assert np.percentile(p_spiky, 95) < np.percentile(p_clean, 95) + 0.5


def test_bad_records_are_counted_not_fatal(drive_120):
    eng = FgStreaming(StreamSetup.of(drive_120.stream))
    recs = list(drive_120.stream.records())[:3000]
    n_est = 0
    for k, r in enumerate(recs):
        if k == 1500:
            eng.push(ImuRecord(r.t_s, np.array([np.nan, 0.0, 9.8]), np.zeros(3), 0.0, 0.0,
                               np.zeros(3), 0.0))
            eng.push(SpeedRecord(r.t_s - 5.0, 2.0, True, SpeedSource.WHEEL))
            eng.push(SpeedRecord(r.t_s, 9.0, False, SpeedSource.RADAR))
        n_est += eng.push(r) is not None
    assert eng.counts["ImuRecord: non-finite values skipped"] == 1
    assert eng.counts["time going backwards skipped"] == 1
    assert eng.counts["radar speeds flagged as outliers skipped"] == 1
    assert n_est > 18 * FgConfig().keyframe_rate_hz  # keyframes after the bad records
    assert eng.latest() is not None and eng.resets == 0


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [1.0, 2.0])
def test_solver_exception_resets_and_recovers(drive_120, rate_hz):
    cfg = FgConfig(keyframe_rate_hz=rate_hz)
    eng = FgStreaming(StreamSetup.of(drive_120.stream), config=cfg)
    recs = list(drive_120.stream.records())
    for r in recs[:4000]:
        eng.push(r)
    real = type(eng._solver._smoother)

    class Failing:
        """A smoother whose next update throws like GTSAM's IndeterminantLinearSystem."""

        def __init__(self, inner):
            self.inner = inner

        def update(self, *a, **k):
            raise RuntimeError("Indeterminant linear system detected near x42")

        def __getattr__(self, name):
            return getattr(self.inner, name)

    eng._solver._smoother = Failing(eng._solver._smoother)
    n_before = len(eng.estimates)
    # the rest of the drive (90 s): the restarted chain's first keys are marginalized
    # several times over (lag 10 s + step 5 s) without another reset
    for r in recs[4000:]:
        eng.push(r)
    assert eng.resets == 1 and eng.counts["smoother resets"] == 1
    from agrinav.trajectory import EventKind
    assert [e.kind for e in eng.events] == [EventKind.SOLVER_RESET]
    assert "restarted from the last good state" in eng.events[0].detail
    assert isinstance(eng._solver._smoother, real)
    assert len(eng.estimates) > n_before + 80 * rate_hz
    t = np.array([e.t_s for e in eng.estimates])
    assert np.all(np.diff(t) > 0)
    last = eng.latest()
    k = np.searchsorted(drive_120.t_s, last.t_s)
    assert np.hypot(*(last.pos_enu_m[:2] - drive_120.origin_enu_m[k, :2])) < 8.0


def test_window_keys_and_timestamps_stay_consistent(drive_120):
    cfg = FgConfig(lag_s=3.0, marginalize_step_s=1.0)
    eng = FgStreaming(StreamSetup.of(drive_120.stream), config=cfg)
    for r in list(drive_120.stream.records())[:9000]:
        eng.push(r)
    est = eng._solver._smoother.calculateEstimate()
    stamps = eng._solver._smoother.timestamps()
    keys = set(est.keys())
    # every key (pose, velocity, bias, colored, speed scales) stamped
    assert keys == set(stamps.keys())
    newest = max(stamps.values())
    assert min(stamps.values()) >= newest - cfg.lag_s - cfg.marginalize_step_s - 1e-9
    chars = {chr(gtsam.Symbol(k).chr()) for k in keys}
    assert chars == {"x", "v", "b", "c", "s"}
    assert len(keys) <= 5 * (cfg.lag_s + cfg.marginalize_step_s + 1.0) * cfg.keyframe_rate_hz


def test_start_up_heading_from_magnetometer(make_drive):
    d = make_drive(20.0, seed=6)
    t = d.t_s[::10]
    mag = HeadingBlock(t, np.interp(t, d.t_s, d.heading_rad) + 0.02, np.ones(t.size, bool))
    s = replace(d.stream, mag_heading=mag)
    eng = FgStreaming(StreamSetup.of(s))
    for r in s.records():
        eng.push(r)
    # the second fix starts the graph (the first comes before the first heading record):
    # no waiting for a heading from motion
    assert eng.counts.get("GPS fixes before the heading was known (start-up) skipped", 0) <= 1
    assert eng.estimates[0].t_s <= 1.0
    assert abs(eng.estimates[0].heading_rad - d.heading_rad[0]) < 0.3


def test_parked_run_gives_a_stationary_solution_with_the_heading_unknown(make_drive):
    # parked, no magnetometer, no GPS course: was EstimationError "needs a heading"
    d = make_drive(40.0, seed=7, speed_mps=0.0, radius_m=1e9)
    s = replace(d.stream, gps_vel=None)
    tr = FgBackend().run(s)
    cfg = FgConfig()
    assert len(tr) >= 40 - cfg.unknown_heading_start_s - 2
    assert tr.t_s[0] >= cfg.unknown_heading_start_s - 1e-6
    assert np.all(np.isnan(tr.heading_rad))  # unknown is reported, not guessed
    pos, _ = _errors(tr, d)
    assert np.percentile(pos, 95) < 1.2 * _gps95(d)
    # zero velocity at standstill: 0.04 m/s (0.32 with only the speed and lateral rows)
    assert np.percentile(np.hypot(*tr.vel_enu_mps[:, :2].T), 95) < 0.1


def test_no_estimate_without_fixes_raises_and_says_so_online(make_drive):
    from agrinav.errors import EstimationError
    from agrinav.trajectory import EventKind

    d = make_drive(40.0, seed=7)
    g = d.stream.gps_pos
    s = replace(d.stream, gps_pos=replace(g, fix_quality=np.zeros_like(g.fix_quality)))
    with pytest.raises(EstimationError, match="usable GPS fixes"):
        FgBackend().run(s)
    eng = FgStreaming(StreamSetup.of(s))
    for r in s.records():
        eng.push(r)
    assert not eng.estimates
    kinds = [e.kind for e in eng.events]
    assert kinds == [EventKind.GAVE_UP]
    assert "no estimate for 30 s" in eng.events[0].detail


def test_receiver_jump_is_a_divergence_restarted_from_the_receiver(make_drive):
    from agrinav.trajectory import EventKind

    d = make_drive(110.0, seed=9)
    g = d.stream.gps_pos
    pos = g.pos_enu_m.copy()
    jump = g.t_s >= 40.0
    pos[jump, 0] += 40.0  # the receiver jumps 40 m and stays (a new solution)
    s = replace(d.stream, gps_pos=replace(g, pos_enu_m=pos))
    truth_shift = np.where(jump, 40.0, 0.0)

    def off_fixes(tr):
        fx = np.interp(tr.t_s, g.t_s, pos[:, 0]) - np.interp(tr.t_s, g.t_s, g.pos_enu_m[:, 0])
        k = np.searchsorted(d.t_s, tr.t_s)
        return np.abs(tr.pos_enu_m[:, 0] - d.origin_enu_m[k, 0] - fx), fx

    tr = FgBackend().run(s)
    ev = [e for e in tr.events if e.kind is EventKind.RESET]
    assert len(ev) == 1 and 40.0 < ev[0].t_s < 40.0 + 2 * FgConfig().divergence_s + 3
    assert "restarted from the receiver" in ev[0].detail
    err, _ = off_fixes(tr)
    late = tr.t_s > 75.0
    assert np.percentile(err[late], 95) < 5.0  # on the receiver's new solution
    # without the monitor the smoother sits between the dead reckoning and the fixes
    off = FgBackend(config=FgConfig(divergence_check=False)).run(s)
    assert not off.events
    err_off, _ = off_fixes(off)
    assert np.percentile(err_off[off.t_s > 75.0], 95) > 2 * np.percentile(err[late], 95)
    assert truth_shift.any()


def test_config_is_validated(make_drive):
    from agrinav.errors import ConfigError

    with pytest.raises(ConfigError):
        FgConfig(keyframe_rate_hz=0.0)
    with pytest.raises(ConfigError):
        FgConfig(lag_s=0.4)
    with pytest.raises(ConfigError):
        FgConfig(wheel_sigma_mps=math.nan)
    assert FgStreaming(StreamSetup.of(make_drive(5.0).stream), lag_s=4.0).cfg.lag_s == 4.0


def test_marginal_sigma_at_most_every_sigma_period(make_drive):
    d = make_drive(40.0, seed=8)
    every = FgBackend(config=FgConfig(sigma_period_s=0.0)).run(d.stream)
    sparse = FgBackend(config=FgConfig(sigma_period_s=5.0)).run(d.stream)
    np.testing.assert_allclose(sparse.t_s, every.t_s)
    np.testing.assert_allclose(sparse.pos_enu_m, every.pos_enu_m)  # a query, not a change
    assert np.all(np.isfinite(sparse.sigma_en_m)) and np.all(sparse.sigma_en_m > 0)
    # a new marginal at most every 5 s, the keyframes in between carry the last one
    fresh = np.flatnonzero(np.any(np.diff(sparse.sigma_en_m, axis=0) != 0.0, axis=1)) + 1
    fresh = np.concatenate([[0], fresh])
    assert np.all(np.diff(sparse.t_s[fresh]) >= 5.0 - 1e-6)
    assert len(fresh) >= (sparse.t_s[-1] - sparse.t_s[0]) / 6.0
    # where it is computed it is the keyframe's own marginal
    np.testing.assert_allclose(sparse.sigma_en_m[fresh], every.sigma_en_m[fresh], rtol=1e-6)
    # ... and every keyframe computes one with period 0 (the estimate is uncertain at start)
    assert np.all(np.any(np.diff(every.sigma_en_m[:10], axis=0) != 0.0, axis=1))


def test_wheel_slip_learned_by_the_speed_scale_states(drive_120):
    # the circle drive's wheel reads 2 % high, its radar is exact: the wheel factor goes to
    # 1/1.02, the radar's stays at 1
    eng = FgStreaming(StreamSetup.of(drive_120.stream))
    for r in drive_120.stream.records():
        eng.push(r)
    eng.finish()
    wheel, radar = eng._last.speed_scale
    assert wheel == pytest.approx(1.0 / 1.02, abs=0.005)
    assert radar == pytest.approx(1.0, abs=0.005)


def test_ten_hz_receiver_with_imu_is_thinned_not_reset(make_drive):
    # a 10 Hz receiver without course delay (a u-blox): every fix a keyframe made 0.1 s IMU
    # factors that ISAM2 could not factor, a reset at every update and a runaway track
    d = make_drive(60.0, seed=8, gps_rate_hz=10.0, course_delay_s=0.0)
    eng = FgStreaming(StreamSetup.of(d.stream))
    for r in d.stream.records():
        eng.push(r)
    eng.finish()
    assert eng.resets == 0
    assert eng.counts["GPS fixes thinned to the keyframe rate (not independent)"] > 400
    tr = FgBackend().run(d.stream)
    assert np.all(np.diff(tr.t_s) > 0.5 / FgConfig().keyframe_rate_hz)
    pos, _ = _errors(tr, d)
    assert np.percentile(pos, 95) < _gps95(d)


def test_a_runaway_speed_scale_is_bounded_by_a_restart(make_drive):
    from agrinav.trajectory import EventKind

    # the wheel reads 1.6x from 30 s on (a wrong tyre, a broken sensor): the wheel-slip
    # state runs away with it; past 1 +- 0.3 it is a failure, restarted with the scales at 1
    d = make_drive(90.0, seed=10)
    w = d.stream.wheel
    v = np.where(w.t_s >= 30.0, 1.6 * w.speed_mps, w.speed_mps)
    s = replace(d.stream, wheel=replace(w, speed_mps=v))
    eng = FgStreaming(StreamSetup.of(s))
    for r in s.records():
        eng.push(r)
    resets = [e for e in eng.events if e.kind is EventKind.RESET]
    assert resets and "speed-scale states" in resets[0].detail and resets[0].t_s > 30.0
    off = FgStreaming(StreamSetup.of(s), config=FgConfig(divergence_check=False))
    for r in s.records():
        off.push(r)
    assert not off.events


def _jittered_20hz_drive(make_drive, seed: int):
    # a 20 Hz receiver whose epochs jitter by +-0.02 s, no speed sensor and no velocity
    # (the canada rover's own receiver)
    d = make_drive(60.0, seed=seed, speed_mps=1.0, speeds=False, gps_rate_hz=20.0)
    g = d.stream.gps_pos
    rng = np.random.default_rng(seed)
    t = g.t_s + rng.uniform(-0.02, 0.02, g.t_s.size)
    t[0] = g.t_s[0]
    return d, replace(d.stream, gps_pos=replace(g, t_s=t), gps_vel=None)


def test_a_jittering_fast_receiver_attaches_its_fix_to_the_keyframe_just_before(make_drive):
    # the thinned fix came a few hundredths after a scheduled keyframe: a keyframe of its own
    # made an IMU interval of that length and ISAM2 threw at every few updates
    d, s = _jittered_20hz_drive(make_drive, seed=12)
    runs = {}
    for attach_s in (0.0, FgConfig().fix_attach_s):
        eng = FgStreaming(StreamSetup.of(s), config=FgConfig(fix_attach_s=attach_s))
        for r in s.records():
            eng.push(r)
        eng.finish()
        runs[attach_s] = eng
    old, new = runs.values()
    assert old.resets > 0
    assert new.resets == 0 and not new.events
    assert new.counts["GPS fixes attached to the keyframe just before them (time-corrected)"] > 5
    est = new.estimates
    assert np.all(np.diff([e.t_s for e in est]) > 0.5 / FgConfig().keyframe_rate_hz)
    tr = FgBackend().run(s)
    pos, _ = _errors(tr, d)
    assert np.percentile(pos[tr.t_s > 15.0], 95) < _gps95(d)


def test_a_slow_start_takes_its_heading_from_ten_seconds_of_fast_fixes(make_drive):
    # 0.5 m/s, 20 Hz fixes, no velocity: the last 64 fixes (3.2 s, 1.6 m) never showed the
    # 3 m of displacement, and the rover started with its heading unknown (fixes 5 cm from
    # the truth: a precise receiver, so that no noise fakes the displacement)
    from agrinav.frames import origin_to_point

    d = make_drive(40.0, seed=13, speed_mps=0.5, speeds=False, gps_rate_hz=20.0)
    g = d.stream.gps_pos
    k = np.searchsorted(d.t_s, g.t_s - 1e-9)
    zero = np.zeros(k.size)
    pos = origin_to_point(d.origin_enu_m[k], zero, zero, d.heading_rad[k],
                          np.asarray(d.stream.vehicle.gps_antenna_m))
    pos[:, :2] += np.random.default_rng(13).normal(0.0, 0.05, (k.size, 2))
    s = replace(d.stream, gps_pos=replace(g, pos_enu_m=pos), gps_vel=None)
    eng = FgStreaming(StreamSetup.of(s))
    for r in s.records():
        eng.push(r)
    assert "starts with the heading unknown (no motion, no magnetometer)" not in eng.counts
    first = eng.estimates[0]
    assert first.t_s < 10.0 and math.isfinite(first.heading_rad)
    _, head = _errors(FgBackend().run(s), d)
    assert np.degrees(np.max(head)) < 30.0
