"""Tuning constants of the front end, one typed record (defaults suit a tractor with a
100 Hz MEMS IMU, 5-10 Hz ISOBUS speeds and a 1-10 Hz cheap receiver)."""

from __future__ import annotations

from dataclasses import dataclass

GRAVITY_MPS2 = 9.81  # the specific-force convention of the log format (+9.81 on z at rest)


@dataclass(frozen=True)
class PreprocessSettings:
    """Attributes:
        gravity_mps2: gravity magnitude removed in eq. (10), m/s^2.
        gyro_tau_s: time constant of the light gyro smoothing before the numerical
            differentiation of eq. (10)'s angular acceleration, s.
        speed_tau_s: time constant of the forward-speed smoothing before it is
            differentiated for the attitude filter's acceleration compensation, s.
        attitude_omega_radps: crossover frequency of the complementary attitude filter
            (accelerometer below, gyro above), rad/s.
        attitude_zeta: its damping ratio.
        attitude_prefilter_tau_s: low-pass of the accelerometer roll/pitch used only to
            evaluate the Euler-rate matrix (9) inside the attitude filter, s.
        radar_window: samples in the trailing running median of the radar-minus-wheel
            difference (slip follows it; spikes do not).
        radar_threshold_mps: a radar sample deviating more than this from that median is an
            outlier, m/s ...
        radar_threshold_rel: ... plus this fraction of the speed.
        wheel_sign_deadband_mps: below this |wheel speed| (m/s) the radar keeps the last sign.
        max_imu_gap_s: an IMU gap longer than this is counted in the report, s.
        standstill_speed_mps: below this |forward speed| (m/s) the tractor may be still ...
        standstill_trim_s: ... once this long (s) after it last moved; the gyro's mean
            over such samples is its bias (:mod:`.standstill`).
        standstill_min_s: standstill time (s) needed before the bias estimate is used.
        gps_standstill_margin_s: with GPS speed as the only speed, a sample joins the bias
            this long (s) after its delay-corrected report (covers reports up to 1.5 s
            apart).
        mag_norm_tau_s: time constant of the running mean of the corrected magnetic field's
            magnitude, s ...
        mag_norm_tolerance: ... a sample whose magnitude departs from it by more than this
            fraction is disturbed (a passing power line, the loader): heading valid=False.
    """

    gravity_mps2: float = GRAVITY_MPS2
    gyro_tau_s: float = 0.3
    speed_tau_s: float = 0.3
    attitude_omega_radps: float = 0.25
    attitude_zeta: float = 1.0
    attitude_prefilter_tau_s: float = 1.0
    radar_window: int = 21
    radar_threshold_mps: float = 0.25
    radar_threshold_rel: float = 0.05
    wheel_sign_deadband_mps: float = 0.05
    max_imu_gap_s: float = 0.5
    standstill_speed_mps: float = 0.05
    standstill_trim_s: float = 0.5
    standstill_min_s: float = 1.0
    gps_standstill_margin_s: float = 1.5
    mag_norm_tau_s: float = 60.0
    mag_norm_tolerance: float = 0.15
