"""Online fixed-lag smoother over keyframes: ``FgStreaming``.

Keyframes are created at GPS epochs and on a fixed schedule between them (FgConfig
``keyframe_rate_hz``). Each keyframe k has the keys

- ``x_k`` Pose3: tractor axes at the IMU point (see ``agrinav_fg.factors``),
- ``v_k`` ENU velocity of the IMU point, m/s,
- ``b_k`` IMU biases (IMU runs only),
- ``c_k`` the receiver's colored-noise states, East and North stacked (when enabled),
- ``s_k`` speed-scale factors [wheel, radar] (FgConfig ``speed_scale_states``).

Factors: CombinedImuFactor between keyframes (or a constant-velocity model when there is no
IMU or it went silent), the colored-noise transition (exact Phi, Qd; a linear container
factor), a roll/pitch attitude factor, one body-velocity factor per keyframe holding the
non-holonomic constraint and the wheel and radar speeds (each a line fitted to the samples
since the last keyframe, read at the keyframe, times its scale factor in ``s_k``; the factors
are a random walk between keyframes), GPS position with the antenna lever arm, GPS velocity
and course at ``t - delay`` (interpolated between the bracketing keyframes; the velocity's
noise is the speed sigma along the course and speed times the course sigma across it; both
grow with the turn rate times the delay's uncertainty, the along one also with the
acceleration), and the magnetometer heading. Robust
(Huber) noise on GPS position, velocity and course, speeds and magnetometer. The lever-arm
terms (omega x r) use the gyro minus the keyframe's bias estimate.

The delay is the stream's until the smoother's own heading track pins a better one through
a turn (``agrinav_fg.delay``, re-fitted every few seconds over the last minute): a front
end's fit on a short drive can be off by a third of a second, which puts ``2 v`` times that
into the track at every U-turn.

The smoother is GTSAM's ``IncrementalFixedLagSmoother``: every new key is given its
keyframe's timestamp, so keys leave the window together with the factors that hold them.
If GTSAM throws (an indeterminate system after a long outage, say) the engine starts a fresh
smoother from the last good state with priors on everything and counts the reset; if even
that fails it waits to re-initialize from the next GPS fixes. It never raises on data.
"""

from __future__ import annotations

import math
import time
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np

from agrinav.backend import StreamSetup
from agrinav.frames import rot_x, rot_y, wrap_angle
from agrinav.stream import (
    GpsPositionRecord,
    GpsVelocityRecord,
    HeadingRecord,
    HitchRecord,
    ImuRecord,
    Measurement,
    SpeedRecord,
    SpeedSource,
)
from agrinav.trajectory import Estimate
from agrinav_fg import factors as fac
from agrinav_fg.colored import ColoredNoiseModel
from agrinav_fg.config import FgConfig
from agrinav_fg.delay import DelayFit, fit_course_delay

_EPS_T = 1e-9


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more on 3-vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _sym(ch: str, i: int) -> int:
    return gtsam.symbol(ch, i)


# Finite-value checks per record type: one sum per vector (NaN and inf propagate); these
# run for every record (a sum over tolist() costs a fifth of a numpy dot product on 3-vectors).

def _imu_finite(m: ImuRecord) -> bool:
    return math.isfinite(sum(m.accel_tractor_mps2.tolist()) + sum(m.gyro_tractor_radps.tolist())
                         + m.roll_rad + m.pitch_rad)


def _gps_finite(m: GpsPositionRecord) -> bool:
    p = m.pos_enu_m
    return math.isfinite(float(p @ p))


def _gps_velocity_finite(m: GpsVelocityRecord) -> bool:
    v = m.vel_en_mps
    return math.isfinite(float(v @ v) + m.course_rad + m.speed_mps + m.delay_s)


def _speed_finite(m: SpeedRecord) -> bool:
    return math.isfinite(m.speed_mps)


def _heading_finite(m: HeadingRecord) -> bool:
    return math.isfinite(m.heading_rad) or not m.valid


def _hitch_finite(m: HitchRecord) -> bool:
    return True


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


@dataclass
class _Open:
    """A keyframe created but not yet handed to the smoother."""

    index: int
    t_s: float
    factors: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stamps: dict[int, float]
    state: KeyframeState
    gps_used: bool = False


@dataclass
class _Delayed:
    """GPS velocity/course describing ``t_s`` (report time minus delay)."""

    t_s: float
    rec: GpsVelocityRecord


def _imu_params(cfg: FgConfig) -> gtsam.PreintegrationCombinedParams:
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.80665)
    p.setAccelerometerCovariance(np.eye(3) * cfg.accel_noise_mps2_rthz ** 2)
    p.setGyroscopeCovariance(np.eye(3) * cfg.gyro_noise_radps_rthz ** 2)
    p.setIntegrationCovariance(np.eye(3) * cfg.integration_sigma_m ** 2)
    p.setBiasAccCovariance(np.eye(3) * cfg.accel_bias_rw_mps3_rthz ** 2)
    p.setBiasOmegaCovariance(np.eye(3) * cfg.gyro_bias_rw_radps2_rthz ** 2)
    return p


