"""Tunables of the GTSAM smoother back end, in one frozen record."""

from __future__ import annotations

import math
from dataclasses import dataclass

from agrinav.config import check_nonnegative_numbers
from agrinav.errors import ConfigError


@dataclass(frozen=True)
class FgConfig:
    """Every tunable of the factor-graph back end (units in the names).

    Keyframes:
        keyframe_rate_hz: keyframes between GPS epochs, Hz (GPS epochs are always keyframes).
            1 Hz (the GPS rate of the simulated and the paper's receivers): keyframes at the
            GPS epochs only, and at 1 Hz through outages. Measured against 2 Hz on the five
            scenarios: half the solver cost and no worse relative CEP95 (the IMU bridges a
            second as well as half a second).
        keyframe_merge_s: a GPS fix this close (s) to the last keyframe attaches to it.
        fix_attach_s: a fix at most this long (s) after the committed keyframe, when that
            keyframe holds no fix, goes onto it, moved back by the antenna velocity times
            the difference (sigma grown by fix_attach_vel_sigma_mps, m/s, times it): a
            keyframe of its own would make a few-hundredths IMU interval that ISAM2 cannot
            factor beside the others (a jittering 20 Hz receiver, the first fix after an
            outage between scheduled keyframes).
        lag_s: fixed-lag window of the online smoother, s.
        marginalize_step_s: key timestamps are quantized to this step (s), so old keys are
            marginalized in groups and the window spans lag_s to lag_s + step. GTSAM's
            fixed-lag smoother re-orders the whole window whenever it marginalizes; doing
            that once per step instead of every keyframe keeps updates incremental; the
            update that marginalizes marks most of the window, so ISAM2 re-linearizes all of
            it (every custom factor's Python callback): 5 s does that every fifth update at
            1 Hz (measured 17 % less solver time than 2 s, same accuracy). 0: exact.

    IMU (CombinedImuFactor; continuous-time densities):
        accel_noise_mps2_rthz, gyro_noise_radps_rthz: white noise densities.
        accel_bias_rw_mps3_rthz, gyro_bias_rw_radps2_rthz: bias random walks.
        integration_sigma_m: preintegration position integration noise density.
        init_accel_bias_sigma_mps2, init_gyro_bias_sigma_radps: bias priors at start.
        imu_integration_step_s: IMU samples are averaged over this step (s) before
            preintegration (tractor dynamics are slow; 0: every sample). 0.1: the same
            relative CEP95 as 0.04 on the five drives x three seeds, 5 % less online time.
        imu_max_gap_s: an IMU silence longer than this (s) switches the interval to the
            constant-velocity motion model.
        attitude_sigma_rad: roll/pitch from the front end as an attitude factor, rad.
        attitude_needs_speed: at a dead-reckoning keyframe (no fix for
            dead_reckoning_after_s) whose interval had no speed sensor's reading (and not
            at standstill) the attitude sigma is hypot(attitude_sigma_rad, k a/g),
            a the low-passed forward/lateral acceleration of the committed keyframes: the front
            end's attitude filter levels on the specific force and compensates the
            vehicle's acceleration only with a speed (without one its pitch is off by a/g,
            6 deg at 1 m/s^2). At a fixed 0.02 rad that pull made the smoother take the
            acceleration for gravity: a car accelerating to 12 m/s in a 30 s outage (stress
            car-streets, seed 10001) was read at 4 m/s, 90 m behind. Dropping the factor
            instead cost the slow rover (0.4 m/s: a/g is small there) its tilt: solver
            resets and 17 m in its outage. With the heading unknown (a parked start) the
            predicted acceleration means nothing and the sigma stays attitude_sigma_rad.
            With fixes the sigma stays too (their velocities pin the tilt; the hand-held
            walk's fg-batch rel CEP95 was 1.84 m with it, 3.02 m grown there as well).
        attitude_aided_periods: ... "with fixes": the last fix at most this many fix
            intervals old (the keyframe period or the receiver's last fix gap, the longer;
            at most dead_reckoning_after_s). At dead_reckoning_after_s (3 s) the first
            seconds of an outage kept the tight factor while the car accelerated at
            1.5 m/s^2 (the front end's pitch 8 deg off): 1.4 deg of pitch error, 29 m in
            the 30 s outage of stress car-streets-outage 10001 (21 m at 1.5).
        attitude_filter_memory_s: the front end's filter carries that error for about this
            long (s; 2 / its 0.25 rad/s crossover): a is low-passed over it (a rough-terrain
            rover's jitter averages out, a car's braking does not), and k = sqrt(memory /
            keyframe period) since the keyframes within it share one error (else they
            average a bias down as if it were noise).
        attitude_max_sigma_rad: ... and at most this (rad).

    GPS position (colored-noise states per horizontal axis):
        colored_noise: model the receiver's colored error as states (False: white only).
        gps_bias_state: with colored_noise, one more state per axis for the receiver's
            per-run constant bias (``bias_sigma_m``; see agrinav_fg.colored).
        gps_sigma_m: white horizontal sigma, m (None: the receiver's white_noise_sigma_m,
            0.3 m at mean HDOP). 0.6 is measured: on the five drives x three seeds (180 s)
            0.6 was 0.06 m better in mean relative CEP95 than 0.3 (the per-keyframe model
            leaves some colored error unexplained; 1.2 trades the field drives for the road).
            Either sigma holds at the middle of the receiver's HDOP range: a fix's is scaled
            by its HDOP (GraphBuilder.hdop_factor; issue 11.3).
        gps_white_only_sigma_m: horizontal sigma when colored_noise is False, m (None: the
            receiver's stationary colored sigma combined with its white sigma).
        gps_up_sigma_m: vertical sigma, m (None: the receiver's altitude_sigma_m).
        gps_huber_k: Huber threshold on the whitened GPS residual (sigmas).
        gps_max_age_s: fixes repeated longer than this (s) are skipped (counted).
        gps_thin_to_keyframes: a receiver faster than the keyframes (10 Hz) has its fixes
            and velocities thinned to about one per keyframe period (counted): its fixes
            come from one tracking loop and navigation filter and are not independent
            (agrinav.preprocess.gps.rate_sigma_factor), and every fix a keyframe put 0.1 s
            IMU factors into the window, which ISAM2 could not factor ("indeterminate
            linear system" at every update: a 10 Hz road run reset 1,135 times in 120 s
            and drifted 150 m). The used fixes' white sigma is multiplied by the rate
            factor of the keyframe period against the receiver's ``white_decorrelation_s``.
        colored_eig_floor: relative eigenvalue floor for the colored-noise covariances
            (their Qd is nearly rank one over a short step, and the bias state has no
            driving noise at all). 1e-5: at 1e-7 a chain restarted after a solver reset
            at 2 Hz keyframes threw "indeterminate linear system" each time its first keys
            were marginalized (every lag + step); same accuracy on the five drives.

    Velocity and heading:
        gps_vel_sigma_mps: GPS velocity sigma along the course, m/s (0.1: the receiver's
            0.08 m/s speed sigma, rounded up; 0.3 left the radar scale and wheel slip states
            loosely tied and the field drives up to 0.7 m worse in relative CEP95). Across
            the course the speed times the receiver's course sigma is added (2 deg: 0.34
            m/s at road speed; an isotropic 0.1 there drifted the road track 5 m sideways).
        course_sigma_rad: GPS course heading sigma, rad (None: the receiver's).
        course_min_speed_mps: course is used above this GPS speed, m/s.
        course_delay_sigma_s: uncertainty of the stream's GPS velocity delay, s; the course
            and velocity sigmas grow with the turn rate times this, the velocity's along the
            course also with the acceleration times this (starting off on parallel-ii, a
            delay 0.17 s off read 0.07 m/s slow and the speed-scale states kept it: seed 3
            relative CEP95 2.01 -> 1.91 m, mean of five drives x three seeds 0.02 m better).
        course_share_inflation: one course measurement feeds two factors (the velocity
            across the course and the heading), so each takes its course noise times this
            (sqrt 2: half the information each, not twice). Measured against 1 on the five
            drives x three seeds: 0.02 m better in mean relative CEP95, road seed 3 3.34 ->
            2.86 m.
        wheel_sigma_mps, radar_sigma_mps: forward speed sigmas, m/s.
        speed_huber_k: Huber threshold on speed residuals (sigmas).
        speed_scale_states: per keyframe a key ``s_k`` = [wheel factor, radar factor]
            (dimensionless) that multiplies the wheel (slip: it over-reads 2-10 % in the
            field) and the radar (scale error) readings in the speed rows, a random walk
            between keyframes. The radar ties the wheel factor, GPS velocity the radar's.
            False: no states, speeds weighted by speed_scale_sigma alone.
        wheel_scale_prior_sigma, radar_scale_prior_sigma: prior sigmas of the factors
            around 1 at the first keyframe.
        wheel_scale_rw_per_rths, radar_scale_rw_per_rths: their random walks, per sqrt(s)
            (slip changes with the soil within tens of seconds; the radar scale hardly).
        speed_scale_sigma: relative sigma of speed errors proportional to speed that the
            states leave (a speed's sigma is hypot(base, speed_scale_sigma * speed)); about
            0.1 without the states.
        radar_scale_sigma: the same for the radar (None: speed_scale_sigma).
        nhc_lateral_sigma_mps, nhc_vertical_sigma_mps: non-holonomic constraint, m/s.
            Lateral 1.0 (was 0.1) is measured, not derived: the simulated tractor origin has
            no lateral speed, yet 0.1 cost 0.2-0.6 m of relative CEP95 on every drive
            (0.3: half of that); a tight constraint at the newest keyframe, whose GPS
            velocity arrives a delay later, turns heading error into cross-track drift.
            Re-measured after the GPS velocity got its along/across noise and the lever-arm
            rates lost the gyro bias: 0.1 and 0.3 are still worse on the road (+0.6 and
            +0.4 m at seed 3) and no better on the field drives.
        nhc_lateral_dr_sigma_mps: the lateral sigma (m/s) once a fix is late (the attitude's
            "with fixes" test, attitude_aided_periods; not at a chain's first keyframe,
            which holds a fix): without fixes the delayed GPS velocity no longer pulls the
            heading, and a wheeled vehicle hardly slips sideways. At 1.0 the velocity a turn
            left in the IMU's integration (an accelerometer scale error times the turn's
            lateral acceleration) stayed after the turn and drove the track sideways.
            Largest error in the 30 s outage, 1.0 / 0.3 / 0.2 / 0.1 m/s: stress
            car-streets-outage 10000 17.5 / 12.4 / 10.6 / 9.7 m, 10001 21.1 / 12.0 / 9.6 /
            6.9 m; the hand-held walk 16.7 / 15.0 / 14.7 / 13.3 m; but the slow rover
            (canada-rover-hi204e-outage, 0.3 m/s) 8.2 / 7.9 / 8.8 / 12.0 m: 0.2 holds a car
            and leaves a rover's slip some room.
        zupt: zero velocity at standstill, always (in place of the keyframe's speed and
            non-holonomic rows: all three body axes at the origin, zupt_sigma_mps): a
            keyframe is still when every speed sensor's mean since the last keyframe is
            below still_speed_mps (m/s) and a recent GPS speed (if any) below
            still_gps_speed_mps; without speed sensors, a GPS speed below it from a
            receiver whose delay is at most 0.3 s (a delayed course still reads 0 for the
            first seconds of a start) with the gyro below still_gyro_radps (rad/s).
            Parked, the lateral constraint (1 m/s) left 0.3 m/s of wander in the speed.
        mag_sigma_rad: calibrated magnetometer heading sigma, rad.
        delay_refit: re-fit the GPS course delay from the smoother's heading track
            (agrinav_fg.delay); the stream's delay is used until a turn pins the fit.
        delay_window_s: courses and headings of this long (s) enter a fit ...
        delay_refit_period_s: ... made every this many seconds (s) ...
        delay_search_s: ... over 0 s to the stream's delay + this (s, 0.05 s steps: from 0,
            since the stream's receiver may not be the one that recorded: field-stress
            names the HI-204E's 2 s for a receiver with none, and a search of +- 1 s
            around 2 s never reached it) ...
        delay_min_turn_rad: ... and pinned only when the heading turned this much (rad)
        delay_min_delta_chi2: ... and the residual sum of squares rises by this many
            variances 0.3 s either side of the best delay (4: a two-sigma decision, made
            again every second; 9 pinned the around-field turn only after it, 4 during it).
        mag_huber_k: Huber threshold on magnetometer residuals (sigmas).

    Motion model without IMU (GPS-only runs, IMU gaps):
        cv_accel_psd_m2ps3: white acceleration PSD of the constant-velocity model.
        cv_yaw_psd_rad2ps: heading random-walk PSD.
        cv_tilt_psd_rad2ps: roll/pitch random-walk PSD.
        level_sigma_rad: roll/pitch prior around level when no IMU attitude exists, rad.

    Start-up and recovery:
        init_pos_sigma_m, init_vel_sigma_mps, init_heading_sigma_rad, init_tilt_sigma_rad:
            priors on the first keyframe.
        init_min_displacement_m: heading from GPS displacement needs this distance, m.
        init_max_displacement_age_s: ...within this time, s.
        dead_reckoning_after_s: no GPS fix used for this long (s) flags dead reckoning.
        unknown_heading_start_s: fixes without any heading for this long (s; a parked
            vehicle without magnetometer) start the smoother with the heading unknown
            (prior sigma pi): positions are estimated, the heading is reported as NaN until
            its marginal sigma is below heading_known_sigma_rad (rad), and the first GPS
            course above course_min_speed_mps restarts the chain with it (an event).
        give_up_after_s: inputs for this long (s) without an estimate make a GAVE_UP
            event (online: the engine says so instead of staying silent).

    Integrity (agrinav_fg.integrity; every restart is a BackendEvent in ``events``):
        divergence_check: test committed keyframes against the fixes and the GPS speed.
        nis_gate_2dof, nis_gate_1dof: position and speed NIS gates (99.9 % chi-square).
        divergence_s: outside the gate at every epoch for this long (s, >= 3 epochs) is a
            divergence: the smoother restarts from the receiver at the next fix.
        nis_window, nis_window_mean: mean position NIS over this many fixes above this
            limit is the same (10 fixes: the 99.9 % quantile of a mean of 2-dof NIS is 4.5;
            6 leaves room for the colored error's correlation).
        speed_scale_bound: a speed-scale state (wheel slip, radar scale) further than this
            from 1 is a divergence too (a 30 % scale error is a broken sensor or a
            runaway estimate, not slip): restart from the receiver with the scales at 1.
        divergence_speed_sigma_mps: speed gate's sigma beside the GPS speed sigma, m/s
            (the delay's uncertainty times the acceleration, lever-arm turn terms).

    Solver:
        relinearize_rot_rad, relinearize_pos_m, relinearize_vel_mps,
        relinearize_accel_bias_mps2, relinearize_gyro_bias_radps: ISAM2 relinearization
            thresholds per variable type.
        relinearize_skip: ISAM2 checks for relinearization every this many updates (every
            update re-solves; the Jacobians of the custom factors, Python callbacks, are
            recomputed only on these). 10: same accuracy as 1 on the scenarios, ~30 % less
            time.
        wildfire_threshold: ISAM2 stops propagating solution changes smaller than this.
        marginal_sigma: compute the keyframes' marginal covariance (sigma_en_m; False: NaN).
        sigma_period_s: ... at most every this many seconds (s; 0: every keyframe); the
            keyframes in between report the last one. The marginal is the costliest query
            of an update.
        batch_max_iterations: Gauss-Newton iterations of the batch pass.
    """

    keyframe_rate_hz: float = 1.0
    keyframe_merge_s: float = 0.02
    fix_attach_s: float = 0.25
    fix_attach_vel_sigma_mps: float = 0.5
    lag_s: float = 10.0
    marginalize_step_s: float = 5.0

    accel_noise_mps2_rthz: float = 0.03
    gyro_noise_radps_rthz: float = 0.003
    accel_bias_rw_mps3_rthz: float = 1e-3
    gyro_bias_rw_radps2_rthz: float = 1e-4
    integration_sigma_m: float = 1e-3
    init_accel_bias_sigma_mps2: float = 0.2
    init_gyro_bias_sigma_radps: float = 0.02
    imu_max_gap_s: float = 0.25
    imu_integration_step_s: float = 0.1
    attitude_sigma_rad: float = 0.02
    attitude_needs_speed: bool = True
    attitude_filter_memory_s: float = 8.0
    attitude_max_sigma_rad: float = 0.5
    attitude_aided_periods: float = 1.5

    colored_noise: bool = True
    gps_bias_state: bool = True
    gps_sigma_m: float | None = 0.6
    gps_white_only_sigma_m: float | None = None
    gps_up_sigma_m: float | None = None
    gps_huber_k: float = 3.0
    gps_max_age_s: float = 1.5
    gps_thin_to_keyframes: bool = True
    colored_eig_floor: float = 1e-5

    gps_vel_sigma_mps: float = 0.1
    course_sigma_rad: float | None = None
    course_min_speed_mps: float = 1.0
    course_delay_sigma_s: float = 0.4
    course_share_inflation: float = math.sqrt(2.0)
    wheel_sigma_mps: float = 0.25
    radar_sigma_mps: float = 0.15
    speed_huber_k: float = 1.5
    speed_scale_states: bool = True
    wheel_scale_prior_sigma: float = 0.1
    radar_scale_prior_sigma: float = 0.03
    wheel_scale_rw_per_rths: float = 3e-3
    radar_scale_rw_per_rths: float = 1e-4
    speed_scale_sigma: float = 0.02
    radar_scale_sigma: float | None = None
    nhc_lateral_sigma_mps: float = 1.0
    nhc_lateral_dr_sigma_mps: float = 0.2
    nhc_vertical_sigma_mps: float = 0.1
    zupt: bool = True
    zupt_sigma_mps: float = 0.02
    still_speed_mps: float = 0.05
    still_gps_speed_mps: float = 0.2
    still_gyro_radps: float = 0.01
    mag_sigma_rad: float = math.radians(7.0)
    delay_refit: bool = True
    delay_window_s: float = 60.0
    delay_refit_period_s: float = 2.0
    delay_search_s: float = 1.0
    delay_min_turn_rad: float = 0.3
    delay_min_delta_chi2: float = 4.0
    mag_huber_k: float = 1.5

    cv_accel_psd_m2ps3: float = 0.5
    cv_yaw_psd_rad2ps: float = 0.05
    cv_tilt_psd_rad2ps: float = 1e-3
    level_sigma_rad: float = 0.1

    init_pos_sigma_m: float = 10.0
    init_vel_sigma_mps: float = 1.0
    init_heading_sigma_rad: float = 0.3
    init_tilt_sigma_rad: float = 0.05
    init_min_displacement_m: float = 3.0
    init_max_displacement_age_s: float = 10.0
    dead_reckoning_after_s: float = 3.0
    unknown_heading_start_s: float = 10.0
    heading_known_sigma_rad: float = 0.35
    give_up_after_s: float = 30.0

    divergence_check: bool = True
    nis_gate_2dof: float = 13.82
    nis_gate_1dof: float = 10.83
    divergence_s: float = 10.0
    nis_window: int = 10
    nis_window_mean: float = 6.0
    divergence_speed_sigma_mps: float = 0.5
    speed_scale_bound: float = 0.3

    relinearize_rot_rad: float = 0.005
    relinearize_pos_m: float = 0.1
    relinearize_vel_mps: float = 0.05
    relinearize_accel_bias_mps2: float = 0.01
    relinearize_gyro_bias_radps: float = 0.001
    relinearize_skip: int = 10
    wildfire_threshold: float = 1e-5
    marginal_sigma: bool = True
    sigma_period_s: float = 5.0
    batch_max_iterations: int = 30

    def __post_init__(self) -> None:
        check_nonnegative_numbers(self)
        for name in ("keyframe_rate_hz", "lag_s", "imu_max_gap_s"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"FgConfig: '{name}' must be > 0, got {getattr(self, name)}")
        if self.lag_s < 2.0 / self.keyframe_rate_hz:
            raise ConfigError(f"FgConfig: lag_s={self.lag_s} s must span at least two keyframe "
                              f"periods ({2.0 / self.keyframe_rate_hz:.3g} s)")
        if self.relinearize_skip < 1 or self.batch_max_iterations < 1:
            raise ConfigError("FgConfig: relinearize_skip and batch_max_iterations must be >= 1")

    @property
    def keyframe_period_s(self) -> float:
        return 1.0 / self.keyframe_rate_hz
