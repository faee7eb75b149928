"""Streaming EKF: one measurement at a time, an estimate at each output time.

The same model functions as the batch pass: each record advances the held IMU input to its
time with :func:`~agrinav_ekf.model.cumulative_inputs` / ``segment_increments`` over one
step and runs :class:`~agrinav_ekf.core.EkfCore`'s updates. An estimate for output time
``t_k`` (a multiple of ``1 / output_rate_hz``) is returned by the first push of a record
later than ``t_k``, so it holds everything measured up to ``t_k``, as in batch mode.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from agrinav.backend import StreamSetup
from agrinav.errors import ConfigError
from agrinav.preprocess.gps import fix_interval_s, rate_sigma_factor
from agrinav.stream import (
    GpsPositionRecord,
    GpsVelocityRecord,
    HeadingRecord,
    ImuRecord,
    Measurement,
    SpeedRecord,
    SpeedSource,
)
from agrinav.trajectory import BackendEvent, Estimate
from agrinav_ekf.config import EkfConfig, white_sigma_per_hdop_m
from agrinav_ekf.core import EkfCore, InitialState, Startup, UpdateCounts
from agrinav_ekf.filter import (
    antenna_lever_level_m,
    gps_velocity_at_origin,
    layout_for,
    untracked_heading_noise,
)
from agrinav_ekf.gyro_bias import GyroBiasTracker
from agrinav_ekf.model import PSI, cumulative_inputs, segment_increments

_I0 = np.array([0])
_I1 = np.array([1])


class EkfStreaming:
    """The paper's EKF as a streaming estimator (``agrinav.backend.StreamingEstimator``).

    Args:
        setup: time origin, CRS, vehicle geometry and receiver model.
        config: tuning (default: the paper's values).
    """

    name = "ekf"

    def __init__(self, setup: StreamSetup, config: EkfConfig | None = None) -> None:
        self.setup = setup
        self.cfg = config or EkfConfig()
        if self.cfg.bias_states or self.cfg.nhc or self.cfg.zupt:
            raise ConfigError("the EKF's bias states and vehicle constraints (the ekf-nhc "
                              "tuning) run in batch mode only; online, use ekf or fg")
        self.layout = layout_for(setup.receiver, self.cfg)
        self.startup = Startup(self.cfg, setup.vehicle, self.layout)
        self.core: EkfCore | None = None
        self.counts = UpdateCounts()
        self._t: float | None = None
        self._imu: ImuRecord | None = None
        self._w = 0.0
        self._a = np.zeros(3)
        # (t, yaw integral as used, velocity integral x, y, raw yaw integral)
        self._hist: deque[tuple[float, float, float, float, float]] = deque()
        self._w_raw = 0.0
        c = self.cfg
        self._gyro = (GyroBiasTracker(c.gyro_bias_tau_s, c.gyro_bias_min_span_s,
                                      c.gyro_bias_min_speed_mps)
                      if c.gyro_bias_tau_s > 0 else None)
        self._last_wheel_mps: float | None = None
        self._untracked = untracked_heading_noise(c)
        self._next_out = math.inf
        self._latest: Estimate | None = None
        self._mag_slot: int | None = None
        self._lever = np.asarray(setup.vehicle.gps_antenna_m, dtype=float)
        self._last_course_s = -math.inf
        self._fix_t: deque[float] = deque(maxlen=21)  # for the receiver's rate factor

    # -------------------------------------------------------------- input integration
    def _advance(self, t_s: float) -> None:
        """Integrate the held IMU input from the last record's time to ``t_s``."""
        if self._t is None:
            self._t = t_s
            self._hist.append((t_s, self._w, self._a[0], self._a[1], self._w_raw))
            return
        dt = t_s - self._t
        if dt <= 0.0:
            return
        imu = self._imu
        if imu is not None and self._t - imu.t_s <= self.cfg.imu_gap_s:
            acc = np.asarray(imu.accel_level_mps2, dtype=float)[None, :]
            bias = self._gyro.bias_radps if self._gyro is not None else 0.0
            yaw = np.array([imu.yaw_rate_radps - bias])
            self._w_raw += imu.yaw_rate_radps * dt
        else:
            acc, yaw = np.zeros((1, 3)), np.zeros(1)
        dts = np.array([dt])
        w, a, pa = cumulative_inputs(dts, acc, yaw)
        if self.core is not None:
            if self._untracked:  # more heading noise until the gyro bias is tracked
                self.core.q_psi_extra = 0.0 if self._gyro.active else self._untracked  # type: ignore[union-attr]
            inc = segment_increments(w, a, pa, np.array([0.0, dt]), _I0, _I1)
            self.core.predict(dt, float(inc.dpsi_rad[0]), inc.dv_mps[0], inc.dp_m[0])
            self.core.t_s = t_s
        c, s = math.cos(self._w), math.sin(self._w)
        self._a[0] += c * a[1, 0] - s * a[1, 1]
        self._a[1] += s * a[1, 0] + c * a[1, 1]
        self._a[2] += a[1, 2]
        self._w += float(w[1])
        self._t = t_s
        self._hist.append((t_s, self._w, self._a[0], self._a[1], self._w_raw))
        keep_s = max(self.setup.receiver.course_delay_s, 5.0) + 2.0
        while len(self._hist) > 2 and self._hist[1][0] < t_s - keep_s:
            self._hist.popleft()

    def _delay_increments(self, t_s: float, delay_s: float) -> tuple[np.ndarray, float]:
        """The IMU's velocity change (current heading frame, m/s) and yaw (rad) over
        ``[t - delay, t]``."""
        if delay_s <= 0 or len(self._hist) < 2:
            return np.zeros(2), 0.0
        h = np.array(self._hist)
        tb = max(t_s - delay_s, h[0, 0])
        we, wb = float(np.interp(t_s, h[:, 0], h[:, 1])), float(np.interp(tb, h[:, 0], h[:, 1]))
        dax = float(np.interp(t_s, h[:, 0], h[:, 2]) - np.interp(tb, h[:, 0], h[:, 2]))
        day = float(np.interp(t_s, h[:, 0], h[:, 3]) - np.interp(tb, h[:, 0], h[:, 3]))
        c, s = math.cos(we), math.sin(we)
        return np.array([c * dax + s * day, -s * dax + c * day]), we - wb

    def _yaw_rate_at(self, t_s: float) -> float:
        """The held raw yaw rate at ``t_s`` (rad/s): the slope of the raw heading integral
        over the history step holding it (the input is held over each step)."""
        h = self._hist
        if len(h) < 2 or t_s < h[0][0]:
            return 0.0
        for i in range(len(h) - 1, 0, -1):  # newest first: t - delay is a few steps back
            if h[i - 1][0] <= t_s:
                dt = h[i][0] - h[i - 1][0]
                return (h[i][4] - h[i - 1][4]) / dt if dt > 0 else 0.0
        return 0.0
    def _track_gyro_bias(self, t_s: float, m: GpsVelocityRecord, roll_rad: float,
                         pitch_rad: float) -> None:
        """Feed one GPS course to the gyro-bias tracker (as ``filter.gyro_bias_track``)."""
        tb = t_s - max(m.delay_s, 0.0)
        h = np.array(self._hist)
        w_b = float(np.interp(tb, h[:, 0], h[:, 4]))
        lv = antenna_lever_level_m(self._lever, np.array([roll_rad]), np.array([pitch_rad]))[0]
        _, spd, crs = gps_velocity_at_origin(m.vel_en_mps, self._yaw_rate_at(tb),
                                             m.course_rad, lv)
        rev = self._last_wheel_mps is not None and self._last_wheel_mps < 0
        self._gyro.add(t_s, crs, w_b, spd, rev)  # type: ignore[union-attr]

    # -------------------------------------------------------------- estimates
    def _emit(self) -> Estimate:
        core = self.core
        x = core.x  # type: ignore[union-attr]
        est = Estimate(core.t_s, x[0:3].copy(), x[3:6].copy(),  # type: ignore[union-attr]
                       float(x[6]), core.sigma_en_m(),  # type: ignore[union-attr]
                       core.dead_reckoning())  # type: ignore[union-attr]
        self._latest = est
        return est

    def _started(self, init: InitialState) -> None:
        self.core = EkfCore(self.cfg, self.layout, self.setup.vehicle, init)
        self.core.counts = self.counts
        rate = self.cfg.output_rate_hz
        self._next_out = math.ceil(init.t_s * rate - 1e-9) / rate

    def latest(self) -> Estimate | None:
        """The newest estimate so far."""
        return self._latest

    @property
    def events(self) -> tuple[BackendEvent, ...]:
        """The integrity events so far (inflations, resets), in time order; a caller that
        stacks the estimates passes them to ``Trajectory.from_estimates``."""
        return tuple(self.core.events) if self.core is not None else ()

    def push(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (time order); returns an estimate when an output time was
        passed (the newest one if several were)."""
        m = measurement
        t = float(m.t_s)
        if not math.isfinite(t) or (self._t is not None and t < self._t):
            self.counts.bump("skipped", "time going backwards or not finite")
            return None
        est = None
        if self.core is not None:
            step = 1.0 / self.cfg.output_rate_hz
            while self._next_out < t:
                self._advance(self._next_out)
                est = self._emit()
                self._next_out = round((self._next_out + step) * self.cfg.output_rate_hz) \
                    / self.cfg.output_rate_hz
        self._advance(t)
        self._handle(m, t)
        return est

    def _handle(self, m: Measurement, t: float) -> None:
        core, st = self.core, self.startup
        imu = self._imu
        roll = imu.roll_rad if imu is not None else 0.0
        pitch = imu.pitch_rad if imu is not None else 0.0
        if isinstance(m, ImuRecord):
            if not (np.all(np.isfinite(m.accel_level_mps2)) and math.isfinite(m.yaw_rate_radps)
                    and math.isfinite(m.roll_rad) and math.isfinite(m.pitch_rad)):
                self.counts.bump("skipped", "imu non-finite")
                return
            self._imu = m
            st.attitude(m.roll_rad, m.pitch_rad)
            return
        init = None
        if isinstance(m, GpsPositionRecord):
            if not np.all(np.isfinite(m.pos_enu_m)) or m.fix_quality in (0, 6):
                self.counts.bump("skipped", "gps_position non-finite, no fix or dead-reckoned")
                return
            self._fix_t.append(t)
            if core is None:
                init = st.add_fix(t, m.pos_enu_m, m.hdop, m.vdop)
            else:
                core.set_rate_factor(rate_sigma_factor(
                    fix_interval_s(np.asarray(self._fix_t)),
                    self.setup.receiver.white_decorrelation_s),
                    white_sigma_per_hdop_m(self.setup.receiver))
                core.set_course_sigma(self.setup.receiver.course_sigma_deg)
                core.gps_position(m.pos_enu_m, m.hdop, m.vdop, m.age_s, roll, pitch)
        elif isinstance(m, GpsVelocityRecord):
            if not (np.all(np.isfinite(m.vel_en_mps)) and math.isfinite(m.speed_mps)):
                self.counts.bump("skipped", "gps_velocity non-finite")
                return
            ddv, ddpsi = self._delay_increments(t, m.delay_s)
            vel, spd, crs = m.vel_en_mps, m.speed_mps, m.course_rad
            if self._gyro is not None and imu is not None and len(self._hist) >= 2:
                self._track_gyro_bias(t, m, roll, pitch)
            if core is None:
                init = st.add_course(t, crs, spd, ddpsi)
            else:
                if self.cfg.gps_velocity_lever_arm and imu is not None:
                    tb = t - max(m.delay_s, 0.0)
                    lv = antenna_lever_level_m(self._lever, np.array([roll]),
                                               np.array([pitch]))[0]
                    vel, spd, crs = gps_velocity_at_origin(
                        vel, self._yaw_rate_at(tb), float(core.x[PSI] - ddpsi), lv)
                core.gps_velocity(vel, spd, crs, ddv, ddpsi)
            if spd >= self.cfg.min_course_speed_mps:
                self._last_course_s = t
        elif isinstance(m, SpeedRecord):
            radar = m.source is SpeedSource.RADAR
            if not radar and m.valid and math.isfinite(m.speed_mps):
                self._last_wheel_mps = m.speed_mps  # the gyro-bias tracker's reversing flag
            use = self.cfg.use_radar if radar else self.cfg.use_wheel
            if not use:
                return
            if not m.valid or not math.isfinite(m.speed_mps):
                kind = "radar" if radar else "wheel"
                self.counts.bump("skipped", f"{kind} flagged invalid or non-finite")
                return
            if core is None:
                if not radar or st.speed_mps is None:
                    st.add_speed(m.speed_mps)
            else:
                core.speed(m.speed_mps, radar, roll, pitch)
        elif isinstance(m, HeadingRecord):
            if not self.cfg.use_magnetometer:
                return
            if not m.valid or not math.isfinite(m.heading_rad):
                self.counts.bump("skipped", "magnetometer flagged invalid or non-finite")
                return
            slot = math.floor(t * self.cfg.mag_max_rate_hz)
            if slot == self._mag_slot:
                return
            self._mag_slot = slot
            if core is not None and t - self._last_course_s < self.cfg.mag_course_holdoff_s:
                self.counts.bump("skipped", "magnetometer while the GPS course is used")
                return
            if core is None:
                init = st.add_heading(t, m.heading_rad)
            else:
                core.magnetometer(m.heading_rad)
        if init is None and core is None:
            init = st.parked_timeout(t)
        if init is not None:
            self._started(init)
