"""The smoother's graph builder: keyframes i -> j and their measurements -> factors, values
and key timestamps. Pure: it holds only the run's constant geometry and noise levels; which
keyframe comes when, and what the solver does with the factors, is the engine's
(``agrinav_fg.online``).

Factors: CombinedImuFactor between keyframes (or a constant-velocity model when there is no
IMU or it went silent), the colored-noise transition (exact Phi, Qd; a linear container
factor), a roll/pitch attitude factor, one body-velocity factor per keyframe holding the
non-holonomic constraint and the wheel and radar speeds (each a line fitted to the samples
since the last keyframe, read at the keyframe, times its scale factor in ``S(k)``; the
factors are a random walk between keyframes), GPS position with the antenna lever arm, GPS
velocity and course at ``t - delay`` (interpolated between the bracketing keyframes; the
velocity's noise is the speed sigma along the course and speed times the course sigma
across it; both grow with the turn rate times the delay's uncertainty, the along one also
with the acceleration), and the magnetometer heading. Robust (Huber) noise on GPS position,
velocity and course, speeds and magnetometer. The lever-arm terms (omega x r) use the gyro
minus the keyframe's bias estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from agrinav.config import ReceiverModel, VehicleConfig
from agrinav.frames import rot_x, rot_y, wrap_angle
from agrinav.preprocess.gps import rate_sigma_factor
from agrinav.stream import GpsPositionRecord, GpsVelocityRecord, SpeedSource
from agrinav.trajectory import Estimate
from agrinav_fg import factors as fac
from agrinav_fg.colored import ColoredNoiseModel
from agrinav_fg.config import FgConfig
from agrinav_fg.keys import B, C, S, V, X

MIN_HDOP_FACTOR = 0.5
"""A fix's white sigma is at least this share of the model's (an HDOP far below the
receiver's range is no licence to trust a fix more than twice as much)."""


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more on 3-vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@dataclass
class KeyframeState:
    """A keyframe's latest estimate (at-time after its update, smoothed later)."""

    index: int
    t_s: float
    pose: gtsam.Pose3
    vel_enu_mps: np.ndarray
    bias: gtsam.imuBias.ConstantBias | None
    colored: np.ndarray | None
    omega_radps: np.ndarray
    sigma_en_m: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    speed_scale: np.ndarray | None = None  # [wheel, radar] factors (dimensionless)
    heading_sigma_rad: float = float("nan")  # marginal heading sigma (NaN: not computed)


@dataclass
class OpenKeyframe:
    """A keyframe built but not yet handed to the solver: its factors, initial values and
    key timestamps (s), and its predicted state."""

    index: int
    t_s: float
    factors: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stamps: dict[int, float]
    state: KeyframeState
    gps_used: bool = False
    fix_enu_m: np.ndarray | None = None  # the antenna fix it holds, m
    gyro_turn_rad: float = float("nan")  # the gyro's heading change since the last, rad


@dataclass(frozen=True)
class UnaryInputs:
    """What a keyframe's own factors read: the IMU unit's roll and pitch (rad; None: none
    at this keyframe), the speed rows (see :func:`speed_rows`) and a magnetometer heading
    (rad; None: none); ``still``: the keyframe is at standstill."""

    roll_pitch_rad: tuple[float, float] | None
    speeds: tuple[list[int], list[float], list[float], list[int]]
    mag_heading_rad: float | None
    still: bool = False  # at standstill: zero velocity on all three body axes
    attitude_sigma_rad: float | None = None  # the roll/pitch sigma (None: FgConfig's)
    nhc_lateral_sigma_mps: float | None = None  # the lateral NHC sigma (None: FgConfig's)


def speed_rows(samples_by_source: dict[SpeedSource, list[tuple[float, float]]], t_s: float,
               cfg: FgConfig) -> tuple[list[int], list[float], list[float], list[int]]:
    """Forward-speed rows for a keyframe at ``t_s``: per sensor, the samples (t s, m/s) since
    the last keyframe fitted by a line and read at ``t_s`` (no half-interval lag). Returns
    rows, speeds (m/s), sigmas (m/s) and each row's speed-scale index (0 wheel, 1 radar)."""
    rows: list[int] = []
    meas: list[float] = []
    sig: list[float] = []
    which: list[int] = []
    for src, samples in samples_by_source.items():
        if not samples:
            continue
        arr = np.asarray(samples)
        ts, vs = arr[:, 0], arr[:, 1]
        v = float(vs.mean())
        span = float(ts[-1] - ts[0])
        if len(ts) >= 4 and span > 0.2 * cfg.keyframe_period_s:
            tc = ts - ts.mean()
            slope = float(tc @ (vs - v)) / float(tc @ tc)  # least-squares line
            v += slope * (t_s - float(ts.mean()))
        rows.append(0)
        meas.append(v)
        which.append(0 if src is SpeedSource.WHEEL else 1)
        base = cfg.wheel_sigma_mps if src is SpeedSource.WHEEL else cfg.radar_sigma_mps
        # slip and radar scale errors are proportional to speed and slow: weight them
        # so that GPS keeps the along-track position at road speeds
        scale = cfg.speed_scale_sigma if src is SpeedSource.WHEEL or \
            cfg.radar_scale_sigma is None else cfg.radar_scale_sigma
        sig.append(math.hypot(base, scale * v))
    return rows, meas, sig, which


def origin_estimate(st: KeyframeState, imu_lever_arm_m: np.ndarray,
                    dead_reckoning: bool, heading_known: bool = True) -> Estimate:
    """A keyframe's state moved from the IMU point to the tractor origin (lever arm
    ``imu_lever_arm_m``, tractor frame, m); heading NaN when not ``heading_known``."""
    r = st.pose.rotation().matrix()
    origin = st.pose.translation() - r @ imu_lever_arm_m
    vel = st.vel_enu_mps + r @ cross3(st.omega_radps, -imu_lever_arm_m)
    return Estimate(st.t_s, np.asarray(origin, dtype=float), np.asarray(vel, dtype=float),
                    fac.heading_of(r) if heading_known else float("nan"), st.sigma_en_m,
                    bool(dead_reckoning))


def position_sigma_en_m(pose: gtsam.Pose3, cov: np.ndarray) -> np.ndarray:
    """East/North sigma (m, (2,)) of a pose's marginal covariance ``cov`` (6 x 6, GTSAM's
    tangent: rotation then translation in body axes)."""
    r = pose.rotation().matrix()
    c_enu = r @ cov[3:, 3:] @ r.T
    return np.sqrt(np.maximum(np.diag(c_enu)[:2], 0.0))


def _diag(sigmas: list[float]) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas))