def _isam_params(cfg: FgConfig, colored_dim: int) -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()
    thr = gtsam.ISAM2ThresholdMap()
    # per variable type, in each tangent's units (pose: rad then m; colored states are
    # linear, so practically never relinearized)
    thr.insert(("x", np.array([cfg.relinearize_rot_rad] * 3 + [cfg.relinearize_pos_m] * 3)))
    thr.insert(("v", np.full(3, cfg.relinearize_vel_mps)))
    thr.insert(("b", np.array([cfg.relinearize_accel_bias_mps2] * 3
                              + [cfg.relinearize_gyro_bias_radps] * 3)))
    if colored_dim:
        thr.insert(("c", np.full(colored_dim, 1e9)))
    if cfg.speed_scale_states:
        thr.insert(("s", np.full(2, 1e9)))  # the speed factors are linear in the scales
    p.setRelinearizeThreshold(thr)
    p.relinearizeSkip = cfg.relinearize_skip
    p.findUnusedFactorSlots = True  # reuse slots of marginalized factors: flat memory
    gn = gtsam.ISAM2GaussNewtonParams()
    gn.setWildfireThreshold(cfg.wildfire_threshold)  # the default 1e-3 truncates updates
    p.setOptimizationParams(gn)
    return p


class FgStreaming:
    """The online fixed-lag smoother (streaming back end ``fg``).

    Args:
        setup: time origin, CRS, vehicle geometry and receiver model.
        lag_s: smoother window, s (None: ``config.lag_s``, default 10 s).
        config: tunables (None: defaults).
        record: keep every factor and keyframe estimate for a later full smoothing pass
            (used by :class:`agrinav_fg.FgBackend` in batch mode).
    """

    name = "fg"

    def __init__(self, setup: StreamSetup, lag_s: float | None = None,
                 config: FgConfig | None = None, record: bool = False) -> None:
        from dataclasses import replace

        cfg = config or FgConfig()
        if lag_s is not None:
            cfg = replace(cfg, lag_s=float(lag_s))
        self.cfg = cfg
        self.setup = setup
        veh = setup.vehicle
        self._r_imu = np.asarray(veh.imu_lever_arm_m, dtype=float)
        self._r_ant = np.asarray(veh.gps_antenna_m, dtype=float)
        self._l_ant = self._r_ant - self._r_imu  # antenna relative to the IMU point
        rec = setup.receiver
        self._colored = ColoredNoiseModel(rec, cfg.colored_eig_floor, cfg.gps_bias_state) \
            if cfg.colored_noise else None
        if cfg.colored_noise:
            sig_h = cfg.gps_sigma_m if cfg.gps_sigma_m is not None else rec.white_noise_sigma_m
        else:
            sig_h = cfg.gps_white_only_sigma_m if cfg.gps_white_only_sigma_m is not None \
                else float(np.hypot(rec.x.stationary_sigma_m(), rec.white_noise_sigma_m))
        self._gps_sigma_h = max(float(sig_h), 0.05)
        self._gps_sigma_u = float(cfg.gps_up_sigma_m if cfg.gps_up_sigma_m is not None
                                  else max(rec.altitude_sigma_m, 0.5))
        self._course_sigma = float(cfg.course_sigma_rad if cfg.course_sigma_rad is not None
                                   else math.radians(max(rec.course_sigma_deg, 0.2)))
        self._imu_p = _imu_params(cfg)
        self._record = record
        self.counts: dict[str, int] = {}
        self.resets = 0
        self.delay_fit: DelayFit | None = None  # the last pinned course-delay re-fit
        self._delay_s: float | None = None  # its delay (kept across resets: the receiver's)
        self._delay_next_fit_t = -math.inf
        self.estimates: list[Estimate] = []
        self.update_wall_s: list[float] = []  # per keyframe update (benchmarks read it)
        self.graph_all = gtsam.NonlinearFactorGraph() if record else None
        self.values_all = gtsam.Values() if record else None
        self.keyframes_all: list[KeyframeState] = []
        self._next_index = 0
        self._imu_seen = False
        self._imu_last: ImuRecord | None = None
        self._imu_cursor = -math.inf
        self._imu_gap = False
        self._imu_sum_dt = 0.0
        self._last_t = -math.inf
        self._last_gps_used_t = -math.inf
        self._mag: tuple[float, float] | None = None
        self._merge_s = cfg.keyframe_merge_s
        self._imu_step_s = cfg.imu_integration_step_s
        self._imu_max_gap_s = cfg.imu_max_gap_s
        self._imu_held: list[ImuRecord] = []  # samples held since the last flush ...
        self._imu_held_dt: list[float] = []  # ... and for how long each, s
        # record type -> (finite-value check, handler)
        self._handlers = {
            ImuRecord: (_imu_finite, self._on_imu),
            GpsPositionRecord: (_gps_finite, self._on_gps),
            GpsVelocityRecord: (_gps_velocity_finite, self._on_gps_velocity),
            SpeedRecord: (_speed_finite, self._on_speed),
            HeadingRecord: (_heading_finite, self._on_heading),
            HitchRecord: (_hitch_finite, self._on_hitch)}
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        """Forget the graph: wait for initialization from the next data."""
        self._smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self._sigma_en_m = np.full(2, np.nan)  # the last marginal sigma and its time
        self._sigma_t_s = -math.inf
        self._initialized = False
        self._open: _Open | None = None
        self._last: KeyframeState | None = None
        self._window: deque[tuple[float, KeyframeState]] = deque()
        self._late = gtsam.NonlinearFactorGraph()
        self._delayed: list[_Delayed] = []
        self._pim: gtsam.PreintegratedCombinedMeasurements | None = None
        self._speed_acc: dict[SpeedSource, list[tuple[float, float]]] = {}
        self._next_kf_t = math.inf
        self._fixes: deque[tuple[float, np.ndarray]] = deque(maxlen=64)
        self._pre_vel: GpsVelocityRecord | None = None
        # delay re-fit: (report t, course, speed) and committed (t, heading, yaw rate)
        self._courses: deque[tuple[float, float, float]] = deque()
        self._headings: deque[tuple[float, float, float]] = deque()
        self._pre_speed: tuple[float, float] | None = None

    def _stamp(self, t: float) -> float:
        """The smoother timestamp of a key created at ``t``: times are quantized to
        ``marginalize_step_s`` so that keys leave the window in groups, every few updates,
        instead of one keyframe per update (see FgConfig)."""
        q = self.cfg.marginalize_step_s
        return math.floor(t / q) * q if q > 0 else t

    def _count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    @property
    def imu_mode(self) -> bool:
        return self._imu_seen

    def latest(self) -> Estimate | None:
        """The newest keyframe estimate so far."""
        return self.estimates[-1] if self.estimates else None

    # ------------------------------------------------------------------ push

    def push(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (time order); return the estimate of the keyframe that
        this measurement completed, if any (the newest one when several completed)."""
        # this runs for every record (~230 per second of a run): one dict look-up for the
        # handler and an inline check for keyframe work instead of calls
        n_before = len(self.estimates)
        t = float(measurement.t_s)
        if not math.isfinite(t):
            self._count("non-finite time skipped")
            return None
        if t < self._last_t - _EPS_T:
            self._count("time going backwards skipped")
            return None
        if t > self._last_t:
            self._last_t = t
        entry = self._handlers.get(type(measurement)) or self._handler_of(measurement)
        if entry is None:
            return None
        finite, handler = entry
        if not finite(measurement):
            self._count(f"{type(measurement).__name__}: non-finite values skipped")
            return None
        if self._initialized:
            op = self._open
            if (t > op.t_s + self._merge_s) if op is not None \
                    else (t >= self._next_kf_t - _EPS_T):
                self._advance_to(t)
        handler(measurement)
        return self.estimates[-1] if len(self.estimates) > n_before else None

    def _handler_of(self, m: Measurement) -> tuple | None:
        """(check, handler) of a record whose type is a subclass of a stream record (None,
        counted, for an unknown type)."""
        for typ, h in self._handlers.items():
            if isinstance(m, typ):
                return h
        self._count(f"unknown record type {type(m).__name__} skipped")
        return None

    def _on_hitch(self, m: HitchRecord) -> None:
        """The implement track is computed from the trajectory (agrinav.implement)."""

    def finish(self) -> Estimate | None:
        """Hand the open keyframe (if any) to the smoother; call at the end of a stream."""
        n_before = len(self.estimates)
        if self._open is not None:
            self._flush()
        return self.estimates[-1] if len(self.estimates) > n_before else None

    def _advance_to(self, t: float) -> None:
        """Flush the open keyframe once time has moved past it and create the scheduled
        keyframes up to ``t``."""
        while self._initialized:
            if self._open is not None and t > self._open.t_s + self.cfg.keyframe_merge_s:
                self._flush()
                continue
            if self._open is None and t >= self._next_kf_t - _EPS_T:
                self._create_keyframe(self._next_kf_t)
                continue
            break

    # ------------------------------------------------------------------ records

    def _on_imu(self, m: ImuRecord) -> None:
        if not self._initialized:
            self._imu_seen = True
            self._imu_last = m
            self._imu_cursor = m.t_s
            return
        if not self._imu_seen:
            self._count("IMU records after start-up without IMU ignored")
            return
        self._integrate_to(m.t_s)
        self._imu_last = m
        self._imu_cursor = max(self._imu_cursor, m.t_s)

    def _integrate_to(self, t: float) -> None:
        """Integrate the held IMU sample from the cursor to ``t`` (zero-order hold)."""
        m = self._imu_last
        if m is None or self._pim is None:
            return
        dt = t - self._imu_cursor
        if dt <= 0.0:
            return
        if t - m.t_s <= self._imu_max_gap_s:
            # samples are averaged over imu_integration_step_s before preintegration (the
            # per-sample call is the hot path at 100 Hz); per sample only list appends, the
            # weighted mean is one product at _flush_imu
            self._imu_held.append(m)
            self._imu_held_dt.append(dt)
            self._imu_sum_dt += dt
            if self._imu_sum_dt >= self._imu_step_s:
                self._flush_imu()
        else:
            self._imu_gap = True
        self._imu_cursor = t

    def _flush_imu(self) -> None:
        held = self._imu_held
        if held and self._pim is not None:
            dt = self._imu_sum_dt
            w = np.asarray(self._imu_held_dt) / dt
            acc = w @ np.array([r.accel_tractor_mps2 for r in held])
            gyr = w @ np.array([r.gyro_tractor_radps for r in held])
            self._pim.integrateMeasurement(acc, gyr, dt)
        self._imu_held = []
        self._imu_held_dt = []
        self._imu_sum_dt = 0.0

    def _gps_ok(self, m: GpsPositionRecord) -> bool:
        if m.fix_quality == 0:
            self._count("GPS fixes without a fix (quality 0) skipped")
            return False
        if m.fix_quality == 6:
            self._count("GPS fixes in receiver dead reckoning (quality 6) skipped")
            return False
        if m.age_s > self.cfg.gps_max_age_s:
            self._count(f"GPS fixes older than {self.cfg.gps_max_age_s:g} s skipped")
            return False
        return True

    def _on_gps(self, m: GpsPositionRecord) -> None:
        if not self._gps_ok(m):
            return
        if not self._initialized:
            self._fixes.append((m.t_s, np.asarray(m.pos_enu_m, dtype=float)))
            self._try_initialize(m)
            return
        op = self._open
        if op is None or abs(m.t_s - op.t_s) > self.cfg.keyframe_merge_s:
            if op is not None:
                self._flush()
            self._create_keyframe(m.t_s)
            op = self._open
        assert op is not None
        sig_h = float(np.hypot(self._gps_sigma_h, 2.0 * m.age_s))  # stale: inflate
        c_key = _sym("c", op.index) if self._colored is not None else None
        col = self._colored
        op.factors.add(fac.gps_position_factor(
            _sym("x", op.index), c_key, self._l_ant,
            col.c_e if col else np.zeros(1), col.c_n if col else np.zeros(1),
            m.pos_enu_m, np.array([sig_h, sig_h, self._gps_sigma_u]), self.cfg.gps_huber_k))
        op.gps_used = True
        self._last_gps_used_t = m.t_s

    def _on_gps_velocity(self, m: GpsVelocityRecord) -> None:
        if not self._initialized:
            self._pre_vel = m
            return
        self._note_course(m)
        delay = self._delay_s if self._delay_s is not None else m.delay_s
        d = _Delayed(m.t_s - max(delay, 0.0), m)
        op, last = self._open, self._last
        newest_t = op.t_s if op is not None else last.t_s
        if d.t_s > newest_t + _EPS_T:
            self._delayed.append(d)
        elif op is not None and last is not None and d.t_s > last.t_s:
            self._delayed_factor(d, into=op.factors, pending=(last, op.state))
        elif last is None:
            self._count("GPS velocity older than the smoother window skipped")
        else:
            self._delayed_factor(d, into=op.factors if op is not None else self._late)

    def _note_course(self, m: GpsVelocityRecord) -> None:
        """Keep forward-driving courses for the delay re-fit and re-fit it every
        ``delay_refit_period_s`` (see agrinav_fg.delay)."""
        cfg = self.cfg
        if not cfg.delay_refit:
            return
        last = self._last
        if m.speed_mps >= cfg.course_min_speed_mps and last is not None and float(
                last.pose.rotation().matrix()[:, 0] @ last.vel_enu_mps) > 0.0:
            self._courses.append((m.t_s, m.course_rad, m.speed_mps))
        while self._courses and self._courses[0][0] < m.t_s - cfg.delay_window_s:
            self._courses.popleft()
        hs = self._headings
        if m.t_s < self._delay_next_fit_t or len(self._courses) < 10 or len(hs) < 12:
            return
        self._delay_next_fit_t = m.t_s + cfg.delay_refit_period_s
        # only a turn can move the fit: skip it (the costliest part of a GPS velocity
        # record) while the heading has held within 0.1 rad over the last ten keyframes
        if abs(float(wrap_angle(hs[-1][1] - hs[-11][1]))) < 0.1:
            return
        c = np.asarray(self._courses)
        h = np.asarray(self._headings)
        cand = m.delay_s + np.arange(-cfg.delay_search_s, cfg.delay_search_s + 1e-9, 0.05)
        fit = fit_course_delay(c[:, 0], c[:, 1], c[:, 2], h[:, 0], h[:, 1], h[:, 2],
                               float(self._r_ant[0]), cand[cand >= 0.0],
                               cfg.delay_min_turn_rad, cfg.delay_min_delta_chi2)
        if fit is not None and fit.pinned:
            if self._delay_s is None or abs(fit.delay_s - self._delay_s) > 1e-9:
                self._count("GPS course delay re-fitted from the heading track")
            self._delay_s = fit.delay_s
            self.delay_fit = fit

    def _on_speed(self, m: SpeedRecord) -> None:
        if not m.valid:
            self._count(f"{m.source.value} speeds flagged as outliers skipped")
            return
        if not self._initialized:
            self._pre_speed = (m.t_s, m.speed_mps)
            return
        self._speed_acc.setdefault(m.source, []).append((m.t_s, m.speed_mps))

    def _on_heading(self, m: HeadingRecord) -> None:
        if not m.valid:
            self._count("magnetometer headings flagged invalid skipped")
            return
        self._mag = (m.t_s, m.heading_rad)

    # ------------------------------------------------------------------ start-up

    def _initial_heading(self, m: GpsPositionRecord) -> float | None:
        """Heading at start-up from the magnetometer, the GPS course or GPS displacement."""
        t = m.t_s
        if self._mag is not None and t - self._mag[0] <= 1.0:
            return self._mag[1]
        reverse = self._pre_speed is not None and self._pre_speed[1] < 0.0
        v = self._pre_vel
        if v is not None and t - v.t_s <= 2.0 and v.speed_mps >= self.cfg.course_min_speed_mps:
            return float(wrap_angle(v.course_rad + (math.pi if reverse else 0.0)))
        moving = v is None or t - v.t_s > 2.0 or v.speed_mps >= 0.5
        if self._pre_speed is not None and t - self._pre_speed[0] <= 1.0:
            moving = moving and abs(self._pre_speed[1]) >= 0.3
        if not moving:
            return None  # a parked receiver's wander is no direction of travel
        p = np.asarray(m.pos_enu_m, dtype=float)
        for tf, pf in self._fixes:
            if t - tf > self.cfg.init_max_displacement_age_s:
                continue
            d = p[:2] - pf[:2]
            if float(np.hypot(*d)) >= self.cfg.init_min_displacement_m:
                return float(wrap_angle(math.atan2(d[1], d[0]) + (math.pi if reverse else 0.0)))
            break
        return None

    def _try_initialize(self, m: GpsPositionRecord) -> None:
        psi = self._initial_heading(m)
        if psi is None:
            self._count("GPS fixes before the heading was known (start-up) skipped")
            return
        imu = self._imu_last
        roll, pitch = (imu.roll_rad, imu.pitch_rad) if imu is not None else (0.0, 0.0)
        rot = gtsam.Rot3.Ypr(psi, pitch, roll)
        pos = np.asarray(m.pos_enu_m, dtype=float) - rot.matrix() @ self._l_ant
        vel = np.zeros(3)
        v = self._pre_vel
        if v is not None and m.t_s - v.t_s <= 2.0:
            vel[:2] = v.vel_en_mps
        elif self._pre_speed is not None and m.t_s - self._pre_speed[0] <= 1.0:
            vel[:2] = self._pre_speed[1] * np.array([math.cos(psi), math.sin(psi)])
        self._start_chain(m.t_s, gtsam.Pose3(rot, pos), vel, None, None, psi_sigma=None)
        self._on_gps(m)

    def _start_chain(self, t: float, pose: gtsam.Pose3, vel: np.ndarray,
                     bias: gtsam.imuBias.ConstantBias | None, colored: np.ndarray | None,
                     psi_sigma: float | None, speed_scale: np.ndarray | None = None) -> None:
        """First keyframe of a (new) smoother with priors on every key."""
        cfg = self.cfg
        self._smoother = gtsam.IncrementalFixedLagSmoother(
            cfg.lag_s, _isam_params(cfg, self._colored.dim if self._colored else 0))
        self._initialized = True
        self._sigma_t_s = -math.inf  # a new smoother: its first keyframe has a fresh sigma
        self._window.clear()
        self._delayed.clear()
        self._late = gtsam.NonlinearFactorGraph()
        self._speed_acc.clear()
        i = self._next_index
        self._next_index += 1
        f = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        stamps: dict[int, float] = {}
        xs, vs = _sym("x", i), _sym("v", i)
        hs = cfg.init_heading_sigma_rad if psi_sigma is None else psi_sigma
        ts = cfg.init_tilt_sigma_rad if self._imu_seen else cfg.level_sigma_rad
        f.add(gtsam.PriorFactorPose3(xs, pose, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([ts, ts, hs] + [cfg.init_pos_sigma_m] * 3))))
        f.add(gtsam.PriorFactorVector(vs, vel, gtsam.noiseModel.Isotropic.Sigma(
            3, cfg.init_vel_sigma_mps)))
        vals.insert(xs, pose)
        vals.insert(vs, vel)
        ts = self._stamp(t)
        stamps[xs] = stamps[vs] = ts
        if self._imu_seen:
            bias = bias if bias is not None else gtsam.imuBias.ConstantBias()
            bk = _sym("b", i)
            f.add(gtsam.PriorFactorConstantBias(bk, bias, gtsam.noiseModel.Diagonal.Sigmas(
                np.array([cfg.init_accel_bias_sigma_mps2] * 3
                         + [cfg.init_gyro_bias_sigma_radps] * 3))))
            vals.insert(bk, bias)
            stamps[bk] = ts
        if self._colored is not None:
            colored = colored if colored is not None else np.zeros(self._colored.dim)
            ck = _sym("c", i)
            f.add(gtsam.PriorFactorVector(ck, colored, gtsam.noiseModel.Gaussian.Covariance(
                self._colored.stationary_covariance())))
            vals.insert(ck, colored)
            stamps[ck] = ts
        if cfg.speed_scale_states:
            speed_scale = np.ones(2) if speed_scale is None else speed_scale
            sk = _sym("s", i)
            f.add(gtsam.PriorFactorVector(sk, speed_scale, gtsam.noiseModel.Diagonal.Sigmas(
                np.array([cfg.wheel_scale_prior_sigma, cfg.radar_scale_prior_sigma]))))
            vals.insert(sk, speed_scale)
            stamps[sk] = ts
        omega = self._keyframe_rate(t, bias)
        st = KeyframeState(i, t, pose, vel, bias, colored, omega, speed_scale=speed_scale)
        self._add_unary(f, st)
        self._open = _Open(i, t, f, vals, stamps, st)
        self._begin_interval(st)

    def _begin_interval(self, st: KeyframeState) -> None:
        self._next_kf_t = st.t_s + self.cfg.keyframe_period_s
        self._imu_gap = False
        self._imu_cursor = st.t_s
        self._flush_imu()  # nothing pending: clears the sums for the new interval
        if self._imu_seen:
            b = st.bias if st.bias is not None else gtsam.imuBias.ConstantBias()
            if self._pim is None:
                self._pim = gtsam.PreintegratedCombinedMeasurements(self._imu_p, b)
            else:
                self._pim.resetIntegrationAndSetBias(b)

    # ------------------------------------------------------------------ keyframes

    def _add_unary(self, f: gtsam.NonlinearFactorGraph, st: KeyframeState) -> None:
        """Attitude, non-holonomic and magnetometer factors on a new keyframe."""
        cfg = self.cfg
        xs, vs = _sym("x", st.index), _sym("v", st.index)
        imu = self._imu_last
        if self._imu_seen and imu is not None and st.t_s - imu.t_s <= cfg.imu_max_gap_s:
            # the tractor's up axis seen in tractor axes: (Rx(roll)^T Ry(pitch)^T) e_z
            b_up = (rot_x(imu.roll_rad).T @ rot_y(imu.pitch_rad).T)[:, 2]
            f.add(gtsam.AttitudeFactorPose3(xs, gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
                                            gtsam.noiseModel.Isotropic.Sigma(
                                                2, cfg.attitude_sigma_rad),
                                            gtsam.Unit3(b_up)))
        elif not self._imu_seen:
            f.add(gtsam.AttitudeFactorPose3(xs, gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
                                            gtsam.noiseModel.Isotropic.Sigma(
                                                2, cfg.level_sigma_rad),
                                            gtsam.Unit3(np.array([0.0, 0.0, 1.0]))))
        rows, meas, sig, which = self._speed_rows(st.t_s)
        n_speed = len(rows)
        rows += [1, 2]
        meas += [0.0, 0.0]
        sig += [cfg.nhc_lateral_sigma_mps, cfg.nhc_vertical_sigma_mps]
        scaled = st.speed_scale is not None and n_speed > 0
        f.add(fac.body_velocity_factor(
            xs, vs, _cross(st.omega_radps, -self._r_imu), rows, np.array(meas),
            np.array(sig), cfg.speed_huber_k if n_speed else None,
            _sym("s", st.index) if scaled else None, which + [-1, -1] if scaled else None))
        if self._mag is not None and abs(self._mag[0] - st.t_s) <= 0.5 * cfg.keyframe_period_s:
            f.add(fac.heading_factor(xs, self._mag[1], cfg.mag_sigma_rad, cfg.mag_huber_k))
            self._mag = None

    def _create_keyframe(self, t: float) -> None:
        """A new keyframe at ``t`` linked to the last one; it stays open until flushed."""
        prev = self._last
        assert prev is not None and self._open is None
        cfg = self.cfg
        i, j = prev.index, self._next_index
        self._next_index += 1
        dt = t - prev.t_s
        f = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        xi, vi, xj, vj = _sym("x", i), _sym("v", i), _sym("x", j), _sym("v", j)
        self._integrate_to(t)
        self._flush_imu()
        imu_ok = (self._imu_seen and self._pim is not None and not self._imu_gap
                  and self._pim.deltaTij() > 0.5 * dt)
        bias = prev.bias
        if imu_ok:
            bi, bj = _sym("b", i), _sym("b", j)
            f.add(gtsam.CombinedImuFactor(xi, vi, xj, vj, bi, bj, self._pim))
            nav = self._pim.predict(gtsam.NavState(prev.pose, prev.vel_enu_mps), bias)
            pose, vel = nav.pose(), np.asarray(nav.velocity(), dtype=float)
        else:
            f.add(fac.cv_motion_factor(xi, vi, xj, vj, dt, cfg.cv_accel_psd_m2ps3))
            sd = math.sqrt(max(dt, 1e-3))
            f.add(gtsam.BetweenFactorPose3(xi, xj, gtsam.Pose3(), gtsam.noiseModel.Diagonal
                                           .Sigmas(np.array(
                                               [math.sqrt(cfg.cv_tilt_psd_rad2ps) * sd] * 2
                                               + [math.sqrt(cfg.cv_yaw_psd_rad2ps) * sd]
                                               + [1e3] * 3))))
            pose = gtsam.Pose3(prev.pose.rotation(), prev.pose.translation()
                               + prev.vel_enu_mps * dt)
            vel = prev.vel_enu_mps.copy()
            if self._imu_seen:
                self._count("keyframe intervals without IMU (constant-velocity model)")
                bi, bj = _sym("b", i), _sym("b", j)
                f.add(gtsam.BetweenFactorConstantBias(
                    bi, bj, gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
                        np.array([cfg.accel_bias_rw_mps3_rthz * sd] * 3
                                 + [cfg.gyro_bias_rw_radps2_rthz * sd] * 3))))
        vals.insert(xj, pose)
        vals.insert(vj, vel)
        ts = self._stamp(t)
        stamps = {xj: ts, vj: ts}
        if self._imu_seen:
            vals.insert(_sym("b", j), bias)
            stamps[_sym("b", j)] = ts
        colored = None
        if self._colored is not None:
            phi, qd = self._colored.transition(dt)
            ci, cj = _sym("c", i), _sym("c", j)
            f.add(fac.colored_between_factor(ci, cj, phi, qd))
            colored = phi @ prev.colored
            vals.insert(cj, colored)
            stamps[cj] = ts
        scale = prev.speed_scale
        if scale is not None:
            sd = math.sqrt(max(dt, 1e-3))
            f.add(fac.speed_scale_between_factor(
                _sym("s", i), _sym("s", j),
                np.array([cfg.wheel_scale_rw_per_rths * sd, cfg.radar_scale_rw_per_rths * sd])))
            vals.insert(_sym("s", j), scale)
            stamps[_sym("s", j)] = ts
        omega = self._keyframe_rate(t, bias)
        st = KeyframeState(j, t, pose, vel, bias, colored, omega, speed_scale=scale)
        self._add_unary(f, st)
        self._open = _Open(j, t, f, vals, stamps, st)
        still = []
        for d in self._delayed:
            if d.t_s <= t + _EPS_T:
                self._delayed_factor(d, into=f, pending=(prev, st))
            else:
                still.append(d)
        self._delayed = still
        self._begin_interval(st)

    def _keyframe_rate(self, t: float, bias: gtsam.imuBias.ConstantBias | None) -> np.ndarray:
        """Body rate at a keyframe at ``t`` (rad/s, tractor axes): the last IMU sample minus
        the gyro bias estimate. The lever-arm terms use it (omega x r): a raw 1 deg/s roll-rate
        bias times the IMU's 2.6 m height is 0.05 m/s of false lateral speed at the origin."""
        imu = self._imu_last
        if imu is None or t - imu.t_s > self._imu_max_gap_s:
            return np.zeros(3)
        w = np.asarray(imu.gyro_tractor_radps, dtype=float)
        return w - np.asarray(bias.gyroscope(), dtype=float) if bias is not None else w

    def _course_sigma_at(self, speed_mps: float) -> float:
        """Course noise (rad) at a GPS speed (m/s): the receiver's sigma, growing as
        1/speed below 1 m/s (a slow receiver's course is mostly noise)."""
        return min(self._course_sigma * max(1.0, 1.0 / max(speed_mps, 1e-2)), math.pi)

    def _speed_rows(self, t: float) -> tuple[list[int], list[float], list[float], list[int]]:
        """Forward-speed rows for a keyframe at ``t``: per sensor, the samples since the last
        keyframe fitted by a line and read at ``t`` (no half-interval lag); consumed. Returns
        rows, speeds (m/s), sigmas (m/s) and each row's speed-scale index (0 wheel, 1 radar)."""
        rows: list[int] = []
        meas: list[float] = []
        sig: list[float] = []
        which: list[int] = []
        for src, samples in self._speed_acc.items():
            if not samples:
                continue
            arr = np.asarray(samples)
            ts, vs = arr[:, 0], arr[:, 1]
            v = float(vs.mean())
            span = float(ts[-1] - ts[0])
            if len(ts) >= 4 and span > 0.2 * self.cfg.keyframe_period_s:
                tc = ts - ts.mean()
                slope = float(tc @ (vs - v)) / float(tc @ tc)  # least-squares line
                v += slope * (t - float(ts.mean()))
            rows.append(0)
            meas.append(v)
            which.append(0 if src is SpeedSource.WHEEL else 1)
            base = self.cfg.wheel_sigma_mps if src is SpeedSource.WHEEL \
                else self.cfg.radar_sigma_mps
            # slip and radar scale errors are proportional to speed and slow: weight them
            # so that GPS keeps the along-track position at road speeds
            scale = self.cfg.speed_scale_sigma if src is SpeedSource.WHEEL or \
                self.cfg.radar_scale_sigma is None else self.cfg.radar_scale_sigma
            sig.append(math.hypot(base, scale * v))
        self._speed_acc = {}
        return rows, meas, sig, which

    def _delayed_factor(self, d: _Delayed, into: gtsam.NonlinearFactorGraph,
                        pending: tuple[KeyframeState, KeyframeState] | None = None) -> None:
        """GPS velocity and course at ``d.t_s`` between the bracketing keyframes."""
        if pending is not None:
            a, b = pending
        else:
            win = self._window
            times = [w[0] for w in win]
            k = bisect_left(times, d.t_s)
            if k == 0 or not win:
                self._count("GPS velocity older than the smoother window skipped")
                return
            if k >= len(win):
                a = b = win[-1][1]
            else:
                a, b = win[k - 1][1], win[k][1]
            oldest_safe = self._last.t_s - self.cfg.lag_s + 2.0 * self.cfg.keyframe_period_s
            if a.t_s < oldest_safe:
                self._count("GPS velocity older than the smoother window skipped")
                return
        span = b.t_s - a.t_s
        w = float(np.clip((d.t_s - a.t_s) / span, 0.0, 1.0)) if span > 0 else 1.0
        near = b if w >= 0.5 else a
        omega = (1.0 - w) * a.omega_radps + w * b.omega_radps
        m = d.rec
        xk = _sym("x", near.index)
        va, vb = _sym("v", a.index), _sym("v", b.index)
        # the delay itself is uncertain (calibrated or nominal): what changes within that
        # time is noise too, the turn rate for the course (the velocity: see
        # factors.gps_velocity_sigmas_mps)
        rate = abs(float(omega[2]))
        dly = self.cfg.course_delay_sigma_s
        # the course noise feeds two factors (velocity across and heading) when the course
        # is used: each carries a share of its information (course_share_inflation)
        use_course = m.speed_mps >= self.cfg.course_min_speed_mps
        share = self.cfg.course_share_inflation if use_course else 1.0
        acc_along = 0.0  # along-course acceleration between the bracketing keyframes, m/s^2
        if span > 0:
            dv = b.vel_enu_mps - a.vel_enu_mps
            acc_along = float(dv[0] * math.cos(m.course_rad)
                              + dv[1] * math.sin(m.course_rad)) / span
        sig_along, sig_across = fac.gps_velocity_sigmas_mps(
            m.speed_mps, rate, acc_along, share * self._course_sigma_at(m.speed_mps),
            self.cfg.gps_vel_sigma_mps, dly)
        into.add(fac.gps_velocity_factor(
            xk, va, vb, w, _cross(omega, self._l_ant), m.vel_en_mps,
            fac.velocity_covariance_en(m.course_rad, sig_along, sig_across),
            self.cfg.gps_huber_k))
        if use_course:
            # course = heading + atan2(lateral, forward speed of the antenna)
            fwd = float(a.pose.rotation().matrix()[:, 0] @ a.vel_enu_mps)
            v_signed = m.speed_mps if fwd >= 0.0 else -m.speed_mps
            psi = m.course_rad - math.atan2(omega[2] * self._r_ant[0], v_signed)
            if v_signed < 0.0:
                psi += math.pi
            into.add(fac.heading_factor(xk, float(wrap_angle(psi)),
                                        math.hypot(share * self._course_sigma, rate * dly),
                                        self.cfg.gps_huber_k))

    # ------------------------------------------------------------------ solve

    def _flush(self) -> None:
        """Hand the open keyframe to the smoother and emit its at-time estimate."""
        op = self._open
        assert op is not None and self._smoother is not None
        self._open = None
        f = op.factors
        if self._late.size():
            f.push_back(self._late)
            self._late = gtsam.NonlinearFactorGraph()
        t_wall = time.perf_counter()
        try:
            self._smoother.update(f, op.values, op.stamps)
            # the whole window's values only when recording (the batch pass starts there);
            # else the newest keyframe's keys one by one
            est = self._smoother.calculateEstimate() if self._record else None
            st = self._read_state(est, op.state)
        except (RuntimeError, ValueError) as exc:
            self._recover(op, exc)
            return
        self._commit(st, f)
        if self._record:
            # keep the lag-smoothed values of the whole window: the batch pass starts there
            self.values_all.update(est)
        self.update_wall_s.append(time.perf_counter() - t_wall)

    def _read_state(self, est: gtsam.Values | None, prior: KeyframeState) -> KeyframeState:
        """The estimate of keyframe ``prior`` from ``est`` (None: from the smoother)."""
        i = prior.index
        sm = self._smoother
        # the smoother's estimate and a Values hold the same keys behind different getters
        if est is None:
            pose3, vector, bias_of = (sm.calculateEstimatePose3, sm.calculateEstimateVector,
                                      sm.calculateEstimateConstantBias)
        else:
            pose3, vector, bias_of = est.atPose3, est.atVector, est.atConstantBias
        pose = pose3(_sym("x", i))
        vel = np.asarray(vector(_sym("v", i)), dtype=float)
        bias = bias_of(_sym("b", i)) if self._imu_seen else None
        col = np.asarray(vector(_sym("c", i)), dtype=float) \
            if self._colored is not None else None
        scale = np.asarray(vector(_sym("s", i)), dtype=float) \
            if prior.speed_scale is not None else None
        if not (np.all(np.isfinite(pose.translation())) and np.all(np.isfinite(vel))):
            raise ValueError("non-finite estimate")
        sig = self._sigma_en_m
        if self.cfg.marginal_sigma and (prior.t_s >= self._sigma_t_s + self.cfg.sigma_period_s
                                        or prior.t_s < self._sigma_t_s):
            cov = self._smoother.marginalCovariance(_sym("x", i))
            r = pose.rotation().matrix()
            c_enu = r @ cov[3:, 3:] @ r.T
            sig = np.sqrt(np.maximum(np.diag(c_enu)[:2], 0.0))
            self._sigma_en_m, self._sigma_t_s = sig, prior.t_s
        return KeyframeState(i, prior.t_s, pose, vel, bias, col, prior.omega_radps, sig, scale)

    def _commit(self, st: KeyframeState, factors: gtsam.NonlinearFactorGraph) -> None:
        if self._record:
            # the whole-run graph; its values start at the at-time estimates
            self.graph_all.push_back(factors)
            i = st.index
            self.values_all.insert(_sym("x", i), st.pose)
            self.values_all.insert(_sym("v", i), st.vel_enu_mps)
            if st.bias is not None:
                self.values_all.insert(_sym("b", i), st.bias)
            if st.colored is not None:
                self.values_all.insert(_sym("c", i), st.colored)
            if st.speed_scale is not None:
                self.values_all.insert(_sym("s", i), st.speed_scale)
            self.keyframes_all.append(st)
        self._last = st
        self._window.append((st.t_s, st))
        if self.cfg.delay_refit:
            self._headings.append((st.t_s, fac.heading_of(st.pose.rotation().matrix()),
                                   float(st.omega_radps[2])))
            while self._headings[0][0] < st.t_s - self.cfg.delay_window_s - 5.0:
                self._headings.popleft()
        while self._window and self._window[0][0] < st.t_s - self.cfg.lag_s:
            self._window.popleft()
        self.estimates.append(self._estimate(st))

    def _estimate(self, st: KeyframeState) -> Estimate:
        r = st.pose.rotation().matrix()
        origin = st.pose.translation() - r @ self._r_imu
        vel = st.vel_enu_mps + r @ _cross(st.omega_radps, -self._r_imu)
        dr = st.t_s - self._last_gps_used_t > self.cfg.dead_reckoning_after_s
        return Estimate(st.t_s, np.asarray(origin, dtype=float), np.asarray(vel, dtype=float),
                        fac.heading_of(r), st.sigma_en_m, bool(dr))

    def _recover(self, op: _Open, exc: Exception) -> None:
        """The solver threw: restart from the open keyframe's prediction with priors."""
        self.resets += 1
        self._count("smoother resets")
        base = op.state
        if self._last is None or not np.all(np.isfinite(base.pose.translation())):
            self._reset_state()
            return
        try:
            self._start_chain(base.t_s, base.pose, base.vel_enu_mps, base.bias, base.colored,
                              psi_sigma=self.cfg.init_heading_sigma_rad,
                              speed_scale=base.speed_scale)
            self._flush_reset()
        except (RuntimeError, ValueError):
            self._reset_state()

    def _flush_reset(self) -> None:
        op = self._open
        assert op is not None and self._smoother is not None
        self._open = None
        self._smoother.update(op.factors, op.values, op.stamps)
        st = self._read_state(self._smoother.calculateEstimate(), op.state)
        self._commit(st, op.factors)
