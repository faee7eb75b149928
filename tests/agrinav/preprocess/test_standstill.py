"""The standstill detector behind the gyro and accelerometer biases (preprocess/standstill.py,
build.forward_speed_at): judged from the wheel speed (zero at rest) rather than the radar
(which reads its noise at rest), and a sample counts only when the standstill is confirmed
after it (the held speed reports the start of motion late)."""

from __future__ import annotations

import numpy as np

from agrinav.config import AxisNoiseModel, ReceiverModel, VehicleConfig
from agrinav.preprocess.build import forward_speed_at, imu_block
from agrinav.preprocess.settings import PreprocessSettings, RollPitchSource
from agrinav.preprocess.speeds import radar_block, wheel_block
from agrinav.preprocess.standstill import standstill_mask
from agrinav.preprocess.tally import Tally
from agrinav.stream import GpsVelocityBlock

G = 9.81
STOP_S = 5.0  # the tractor stands still for 5 s, then accelerates
ACCEL_MPS2 = 0.8
GYRO_BIAS = np.array([0.012, -0.015, 0.0165])  # rad/s, ~1 deg/s
ACCEL_BIAS = np.array([0.04, -0.03, 0.02])  # m/s^2


def _drive(duration_s: float = 30.0, seed: int = 4):
    """A level, straight drive: still until STOP_S, then ACCEL_MPS2 up to 8 m/s. IMU at
    100 Hz (case = tractor axes, accelerometer noise 0.03 m/s^2), wheel and radar at 10 Hz
    off the IMU phase, the radar reading |v + noise| (3 cm/s), as the simulator's."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.01)
    a = np.where((t >= STOP_S) & (t < STOP_S + 8.0 / ACCEL_MPS2), ACCEL_MPS2, 0.0)
    v = np.clip((t - STOP_S) * ACCEL_MPS2, 0.0, 8.0)
    accel = np.column_stack([a, np.zeros_like(t), np.full_like(t, G)]) + ACCEL_BIAS
    accel += 0.03 * rng.standard_normal(accel.shape)
    gyro = GYRO_BIAS + 0.01 * rng.standard_normal((t.size, 3))
    tw = np.arange(0.004, duration_s, 0.1)
    tr = np.arange(0.007, duration_s, 0.1)
    wheel = np.interp(tw, t, v)
    radar = np.abs(np.interp(tr, t, v) + 0.03 * rng.standard_normal(tr.size))
    return t, a, accel, gyro, wheel_block(tw, wheel), (tr, radar)


def _speeds(drive, s):
    t, _, _, _, wheel, (tr, radar) = drive
    rb = radar_block(tr, radar, wheel, s, Tally())
    vel = GpsVelocityBlock(t_s=t[:1], speed_mps=np.zeros(1), course_rad=np.zeros(1),
                           vel_en_mps=np.zeros((1, 2)))
    ax = AxisNoiseModel(A=np.array([[-0.1]]), B=np.array([0.5]), C=np.array([1.0]))
    held = forward_speed_at(t, wheel, rb, vel, s, ReceiverModel("r", ax, ax))
    assert held is not None
    return held


def test_radar_noise_at_rest_does_not_hide_the_standstill():
    """Around-field seed 2004: the radar's noise at rest crossed the 5 cm/s threshold so
    often that under 1 s of standstill was left and the ~1 deg/s gyro bias stayed."""
    s = PreprocessSettings()
    drive = _drive()
    t, _, accel, gyro, _, _ = drive
    held = _speeds(drive, s)
    still = standstill_mask(t, held.moving, s, held.confirm_s)
    true_still = (t >= s.standstill_trim_s) & (t < STOP_S - s.standstill_confirm_s)
    assert not np.any(still & (t >= STOP_S))  # never while moving
    assert np.sum(still) > 0.9 * np.sum(true_still)  # ~4 s of the 5 s stop
    imu = imu_block(t, accel, gyro, None, np.zeros(3), VehicleConfig(), held, s, Tally())
    late = t > STOP_S + 1.0
    err_degps = np.degrees(imu.gyro_bias_radps[late] - GYRO_BIAS)
    print(f"gyro bias error after the stop {err_degps[-1]} deg/s")
    assert np.all(np.abs(err_degps) < 0.1)  # noise of a 4 s mean: ~0.03 deg/s


def test_start_of_motion_stays_out_of_the_accelerometer_bias():
    """Road seed 4000: samples of the first 0.1 s of acceleration (0.8 m/s^2) were taken as
    standstill, because the held speed reports the motion a speed sample late: the unit's
    level acceleration kept a -0.03 m/s^2 along-track bias for the whole drive."""
    s = PreprocessSettings(roll_pitch_source=RollPitchSource.UNIT)
    drive = _drive()
    t, a, accel, gyro, _, _ = drive
    held = _speeds(drive, s)
    euler = np.zeros((t.size, 3))  # a level unit that knows it is level
    imu = imu_block(t, accel, gyro, euler, np.zeros(3), VehicleConfig(), held, s, Tally())
    driving = t > STOP_S + 1.0
    err = imu.accel_level_mps2[driving, :2] - np.column_stack([a, 0 * a])[driving]
    mean = err.mean(axis=0)
    print(f"level acceleration mean error while driving {mean} m/s^2")
    assert np.all(np.abs(mean) < 0.005)  # 4 s of 0.03 m/s^2 noise: sd 0.0015


def test_radar_vetoes_a_wheel_speed_reading_zero():
    """Coasting with the clutch pressed, a transmission-based wheel speed reads zero: the
    radar still sees the motion, so no sample after the stop is taken as standstill."""
    s = PreprocessSettings()
    t, a, accel, gyro, wheel, radar = _drive()
    coasting = wheel_block(wheel.t_s, np.zeros(len(wheel)))
    held = _speeds((t, a, accel, gyro, coasting, radar), s)
    still = standstill_mask(t, held.moving, s, held.confirm_s)
    assert np.sum(still & (t < STOP_S)) > 300  # the real stop is still found
    assert not np.any(still & (t >= STOP_S))


def test_own_filter_keeps_no_vertical_accelerometer_bias():
    """The attitude filter's tilt absorbs a horizontal accelerometer bias but not the
    vertical one (road seed 4001: -0.107 m/s^2 left on the vertical): the standstill mean
    removes it."""
    s = PreprocessSettings()
    drive = _drive()
    t, a, accel, gyro, _, _ = drive
    held = _speeds(drive, s)
    euler = np.zeros((t.size, 3))  # present but not used by default (RollPitchSource)
    imu = imu_block(t, accel, gyro, euler, np.zeros(3), VehicleConfig(), held, s, Tally())
    cruising = t > STOP_S + 8.0 / ACCEL_MPS2 + 5.0  # the tilt settled after the speed-up
    err = imu.accel_level_mps2[cruising] - np.column_stack([a, 0 * a, 0 * a])[cruising]
    mean = err.mean(axis=0)
    print(f"level acceleration mean error cruising (own filter) {mean} m/s^2")
    assert abs(mean[2]) < 0.006  # the bias is 0.02


def test_turning_on_the_spot_is_not_a_gps_standstill():
    """canada-rover (a skid-steer rover, GPS speed only): turning on the spot and crawling
    below the receiver's speed noise were taken as standstill, and the rates went into the
    gyro bias: it wandered between -2.0 and +0.9 deg/s along the run (the gyro's own
    0.6 deg/s). With the rate check the turn stays out; the still part before it counts."""
    s = PreprocessSettings()
    t = np.arange(0.0, 40.0, 0.01)
    rng = np.random.default_rng(6)
    turn = (t >= 15.0) & (t < 35.0)  # 0.4 rad/s about the vertical, GPS speed ~0
    gyro = GYRO_BIAS + 0.01 * rng.standard_normal((t.size, 3))
    gyro[:, 2] += np.where(turn, 0.4, 0.0)
    accel = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, G)])
    accel += 0.03 * rng.standard_normal(accel.shape)
    tv = np.arange(0.5, 40.0, 1.0)
    vel = GpsVelocityBlock(t_s=tv, speed_mps=np.full(tv.size, 0.05),
                           course_rad=np.zeros(tv.size), vel_en_mps=np.zeros((tv.size, 2)))
    ax = AxisNoiseModel(A=np.array([[-0.1]]), B=np.array([0.5]), C=np.array([1.0]))
    rec = ReceiverModel("r", ax, ax)
    held = forward_speed_at(t, None, None, vel, s, rec)
    assert held is not None and held.source == "gps"
    imu = imu_block(t, accel, gyro, None, np.zeros(3), VehicleConfig(), held, s, Tally())
    err = np.degrees(imu.gyro_bias_radps[-1] - GYRO_BIAS)
    print(f"gyro bias error after 20 s turning on the spot: {err} deg/s")
    assert np.all(np.abs(err) < 0.1)
