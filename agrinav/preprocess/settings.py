"""Tuning constants of the front end, one typed record (defaults suit a tractor with a
100 Hz MEMS IMU, 5-10 Hz ISOBUS speeds and a 1-10 Hz cheap receiver)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

GRAVITY_MPS2 = 9.81  # the specific-force convention of the log format (+9.81 on z at rest)


class RollPitchSource(Enum):
    """Where the stream's roll and pitch come from when the IMU gives its own ``euler_rad``.

    - ``FILTER`` (default): the front end's complementary filter (:mod:`.attitude`), which
      removes the vehicle's own acceleration measured by the speed sensors before levelling
      on the accelerometer. A unit's internal filter cannot: it has no speed input, so its
      roll and pitch lean into every acceleration (the MT9 class picks up about 15 % of the
      lateral acceleration in turns: ~0.07 m/s^2 of level-acceleration error). The unit's
      angles are still used where no speed sensor has reported yet (a run without speed
      sensors: the filter would have no acceleration compensation either).
    - ``UNIT``: the unit's roll and pitch wherever they are finite (the attitude filter only
      fills the gaps), with the accelerometer bias taken from standstills.
    """

    FILTER = "filter"
    UNIT = "unit"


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
        roll_pitch_source: the rule between the unit's ``euler_rad`` and the front end's
            attitude filter (:class:`RollPitchSource`).
        standstill_speed_mps: below this |wheel speed| (m/s) the tractor may be still ...
        standstill_radar_mps: ... or below this |radar speed| (m/s) when there is no wheel
            speed (a radar at rest reads its noise, a few cm/s; the wheel-based speed reads
            zero) ...
        standstill_trim_s: ... once this long (s) after it last moved ...
        standstill_confirm_s: ... and while it stays still this long (s) after the sample:
            the held speed reports the start of motion a sample period late, and a unit's
            attitude lags, so the samples just before it would bias the means. The gyro's
            mean over such samples is its bias (:mod:`.standstill`); a sample joins it this
            long after its time.
        standstill_min_s: standstill time (s) needed before the bias estimate is used.
        gps_standstill_margin_s: with GPS speed as the only speed, a sample joins the bias
            this long (s) after its delay-corrected report (covers reports up to 1.5 s
            apart).
        gps_standstill_max_rate_radps: with GPS speed as the only speed, a sample whose
            lightly smoothed raw rate (``gyro_tau_s``) exceeds this in magnitude (rad/s) is
            moving whatever the GPS speed: a skid-steer vehicle turning on the spot, a rover
            crawling below the receiver's speed noise (a MEMS gyro's bias is well below
            it: 2.9 deg/s).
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
    roll_pitch_source: RollPitchSource = RollPitchSource.FILTER
    standstill_speed_mps: float = 0.05
    standstill_radar_mps: float = 0.15
    standstill_trim_s: float = 0.5
    standstill_confirm_s: float = 0.5
    standstill_min_s: float = 1.0
    gps_standstill_margin_s: float = 1.5
    gps_standstill_max_rate_radps: float = 0.05
    mag_norm_tau_s: float = 60.0
    mag_norm_tolerance: float = 0.15
