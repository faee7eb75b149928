"""The lateral non-holonomic constraint while dead reckoning (FgConfig
``nhc_lateral_dr_sigma_mps``): a car turning through a GPS outage, with an accelerometer
whose lateral scale is a few per cent off, must keep its velocity along its heading after
the turn instead of carrying the velocity the turn left in the IMU's integration."""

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
SPEED_MPS = 10.0
OUTAGE_S = (60.0, 90.0)
TURN_S = (62.0, 71.0)  # a 90 deg left turn inside the outage
LATERAL_SCALE = 1.03  # the accelerometer reads lateral acceleration 3 % high


def _turning_car(seed: int = 4) -> tuple[MeasurementStream, np.ndarray, np.ndarray]:
    """East at 10 m/s, a 90 deg left turn in the outage, then north; level road, no speed
    sensor, zero lever arms, generic receiver; IMU with white noise and the lateral scale
    error; roll/pitch from the front end's filter."""
    rng = np.random.default_rng(seed)
    veh = replace(VehicleConfig(), imu_lever_arm_m=(0.0, 0.0, 0.0), gps_antenna_m=(0.0, 0.0, 0.0))
    dt = 0.01
    t = np.round(np.arange(0.0, 100.0, dt), 6)
    n = t.size
    rate = np.where((t >= TURN_S[0]) & (t < TURN_S[1]), 0.5 * np.pi / (TURN_S[1] - TURN_S[0]),
                    0.0)
    psi = np.concatenate([[0.0], np.cumsum(rate[:-1]) * dt])
    pos = np.column_stack([400_000.0 + np.concatenate([[0.0], np.cumsum(np.cos(psi[:-1]))]) * dt
                           * SPEED_MPS,
                           6_700_000.0 + np.concatenate([[0.0], np.cumsum(np.sin(psi[:-1]))])
                           * dt * SPEED_MPS])
    f_body = np.column_stack([np.zeros(n), LATERAL_SCALE * SPEED_MPS * rate, np.full(n, G_MPS2)])
    acc = f_body + rng.normal(0.0, 0.02, (n, 3))
    gyr = np.column_stack([np.zeros(n), np.zeros(n), rate]) + rng.normal(0.0, 0.001, (n, 3))
    roll, pitch = estimate_roll_pitch(gyr, acc, AttitudeFilterDesign.of(dt, PreprocessSettings()))
    imu = ImuBlock(t, acc, gyr, roll, pitch, np.zeros((n, 3)), rate)
    sel = np.arange(0, n, 100)
    sel = sel[(t[sel] < OUTAGE_S[0]) | (t[sel] > OUTAGE_S[1])]
    m = sel.size
    fix = np.column_stack([pos[sel], np.full(m, 100.0)])
    fix[:, :2] += rng.normal(0.0, 0.5, (m, 2))
    gps = GpsPositionBlock(t[sel], fix, np.ones(m), np.full(m, 1.5), np.ones(m, dtype=np.int64),
                           np.zeros(m), np.full((m, 2), np.nan))
    ve = SPEED_MPS * np.column_stack([np.cos(psi[sel]), np.sin(psi[sel])])
    ve += rng.normal(0.0, 0.05, (m, 2))
    vel = GpsVelocityBlock(t[sel], np.hypot(*ve.T), np.arctan2(ve[:, 1], ve[:, 0]), ve, 0.0)
    stream = MeasurementStream(1_700_000_000_000_000_000, "EPSG:32635", veh,
                               load_receiver("generic"), imu=imu, gps_pos=gps, gps_vel=vel)
    return stream, t, pos


def _outage_error_m(config: FgConfig) -> float:
    stream, t, pos = _turning_car()
    traj = FgBackend(config=config).run(stream)
    inside = (traj.t_s > OUTAGE_S[0]) & (traj.t_s < OUTAGE_S[1])
    truth = np.column_stack([np.interp(traj.t_s[inside], t, pos[:, k]) for k in range(2)])
    return float(np.max(np.hypot(*(traj.pos_enu_m[inside, :2] - truth).T)))


def test_a_turn_in_an_outage_does_not_drive_the_track_sideways():
    loose = _outage_error_m(FgConfig(nhc_lateral_dr_sigma_mps=1.0))
    tight = _outage_error_m(FgConfig())
    print(f"outage max error: lateral sigma 1.0 m/s {loose:.1f} m, dead reckoning "
          f"{FgConfig().nhc_lateral_dr_sigma_mps:g} m/s {tight:.1f} m")
    assert tight < 0.7 * loose
