"""All tunables of the EKF in one typed, frozen record, with the paper's values as defaults.

Process noise (paper Table I). The table gives one sigma per state but not the time step it
belongs to. Here each value is read as the standard deviation accumulated over one second
of driving, i.e. the state's white-noise power spectral density: a predict over ``dt`` seconds
adds ``sigma^2 * dt`` to the state's variance. That makes the filter's behaviour independent
of the IMU rate (at 100 Hz a per-step reading would be a hundred times larger per second).
The colored-noise states get their discrete Qd from the receiver model (paper V.D).

Measurement noise (paper Table II): GPS position ``(HDOP * 1 m)^2`` per horizontal axis and
``(VDOP * 15 m)^2`` up; GPS velocity (1 m/s)^2; radar (0.5 m/s)^2 and wheel (0.25 m/s)^2 per
axis; GPS course (2 deg)^2, magnetometer (7 deg)^2, the same for eq. (15)'s course rows.
A GPS value that is not fresh (``age_s`` > 0) has its sigma multiplied by
``1 + stale_sigma_growth_per_s * age_s``.

Wheel slip (the paper is silent on it): a wheel-based speed over-reads by the slip, a few
percent in the field and slowly varying, which is a bias and not the white noise Table II's
0.25 m/s describes; trusted as white noise it drags the velocity (and so the position) off
by the slip. The filter therefore keeps a running ratio radar / wheel (the radar sees the
ground, not the wheels) and scales each wheel reading by it before the update. Until that
ratio is known (no radar yet, or none at all) the wheel sigma gets a slip term
proportional to speed: ``sqrt(r_wheel^2 + (wheel_slip_sigma * v)^2)``.

Speed scale (the paper is silent on it too): a radar reads a percent or so off (its mounting
angle), which at road speed is 0.1 m/s of bias; the colored-noise states then take the
growing dead-reckoning drift for receiver error. The GPS speed over ground has no such
bias, so each fresh GPS velocity nudges a running scale ``speed_scale`` towards
``GPS speed / predicted speed`` (both at ``t - delay``), with time constant
``speed_scale_tau_s``; radar and slip-corrected wheel readings are multiplied by it.
"""

from __future__ import annotations

from dataclasses import dataclass

from agrinav.config import ReceiverModel, check_nonnegative_numbers
from agrinav.errors import ConfigError