class GraphBuilder:
    """Factors of one run's keyframes (geometry and noise levels fixed at construction).

    Args:
        cfg: tunables.  vehicle: lever arms.  receiver: the receiver's error model.
    """

    def __init__(self, cfg: FgConfig, vehicle: VehicleConfig, receiver: ReceiverModel) -> None:
        self.cfg = cfg
        self.r_imu = np.asarray(vehicle.imu_lever_arm_m, dtype=float)
        self.r_ant = np.asarray(vehicle.gps_antenna_m, dtype=float)
        self.l_ant = self.r_ant - self.r_imu  # antenna relative to the IMU point
        self.colored = ColoredNoiseModel(receiver, cfg.colored_eig_floor, cfg.gps_bias_state) \
            if cfg.colored_noise else None
        if cfg.colored_noise:
            sig_h = cfg.gps_sigma_m if cfg.gps_sigma_m is not None \
                else receiver.white_noise_sigma_m
        else:
            sig_h = cfg.gps_white_only_sigma_m if cfg.gps_white_only_sigma_m is not None \
                else float(np.hypot(receiver.x.stationary_sigma_m(), receiver.white_noise_sigma_m))
        # fixes closer than the receiver's decorrelation time are not independent; the
        # engine uses about one per keyframe period (FgConfig gps_thin_to_keyframes)
        rate = rate_sigma_factor(cfg.keyframe_period_s, receiver.white_decorrelation_s) \
            if cfg.gps_thin_to_keyframes else 1.0
        self.gps_sigma_h = max(float(sig_h), 0.05) * rate
        lo, hi = receiver.hdop_range
        self.hdop_ref = max(0.5 * (float(lo) + float(hi)), 0.1)  # the HDOP of the white sigma
        self.gps_sigma_u = float(cfg.gps_up_sigma_m if cfg.gps_up_sigma_m is not None
                                 else max(receiver.altitude_sigma_m, 0.5))
        self.course_sigma = float(cfg.course_sigma_rad if cfg.course_sigma_rad is not None
                                  else math.radians(max(receiver.course_sigma_deg, 0.2)))

    # ------------------------------------------------------------------ keyframes

    def start_pose(self, heading_rad: float, roll_rad: float, pitch_rad: float,
                   antenna_enu_m: np.ndarray) -> gtsam.Pose3:
        """The IMU-point pose whose antenna is at ``antenna_enu_m`` (m) with these angles."""
        rot = gtsam.Rot3.Ypr(heading_rad, pitch_rad, roll_rad)
        pos = np.asarray(antenna_enu_m, dtype=float) - rot.matrix() @ self.l_ant
        return gtsam.Pose3(rot, pos)

    def first_keyframe(self, index: int, t_s: float, stamp_s: float, pose: gtsam.Pose3,
                       vel_enu_mps: np.ndarray, bias: gtsam.imuBias.ConstantBias | None,
                       colored: np.ndarray | None, speed_scale: np.ndarray | None,
                       heading_sigma_rad: float, imu_mode: bool,
                       omega_radps: np.ndarray) -> OpenKeyframe:
        """The first keyframe of a (new) smoother: priors on every key (the keyframe's own
        factors: :meth:`add_unary`). ``bias``, ``colored``, ``speed_scale`` None: their
        start-up values."""
        cfg = self.cfg
        f = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        stamps: dict[int, float] = {}
        xs, vs = X(index), V(index)
        tilt = cfg.init_tilt_sigma_rad if imu_mode else cfg.level_sigma_rad
        f.add(gtsam.PriorFactorPose3(xs, pose, _diag(
            [tilt, tilt, heading_sigma_rad] + [cfg.init_pos_sigma_m] * 3)))
        f.add(gtsam.PriorFactorVector(vs, vel_enu_mps, gtsam.noiseModel.Isotropic.Sigma(
            3, cfg.init_vel_sigma_mps)))
        vals.insert(xs, pose)
        vals.insert(vs, vel_enu_mps)
        stamps[xs] = stamps[vs] = stamp_s
        if imu_mode:
            bias = bias if bias is not None else gtsam.imuBias.ConstantBias()
            bk = B(index)
            f.add(gtsam.PriorFactorConstantBias(bk, bias, _diag(
                [cfg.init_accel_bias_sigma_mps2] * 3 + [cfg.init_gyro_bias_sigma_radps] * 3)))
            vals.insert(bk, bias)
            stamps[bk] = stamp_s
        if self.colored is not None:
            colored = colored if colored is not None else np.zeros(self.colored.dim)
            ck = C(index)
            f.add(gtsam.PriorFactorVector(ck, colored, gtsam.noiseModel.Gaussian.Covariance(
                self.colored.stationary_covariance())))
            vals.insert(ck, colored)
            stamps[ck] = stamp_s
        if cfg.speed_scale_states:
            speed_scale = np.ones(2) if speed_scale is None else speed_scale
            sk = S(index)
            f.add(gtsam.PriorFactorVector(sk, speed_scale, _diag(
                [cfg.wheel_scale_prior_sigma, cfg.radar_scale_prior_sigma])))
            vals.insert(sk, speed_scale)
            stamps[sk] = stamp_s
        st = KeyframeState(index, t_s, pose, vel_enu_mps, bias, colored, omega_radps,
                           speed_scale=speed_scale)
        return OpenKeyframe(index, t_s, f, vals, stamps, st)

    def next_keyframe(self, prev: KeyframeState, index: int, t_s: float, stamp_s: float,
                      pim: gtsam.PreintegratedCombinedMeasurements | None, imu_mode: bool,
                      omega_radps: np.ndarray) -> OpenKeyframe:
        """Keyframe ``index`` at ``t_s`` linked to ``prev``: the IMU factor over ``pim``
        (None: the constant-velocity model, with a bias random walk in IMU mode), the
        colored-noise and speed-scale transitions; values predicted from ``prev``."""
        cfg = self.cfg
        i, j = prev.index, index
        dt = t_s - prev.t_s
        f = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        xi, vi, xj, vj = X(i), V(i), X(j), V(j)
        bias = prev.bias
        if pim is not None:
            f.add(gtsam.CombinedImuFactor(xi, vi, xj, vj, B(i), B(j), pim))
            nav = pim.predict(gtsam.NavState(prev.pose, prev.vel_enu_mps), bias)
            pose, vel = nav.pose(), np.asarray(nav.velocity(), dtype=float)
        else:
            f.add(fac.cv_motion_factor(xi, vi, xj, vj, dt, cfg.cv_accel_psd_m2ps3))
            sd = math.sqrt(max(dt, 1e-3))
            f.add(gtsam.BetweenFactorPose3(xi, xj, gtsam.Pose3(), _diag(
                [math.sqrt(cfg.cv_tilt_psd_rad2ps) * sd] * 2
                + [math.sqrt(cfg.cv_yaw_psd_rad2ps) * sd] + [1e3] * 3)))
            pose = gtsam.Pose3(prev.pose.rotation(), prev.pose.translation()
                               + prev.vel_enu_mps * dt)
            vel = prev.vel_enu_mps.copy()
            if imu_mode:
                f.add(gtsam.BetweenFactorConstantBias(
                    B(i), B(j), gtsam.imuBias.ConstantBias(), _diag(
                        [cfg.accel_bias_rw_mps3_rthz * sd] * 3
                        + [cfg.gyro_bias_rw_radps2_rthz * sd] * 3)))
        vals.insert(xj, pose)
        vals.insert(vj, vel)
        stamps = {xj: stamp_s, vj: stamp_s}
        if imu_mode:
            vals.insert(B(j), bias)
            stamps[B(j)] = stamp_s
        colored = None
        if self.colored is not None:
            phi, qd = self.colored.transition(dt)
            f.add(fac.colored_between_factor(C(i), C(j), phi, qd))
            colored = phi @ prev.colored
            vals.insert(C(j), colored)
            stamps[C(j)] = stamp_s
        scale = prev.speed_scale
        if scale is not None:
            sd = math.sqrt(max(dt, 1e-3))
            f.add(fac.speed_scale_between_factor(
                S(i), S(j),
                np.array([cfg.wheel_scale_rw_per_rths * sd, cfg.radar_scale_rw_per_rths * sd])))
            vals.insert(S(j), scale)
            stamps[S(j)] = stamp_s
        st = KeyframeState(j, t_s, pose, vel, bias, colored, omega_radps, speed_scale=scale)
        return OpenKeyframe(j, t_s, f, vals, stamps, st)

    def add_unary(self, f: gtsam.NonlinearFactorGraph, st: KeyframeState, imu_mode: bool,
                  inputs: UnaryInputs) -> None:
        """Attitude, forward speeds with the non-holonomic constraint, and magnetometer
        factors of keyframe ``st`` into ``f``."""
        cfg = self.cfg
        xs, vs = X(st.index), V(st.index)
        if imu_mode and inputs.roll_pitch_rad is not None:
            roll, pitch = inputs.roll_pitch_rad
            # the tractor's up axis seen in tractor axes: (Rx(roll)^T Ry(pitch)^T) e_z
            b_up = (rot_x(roll).T @ rot_y(pitch).T)[:, 2]
            f.add(gtsam.AttitudeFactorPose3(xs, gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
                                            gtsam.noiseModel.Isotropic.Sigma(
                                                2, cfg.attitude_sigma_rad
                                                if inputs.attitude_sigma_rad is None
                                                else inputs.attitude_sigma_rad),
                                            gtsam.Unit3(b_up)))
        elif not imu_mode:
            f.add(gtsam.AttitudeFactorPose3(xs, gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
                                            gtsam.noiseModel.Isotropic.Sigma(
                                                2, cfg.level_sigma_rad),
                                            gtsam.Unit3(np.array([0.0, 0.0, 1.0]))))
        if inputs.still:
            # zero velocity at the origin: the speed rows (0 +- noise) and the non-holonomic
            # ones replaced by one tight constraint, no scale (0 times any scale is 0)
            rows, meas, sig, which = [0, 1, 2], [0.0] * 3, [cfg.zupt_sigma_mps] * 3, []
            n_speed = 0
        else:
            rows, meas, sig, which = (list(a) for a in inputs.speeds)
            n_speed = len(rows)
            rows += [1, 2]
            meas += [0.0, 0.0]
            lat = cfg.nhc_lateral_sigma_mps if inputs.nhc_lateral_sigma_mps is None \
                else inputs.nhc_lateral_sigma_mps
            sig += [lat, cfg.nhc_vertical_sigma_mps]
        scaled = st.speed_scale is not None and n_speed > 0
        f.add(fac.body_velocity_factor(
            xs, vs, cross3(st.omega_radps, -self.r_imu), rows, np.array(meas),
            np.array(sig), cfg.speed_huber_k if n_speed else None,
            S(st.index) if scaled else None, which + [-1, -1] if scaled else None))
        if inputs.mag_heading_rad is not None:
            f.add(fac.heading_factor(xs, inputs.mag_heading_rad, cfg.mag_sigma_rad,
                                     cfg.mag_huber_k))

    # ------------------------------------------------------------------ GPS

    def hdop_factor(self, hdop: float) -> float:
        """The white horizontal sigma's factor for a fix's HDOP (issue 11.3): the white
        error is the DOP times the range noise, and the receiver model's white sigma holds
        at the middle of its HDOP range; at least ``MIN_HDOP_FACTOR``; 1 without an HDOP
        (NaN or not > 0)."""
        if not hdop > 0.0 or not math.isfinite(hdop):
            return 1.0
        return max(hdop / self.hdop_ref, MIN_HDOP_FACTOR)

    def gps_position_factor(self, index: int, m: GpsPositionRecord,
                            extra_sigma_m: float = 0.0) -> gtsam.CustomFactor:
        """A fix on keyframe ``index`` (antenna lever arm, colored-noise states); the white
        horizontal sigma times :meth:`hdop_factor`; a stale fix's sigma grows by 2 m per
        second of age; ``extra_sigma_m`` (m) is added to the
        horizontal sigma in quadrature (a fix moved to the keyframe's time)."""
        sig_h = float(np.sqrt((self.gps_sigma_h * self.hdop_factor(m.hdop)) ** 2
                              + (2.0 * m.age_s) ** 2 + extra_sigma_m ** 2))
        col = self.colored
        return fac.gps_position_factor(
            X(index), C(index) if col is not None else None, self.l_ant,
            col.c_e if col else np.zeros(1), col.c_n if col else np.zeros(1),
            m.pos_enu_m, np.array([sig_h, sig_h, self.gps_sigma_u]), self.cfg.gps_huber_k)

    def antenna_enu_m(self, st: KeyframeState) -> np.ndarray:
        """The antenna's ENU position (m) of a keyframe state."""
        return st.pose.translation() + st.pose.rotation().matrix() @ self.l_ant

    def fix_variance_m2(self) -> float:
        """A fix's error variance per horizontal axis against the truth (m^2): white,
        colored and per-run bias parts."""
        v = self.gps_sigma_h ** 2
        if self.colored is not None:
            v += float(np.mean(self.colored.stationary_sigma_en_m() ** 2))
            v += self.colored.receiver.bias_sigma_m ** 2
        return v

    def course_sigma_at(self, speed_mps: float) -> float:
        """Course noise (rad) at a GPS speed (m/s): the receiver's sigma, growing as
        1/speed below 1 m/s (a slow receiver's course is mostly noise)."""
        return min(self.course_sigma * max(1.0, 1.0 / max(speed_mps, 1e-2)), math.pi)

    def add_gps_velocity(self, into: gtsam.NonlinearFactorGraph, a: KeyframeState,
                         b: KeyframeState, t_s: float, m: GpsVelocityRecord) -> None:
        """GPS velocity and course describing ``t_s`` (s) between the bracketing keyframes
        ``a`` and ``b`` (the same one at the window's end) into ``into``."""
        cfg = self.cfg
        span = b.t_s - a.t_s
        w = float(np.clip((t_s - a.t_s) / span, 0.0, 1.0)) if span > 0 else 1.0
        near = b if w >= 0.5 else a
        omega = (1.0 - w) * a.omega_radps + w * b.omega_radps
        xk = X(near.index)
        va, vb = V(a.index), V(b.index)
        # the delay itself is uncertain (calibrated or nominal): what changes within that
        # time is noise too, the turn rate for the course (the velocity: see
        # factors.gps_velocity_sigmas_mps)
        rate = abs(float(omega[2]))
        dly = cfg.course_delay_sigma_s
        # the course noise feeds two factors (velocity across and heading) when the course
        # is used: each carries a share of its information (course_share_inflation)
        use_course = m.speed_mps >= cfg.course_min_speed_mps
        share = cfg.course_share_inflation if use_course else 1.0
        acc_along = 0.0  # along-course acceleration between the bracketing keyframes, m/s^2
        if span > 0:
            dv = b.vel_enu_mps - a.vel_enu_mps
            acc_along = float(dv[0] * math.cos(m.course_rad)
                              + dv[1] * math.sin(m.course_rad)) / span
        sig_along, sig_across = fac.gps_velocity_sigmas_mps(
            m.speed_mps, rate, acc_along, share * self.course_sigma_at(m.speed_mps),
            cfg.gps_vel_sigma_mps, dly)
        into.add(fac.gps_velocity_factor(
            xk, va, vb, w, cross3(omega, self.l_ant), m.vel_en_mps,
            fac.velocity_covariance_en(m.course_rad, sig_along, sig_across),
            cfg.gps_huber_k))
        if use_course:
            # course = heading + atan2(lateral, forward speed of the antenna)
            fwd = float(a.pose.rotation().matrix()[:, 0] @ a.vel_enu_mps)
            v_signed = m.speed_mps if fwd >= 0.0 else -m.speed_mps
            psi = m.course_rad - math.atan2(omega[2] * self.r_ant[0], v_signed)
            if v_signed < 0.0:
                psi += math.pi
            into.add(fac.heading_factor(xk, float(wrap_angle(psi)),
                                        math.hypot(share * self.course_sigma, rate * dly),
                                        cfg.gps_huber_k))
