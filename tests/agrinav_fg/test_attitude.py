"""The front end's roll/pitch without a speed sensor (FgConfig ``attitude_needs_speed``).

Without a speed sensor the front end's attitude filter levels on the specific force
uncompensated, so its pitch is off by about a/g while the vehicle accelerates. A car
accelerating through a GPS outage must not take that acceleration for gravity."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agrinav.config import VehicleConfig, load_receiver
from agrinav.preprocess.attitude import AttitudeFilterDesign, estimate_roll_pitch
from agrinav.preprocess.settings import PreprocessSettings
from agrinav.stream import GpsPositionBlock, GpsVelocityBlock, ImuBlock, MeasurementStream
from agrinav_fg import FgBackend
from agrinav_fg.config import FgConfig

G_MPS2 = 9.80665
OUTAGE_S = (40.0, 60.0)
ACCEL_S = (32.0, 52.0)  # the car speeds up from 8 s before the outage


def _accelerating_car(seed: int = 3) -> tuple[MeasurementStream, np.ndarray, np.ndarray]:
    """East at 5 m/s, then 0.6 m/s^2 from 32 s to 52 s (the GPS out 40-60 s), level road,
    exact IMU with white noise, generic receiver (white fixes), no speed sensor; roll and
    pitch from the front end's filter fed the uncompensated specific force."""
    rng = np.random.default_rng(seed)
    veh = replace(VehicleConfig(), imu_lever_arm_m=(0.0, 0.0, 0.0), gps_antenna_m=(0.0, 0.0, 0.0))
    rec = load_receiver("generic")
    dt = 0.01
    t = np.round(np.arange(0.0, 90.0, dt), 6)
    acc_fwd = np.where((t >= ACCEL_S[0]) & (t < ACCEL_S[1]), 0.6, 0.0)
    speed = 5.0 + np.cumsum(acc_fwd) * dt
    east = 400_000.0 + np.cumsum(speed) * dt
    n = t.size
    f_body = np.column_stack([acc_fwd, np.zeros(n), np.full(n, G_MPS2)])
    acc = f_body + rng.normal(0.0, 0.02, (n, 3))
    gyr = rng.normal(0.0, 0.001, (n, 3))
    roll, pitch = estimate_roll_pitch(gyr, acc, AttitudeFilterDesign.of(dt, PreprocessSettings()))
    imu = ImuBlock(t, acc, gyr, roll, pitch, np.zeros((n, 3)), np.zeros(n))
    sel = np.arange(0, n, 100)
    sel = sel[(t[sel] < OUTAGE_S[0]) | (t[sel] > OUTAGE_S[1])]
    m = sel.size
    pos = np.column_stack([east[sel], np.full(m, 6_700_000.0), np.full(m, 100.0)])
    pos[:, :2] += rng.normal(0.0, 0.5, (m, 2))
    gps = GpsPositionBlock(t[sel], pos, np.ones(m), np.full(m, 1.5), np.ones(m, dtype=np.int64),
                           np.zeros(m), np.full((m, 2), np.nan))
    ve = np.column_stack([speed[sel], np.zeros(m)]) + rng.normal(0.0, 0.05, (m, 2))
    vel = GpsVelocityBlock(t[sel], np.hypot(*ve.T), np.arctan2(ve[:, 1], ve[:, 0]), ve, 0.0)
    stream = MeasurementStream(1_700_000_000_000_000_000, "EPSG:32635", veh, rec, imu=imu,
                               gps_pos=gps, gps_vel=vel)
    return stream, t, east


def _outage_error_m(config: FgConfig) -> float:
    stream, t, east = _accelerating_car()
    traj = FgBackend(config=config).run(stream)
    inside = (traj.t_s > OUTAGE_S[0]) & (traj.t_s < OUTAGE_S[1])
    truth = np.interp(traj.t_s[inside], t, east)
    return float(np.max(np.abs(traj.pos_enu_m[inside, 0] - truth)))


def test_uncompensated_front_end_pitch_does_not_pull_an_accelerating_car_back():
    # the filter's pitch is off by up to 0.06 rad (3.5 deg) while the car speeds up: at its
    # fixed 0.02 rad sigma the smoother reads much of the 0.6 m/s^2 as gravity once the
    # fixes stop (measured 62 m off in the outage); with the sigma grown by the committed
    # acceleration once dead reckoning the gyro-propagated attitude holds better (35 m)
    fixed = _outage_error_m(FgConfig(attitude_needs_speed=False))
    grown = _outage_error_m(FgConfig())
    assert grown < 52.0 < fixed


def test_the_attitude_sigma_grows_from_the_first_missed_fix():
    # "dead reckoning" starts 3 s after the last fix; the tight factor over those first
    # seconds of the outage pulled the pitch while the car sped up (45 m off, 35 m when
    # the sigma grows once a fix is 1.5 fix intervals late)
    late = _outage_error_m(FgConfig(attitude_aided_periods=3.0))
    assert _outage_error_m(FgConfig()) < 40.0 < late