@dataclass(frozen=True)
class EkfConfig:
    """EKF tuning. Angles in rad unless the name says deg; sigmas are one standard deviation.

    Attributes:
        q_pos_m: Table I position sigmas (E, N, U), m per sqrt(s) of driving.
        q_vel_mps: Table I velocity sigmas (E, N, U), m/s per sqrt(s).
        q_heading_rad: Table I heading sigma, rad per sqrt(s).
        q_pos_per_speed: horizontal position sigma per unit speed, (m per sqrt(s)) per
            (m/s): added in quadrature to ``q_pos_m``'s East and North, so that the
            position's freedom grows with speed (heading and speed-scale errors move a fast
            tractor further); 0 (the paper) keeps Table I's constant.
        r_pos_per_hdop_m: Table II horizontal GPS sigma per unit HDOP, m.
        r_alt_per_vdop_m: Table II vertical GPS sigma per unit VDOP, m.
        r_gps_vel_mps: Table II GPS velocity sigma per axis, m/s.
        gps_velocity_course_noise: the GPS velocity's cross-track sigma also holds the
            receiver's course noise: ``sqrt(r^2 + (speed * course_sigma)^2)`` across the
            course, ``r`` along it (a receiver's course sigma of 2 deg is 0.5 m/s across a
            15 m/s car's track; an isotropic ``r`` then reads every turn as a divergence).
        r_radar_mps: Table II radar velocity sigma per axis, m/s.
        r_wheel_mps: Table II wheel velocity sigma per axis, m/s.
        r_gps_course_deg: Table II GPS course sigma, deg.
        wheel_slip_tau_s: time constant of the running radar/wheel ratio that corrects the
            wheel speed's slip, s.
        wheel_slip_min_speed_mps: the ratio is updated only when both speeds exceed this
            (and have the same sign), m/s.
        wheel_slip_sigma: slip uncertainty (fraction of speed) added to the wheel sigma
            while the slip is not known from the radar.
        speed_scale_tau_s: time constant of the GPS-speed calibration of the radar and
            wheel scale, s (0 disables it).
        speed_scale_min_speed_mps: the scale is learned only above this GPS speed, m/s.
        speed_scale_max_step: a single GPS/predicted speed ratio is clipped to
            ``1 +- speed_scale_max_step`` before it enters the running scale (GPS speed
            outliers).
        speed_scale_bounds: the running speed scale stays within these (a radar mounting
            error is a few percent; a scale run beyond them is a fault, not a calibration).
        wheel_scale_bounds: the running radar/wheel ratio stays within these (a slip of up
            to 30 % in heavy draft, a wheel radius a few percent off).
        r_mag_deg: Table II magnetometer heading sigma, deg.
        course_speed_sigma_mps: extra course noise at low speed: the course sigma becomes
            ``sqrt(r^2 + (course_speed_sigma_mps / speed)^2)`` rad (speed noise over speed).
        default_hdop, default_vdop: DOP used when a fix carries none.
        stale_sigma_growth_per_s: sigma growth of a repeated (not fresh) GPS value, 1/s.
        colored_noise: estimate the receiver's colored position error (paper V.D); False
            gives the plain white-noise filter (7 states).
        colored_exact_phi: discretize the colored-noise block exactly (exp(A dt) and Van
            Loan's Qd) instead of eq. (16)'s Euler step.
        gps_velocity_lever_arm: move each GPS velocity from the antenna to the tractor
            origin with the IMU's yaw rate at ``t - delay`` before its update (the antenna
            ahead of the rear axle slides sideways in a turn; see
            :func:`agrinav_ekf.filter.gps_velocity_at_origin`).
        course_velocity_rows: also use eq. (15)'s rows atan2(v_y, v_x) for GPS course and
            magnetometer heading.
        min_course_speed_mps: GPS course and the course-from-velocity rows are used only
            above this speed, m/s.
        mag_max_rate_hz: magnetometer headings are used at most this often, Hz (its errors
            are slow, so more updates would only over-weight them).
        mag_course_holdoff_s: a magnetometer heading is not used within this time after a
            GPS course above ``min_course_speed_mps`` (the course's errors are white, the
            magnetometer's slow: local disturbances, calibration residuals), s; 0 uses every
            one. Standing, creeping or without GPS velocity the magnetometer still holds the
            heading.
        gyro_bias_tau_s: forgetting time of the yaw-rate bias tracked from the GPS course
            (:mod:`agrinav_ekf.gyro_bias`), s; 0 disables it.
        q_heading_untracked_rad: heading sigma (rad per sqrt(s)) while the gyro-bias
            tracker has no estimate yet (the front end's bias may be off by a degree per
            second when it saw no standstill); None: ``q_heading_rad`` throughout.
        gyro_bias_min_span_s: spread of course times needed before the tracked bias is
            used, s.
        gyro_bias_min_speed_mps: courses below this speed do not enter the tracker, m/s.
        fit_course_delay: batch mode: the GPS course's delay is fitted on the run (the
            course's turns against the gyro's, :mod:`agrinav_ekf.course_delay`) instead of
            taken from the receiver model (a receiver run under another's model).
        use_gps_velocity, use_gps_course, use_wheel, use_radar, use_magnetometer: switches.
        gate_gps_position, gate_gps_velocity, gate_speed, gate_heading: chi-square gate
            probabilities per measurement type (None: no gate). A measurement whose
            normalized innovation squared exceeds the chi-square quantile is rejected.
        gps_max_consecutive_rejects: after this many GPS courses or magnetometer headings
            (and, with ``integrity`` off, GPS fixes) in a row were gated out, the next one is
            accepted without the gate (the filter, not the receiver, is lost).
        integrity: watch the GPS position and velocity innovations and inflate the
            covariance or re-initialise from the receiver when they say the filter is lost
            (:mod:`agrinav_ekf.integrity`; every action a ``BackendEvent``).
        nis_windows: lengths of the NIS window tests, GPS updates (a short window catches
            a fast divergence, the long one a slow inconsistency).
        nis_window_probability: chi-square probability of the window tests.
        inflate_after_rejects: GPS fixes (or velocities) gated out in a row that inflate
            the covariance (the first one after dead reckoning already does).
        reset_after_rejects: GPS fixes gated out in a row (inflation notwithstanding) that
            re-initialise the state from the receiver.
        max_inflation: the largest covariance factor of one inflation.
        bias_states: add the level-frame acceleration bias (forward, left) and the yaw-rate
            bias as states (not the paper's: a vehicle without speed sensors has nothing
            else that holds its velocity; a degree of pitch error is 0.17 m/s^2).
        init_accel_bias_sigma_mps2, init_gyro_bias_sigma_radps: their start sigmas.
        init_mount_yaw_sigma_deg: start sigma of the bias states' mounting yaw (the vehicle's
            heading minus the IMU's: a user's "aligned" IMU is a few degrees off), deg.
        q_accel_bias_mps2, q_gyro_bias_radps: their random-walk sigmas, per sqrt(s).
        nhc: the non-holonomic constraint at ``nhc_rate_hz``: the vehicle origin has no
            lateral or vertical speed in vehicle axes (the rear axle does not slide); a
            point ``nhc_axle_offset_m`` ahead of the rear axle moves sideways at
            ``omega * offset`` in a turn.
        nhc_rate_hz: rate of the constraint, Hz (on the output grid).
        nhc_lateral_sigma_mps, nhc_vertical_sigma_mps: its sigmas (tyre slip, body roll,
            a carried IMU's sway), m/s; a vertical sigma of 0 leaves the vertical row out
            (it ties the horizontal speed to the vertical one through the pitch, and a pitch
            a degree off, as without a speed sensor, then drags the speed).
        nhc_axle_offset_m: the vehicle origin's distance ahead of the rear axle, m (0: the
            paper's origin is on it).
        nhc_axle_sigma_m: how well that is known, m: the lateral sigma grows by
            ``|omega| * nhc_axle_sigma_m`` (an "unknown vehicle" with its origin at the IMU).
        nhc_max_heading_sigma_deg: the lateral row is applied only while the heading's
            sigma is below this, deg: it ties the velocity's direction to the heading, so
            with the heading unknown (crawling below the GPS course's speed, a start
            without a course) it would turn the velocity to a wrong heading.
        nhc_course_when_unknown: above that sigma and without a recent GPS course, the
            constraint's angular form instead: the heading is the course of a velocity
            known to a third of its speed (:meth:`agrinav_ekf.core.EkfCore.nhc`; a
            receiver without velocity leaves nothing else to tell the heading).
        zupt: at standstill, zero velocity and zero yaw rate (the yaw-rate bias) as
            measurements (:mod:`agrinav_ekf.standstill` says when).
        zupt_sigma_mps: the zero-velocity sigma per axis, m/s.
        zaru_sigma_radps: the zero-yaw-rate sigma of one standstill epoch's mean rate, rad/s.
        still_window_s: the IMU must be quiet over this long before an epoch, s.
        still_gps_speed_mps: without wheel speed the GPS speed must be below this (and at
            least three of the receiver's speed sigmas), m/s.
        output_rate_hz: rate of the batch trajectory and of streaming estimates, Hz.
        epoch_merge_s: batch mode: measurements whose times follow each other by less than
            this are processed as one epoch at the latest of their times (wheel and radar
            a few ms apart: one predict instead of two; the time shift moves a 3 m/s tractor
            by about a centimetre), s; 0 disables.
        max_node_gap_s: batch mode: a stretch without measurements (an outage on a
            vehicle without speed sensors) gets filter nodes at most this far apart, s (0:
            none).
        dead_reckoning_after_s: an estimate is dead reckoning when no GPS fix was used for
            this long, s.
        imu_gap_s: an IMU sample older than this is not held over a gap (zero input), s.
        init_vel_sigma_mps: initial velocity sigma, m/s.
        init_heading_sigma_course_deg, init_heading_sigma_mag_deg,
        init_heading_sigma_displacement_deg: initial heading sigma by its source, deg.
        init_min_displacement_m: displacement between fixes that fixes the start heading, m.
        init_max_wait_s: a tractor parked this long after the first fix with no heading
            source starts with an unknown heading (sigma 180 deg), s.
        init_parked_speed_mps: below this speed (wheel, radar or GPS) it counts as parked.
    """

    q_pos_m: tuple[float, float, float] = (0.3, 0.3, 0.05)
    q_vel_mps: tuple[float, float, float] = (0.03, 0.03, 0.01)
    q_heading_rad: float = 0.017
    q_pos_per_speed: float = 0.0
    r_pos_per_hdop_m: float = 1.0
    r_alt_per_vdop_m: float = 15.0
    r_gps_vel_mps: float = 1.0
    gps_velocity_course_noise: bool = False
    r_radar_mps: float = 0.5
    r_wheel_mps: float = 0.25
    r_gps_course_deg: float = 2.0
    wheel_slip_tau_s: float = 20.0
    wheel_slip_min_speed_mps: float = 1.0
    wheel_slip_sigma: float = 0.08
    speed_scale_tau_s: float = 60.0
    speed_scale_min_speed_mps: float = 1.5
    speed_scale_max_step: float = 0.1
    speed_scale_bounds: tuple[float, float] = (0.9, 1.1)
    wheel_scale_bounds: tuple[float, float] = (0.7, 1.05)
    r_mag_deg: float = 7.0
    course_speed_sigma_mps: float = 0.1
    default_hdop: float = 1.5
    default_vdop: float = 2.0
    stale_sigma_growth_per_s: float = 0.5
    colored_noise: bool = True
    colored_exact_phi: bool = False
    gps_velocity_lever_arm: bool = True
    course_velocity_rows: bool = True
    min_course_speed_mps: float = 1.0
    mag_max_rate_hz: float = 1.0
    mag_course_holdoff_s: float = 0.0
    gyro_bias_tau_s: float = 0.0
    q_heading_untracked_rad: float | None = None
    gyro_bias_min_span_s: float = 15.0
    gyro_bias_min_speed_mps: float = 1.5
    fit_course_delay: bool = False
    use_gps_velocity: bool = True
    use_gps_course: bool = True
    use_wheel: bool = True
    use_radar: bool = True
    use_magnetometer: bool = True
    gate_gps_position: float | None = 0.9999
    gate_gps_velocity: float | None = 0.9999
    gate_speed: float | None = 0.9999
    gate_heading: float | None = 0.9999
    gps_max_consecutive_rejects: int = 5
    integrity: bool = True
    nis_windows: tuple[int, ...] = (3, 10)
    nis_window_probability: float = 0.9999
    inflate_after_rejects: int = 3
    reset_after_rejects: int = 6
    max_inflation: float = 1e4
    bias_states: bool = False
    init_accel_bias_sigma_mps2: float = 0.2
    init_gyro_bias_sigma_radps: float = 0.005
    init_mount_yaw_sigma_deg: float = 5.0
    q_accel_bias_mps2: float = 0.002
    q_gyro_bias_radps: float = 2e-5
    nhc: bool = False
    nhc_rate_hz: float = 10.0
    nhc_lateral_sigma_mps: float = 0.1
    nhc_vertical_sigma_mps: float = 0.0
    nhc_axle_offset_m: float = 0.0
    nhc_axle_sigma_m: float = 0.5
    nhc_max_heading_sigma_deg: float = 10.0
    nhc_course_when_unknown: bool = True
    zupt: bool = False
    zupt_sigma_mps: float = 0.02
    zaru_sigma_radps: float = 0.002
    still_window_s: float = 1.0
    still_gps_speed_mps: float = 0.3
    output_rate_hz: float = 10.0
    epoch_merge_s: float = 0.005
    max_node_gap_s: float = 1.0
    dead_reckoning_after_s: float = 2.5
    imu_gap_s: float = 0.5
    init_vel_sigma_mps: float = 0.5
    init_heading_sigma_course_deg: float = 5.0
    init_heading_sigma_mag_deg: float = 10.0
    init_heading_sigma_displacement_deg: float = 15.0
    init_min_displacement_m: float = 15.0
    init_max_wait_s: float = 30.0
    init_parked_speed_mps: float = 0.3

    @staticmethod
    def tracked_gyro() -> EkfConfig:
        """The named tuning ``tracked-gyro``: the paper's model and Table II, with the yaw
        gyro's remaining bias tracked from the GPS course and Table I's heading and
        position noise refitted to what that leaves (chosen on the simulated drives,
        3 seeds x 900 s, against truth):

        - ``gyro_bias_tau_s`` 300 s: the bias left after a few seconds of standstill
          (0.03-0.08 deg/s, and the whole 0.5-1 deg/s turn-on bias when the front end saw
          no standstill) is followed, so the heading only has to absorb the gyro's noise:
          ``q_heading_rad`` 0.001 rad per sqrt(s) (Table I's 0.017 lets the heading wander
          1 deg per sqrt(s), and the GPS fixes' colored wander then drags it by 2-3 deg);
          Table I's 0.017 stays until the tracker has a bias
          (``q_heading_untracked_rad``).
        - ``q_pos_m`` 0.15 m per sqrt(s) horizontally plus ``q_pos_per_speed`` 0.03 per
          sqrt(s) times the speed: stiffer dead reckoning at field speeds (the filter
          passes less of the receiver's 37-64 s colored error), as loose as Table I's
          0.3 at road speed (10 m/s), where a tenth of a degree of heading moves the
          tractor sideways by a metre a minute.
        """
        return EkfConfig(q_pos_m=(0.15, 0.15, 0.05), q_pos_per_speed=0.03,
                         q_heading_rad=0.001, q_heading_untracked_rad=0.017,
                         gyro_bias_tau_s=300.0)

    @staticmethod
    def nhc_tuning() -> EkfConfig:
        """The named tuning ``ekf-nhc``, for vehicles without wheel or radar speed (cars,
        robots, a tractor with a broken radar; speed sensors are still used where present).
        The paper's model and Table II, with what such a vehicle needs added:

        - bias states: the level-frame acceleration bias (forward, left) and the yaw-rate
          bias, learned while fixes arrive (without a speed sensor a degree of pitch error
          alone is 0.17 m/s^2: 78 m in 30 s); start sigmas 0.2 m/s^2 and 0.3 deg/s.
        - the non-holonomic constraint at 10 Hz: no lateral speed at the vehicle origin
          (rear axle), 0.1 m/s, growing with the yaw rate times 0.5 m for an origin whose
          place along the vehicle is not known exactly (the vertical row is left out: see
          ``nhc_vertical_sigma_mps``).
        - zero velocity and zero yaw rate at standstill (:mod:`agrinav_ekf.standstill`).
        - the course-tracked gyro bias off (the bias state does it).
        - the GPS velocity at 0.3 m/s per axis (Table II's 1 m/s was set beside two speed
          sensors; without them it is the only velocity measurement, and receivers give
          0.05-0.1 m/s: 0.3 covers the course delay's compensation and vibration).
        - the GPS velocity's cross-track sigma grows with speed times the receiver's course
          sigma (``gps_velocity_course_noise``).
        - the course delay fitted on the run (``fit_course_delay``): the GPS velocity is
          its only velocity measurement, and a receiver's delay is its own.
        - the lateral constraint at 0.3 m/s: it holds a car to a few centimetres per second,
          but a skid-steer rover's turns or a carried IMU's sway are tenths.

        Chosen on the real and stress runs (rtklib-walk, canada-rover, car-streets, a road
        drive without its speed sensors): the tighter GPS velocity is what turns the car and
        walk runs from worse than the receiver to better (relative CEP95 car-streets 1 Hz
        4.74 -> 4.11 m, walk 10.3 -> 4.0 m, receiver 4.19 / 4.02).
        """
        return EkfConfig(bias_states=True, nhc=True, zupt=True, gyro_bias_tau_s=0.0,
                         r_gps_vel_mps=0.3, nhc_lateral_sigma_mps=0.3,
                         gps_velocity_course_noise=True, fit_course_delay=True)

    def __post_init__(self) -> None:
        check_nonnegative_numbers(self)
        if not self.nis_windows or min(self.nis_windows) < 1:
            raise ConfigError(f"EkfConfig.nis_windows: window lengths >= 1, got "
                              f"{self.nis_windows}")
        for name in ("inflate_after_rejects", "reset_after_rejects"):
            if not getattr(self, name) >= 1:
                raise ConfigError(f"EkfConfig.{name}: must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.nis_window_probability < 1.0:
            raise ConfigError("EkfConfig.nis_window_probability: a probability in (0, 1), "
                              f"got {self.nis_window_probability}")
        for name in ("speed_scale_bounds", "wheel_scale_bounds"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= 1.0 <= hi:
                raise ConfigError(f"EkfConfig.{name}: (low, high) with 0 < low <= 1 <= high, "
                                  f"got {(lo, hi)}")
        if not self.max_inflation >= 1.0:
            raise ConfigError(f"EkfConfig.max_inflation: must be >= 1, got {self.max_inflation}")
        for name in ("gate_gps_position", "gate_gps_velocity", "gate_speed", "gate_heading"):
            p = getattr(self, name)
            if p is not None and not 0.0 < p < 1.0:
                raise ConfigError(f"EkfConfig.{name}: a probability in (0, 1) or None, got {p}")
        for name in ("output_rate_hz", "r_pos_per_hdop_m", "r_alt_per_vdop_m", "r_gps_vel_mps",
                     "r_radar_mps", "r_wheel_mps", "r_gps_course_deg", "r_mag_deg",
                     "mag_max_rate_hz", "default_hdop", "default_vdop"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"EkfConfig.{name}: must be > 0, got {getattr(self, name)}")


def white_sigma_per_hdop_m(receiver: ReceiverModel) -> float:
    """The receiver model's white position sigma per unit HDOP, m: its
    ``white_noise_sigma_m`` at the middle of its HDOP range."""
    lo, hi = receiver.hdop_range
    mid = 0.5 * (float(lo) + float(hi))
    return float(receiver.white_noise_sigma_m) / mid if mid > 0 else 0.0
