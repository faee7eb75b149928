"""The preprocessing of :func:`~agrinav.preprocess.build_stream`, record by record, for the
online mode: :class:`StreamingPreprocessor` takes live sensor messages (the run format's
topics and fields) and returns the stream's typed measurements.

It runs the same recursions as the batch path (the IMU filters are the same IIR filters,
stepped; speeds are held causally in both, and are 0 for the acceleration compensation
before the first speed message, when no standstill is judged either), so for the same
messages the output agrees with ``build_stream`` except:

- the source of that speed, and the sensors that judge standstill, are chosen as messages
  arrive (valid radar once one has been seen, else wheel, else GPS; standstill from the
  wheel and radar that have reported, else GPS), where batch chooses once for the whole run;
- the IMU filters are designed for ``imu_rate_hz`` when given, else for the first IMU
  interval (batch: the median interval); the first IMU sample is then returned together
  with the second;
- the CRS, when not given, is the UTM zone of the first usable fix that arrives.

One class with the state of one running front end; its steps call the batch path's named
equations (eq. (8)-(10) of :mod:`agrinav.preprocess.imu`), so it is kept whole.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from agrinav.config import Calibration, ReceiverModel, VehicleConfig
from agrinav.frames import geodetic_to_enu, mounting_matrix, resolve_crs
from agrinav.preprocess.attitude import (
    AttitudeFilterDesign,
)
from agrinav.preprocess.build import (
    REQUIRED,
    TOPIC_FIX,
    TOPIC_HITCH,
    TOPIC_IMU,
    TOPIC_RADAR,
    TOPIC_VEL,
    TOPIC_WHEEL,
    standstill_threshold_mps,
)
from agrinav.preprocess.gps import GPS_FIX, GPS_VEL, velocity_components
from agrinav.preprocess.iir import IirBank, lowpass1
from agrinav.preprocess.imu import (
    accel_level_of,
    euler_rates_of,
    lever_arm_terms_of,
    mounting_rpy,
    yaw_rate_of,
)
from agrinav.preprocess.magnetometer import MAG, corrected_field, mag_heading_rad
from agrinav.preprocess.settings import PreprocessSettings, RollPitchSource
from agrinav.preprocess.speeds import RADAR
from agrinav.preprocess.tally import Tally
from agrinav.stream import (
    GpsPositionRecord,
    GpsVelocityRecord,
    HeadingRecord,
    HeadingSource,
    HitchRecord,
    ImuRecord,
    Measurement,
    PreprocessReport,
    SpeedRecord,
    SpeedSource,
)


class _ImuFilters:
    """The IMU path's filter states at one design period."""

    def __init__(self, dt_s: float, s: PreprocessSettings) -> None:
        self.dt_s = dt_s
        self.gyro = IirBank(lowpass1(s.gyro_tau_s, dt_s), 3)
        self.speed = IirBank(lowpass1(s.speed_tau_s, dt_s), 1)
        d = AttitudeFilterDesign.of(dt_s, s)
        self.pre = IirBank(d.prefilter, 2)
        self.ref = IirBank(d.reference, 2)
        self.rate = IirBank(d.rate, 2)
        self.t_prev: float | None = None
        self.w_prev = [0.0, 0.0, 0.0]
        self.v_prev = 0.0
        self.min_still = max(int(round(s.standstill_min_s / dt_s)), 1)
        self.last_moving_t = -np.inf
        self.n_still = 0
        self.still_sum = [0.0, 0.0, 0.0]
        self.bias = [0.0, 0.0, 0.0]
        self.accel_sum = [0.0, 0.0, 0.0]  # level acceleration over the still samples
        # [t, gyro, level acceleration once computed, moving (None: GPS, judged later),
        # not confirmed] awaiting the standstill verdict
        self.pending: deque[list[Any]] = deque()


class StreamingPreprocessor:
    """Causal, record-by-record preprocessing for the online mode.

    Args:
        vehicle: geometry (lever arms, IMU mounting).
        receiver: the receiver model (its course delay when no magnetometer calibration).
        crs: the global frame; None: the UTM zone of the first usable fix.
        t0_ns: time origin of the records' ``t_s``, UNIX ns.
        calibration: magnetometer / mounting calibration, or None.
        settings: preprocessing constants.
        imu_rate_hz: the IMU's nominal rate (Hz) for the filter design; None: from the first
            interval.
    """

    def __init__(self, vehicle: VehicleConfig, receiver: ReceiverModel, crs: str | None,
                 t0_ns: int, calibration: Calibration | None = None,
                 settings: PreprocessSettings | None = None,
                 imu_rate_hz: float | None = None) -> None:
        self.vehicle = vehicle
        self.receiver = receiver
        self._crs = None if crs is None else resolve_crs(crs, np.nan, np.nan)
        self.t0_ns = int(t0_ns)
        self.calibration = calibration
        self.s = settings or PreprocessSettings()
        self.mount = mounting_rpy(vehicle, calibration)
        self._mt = mounting_matrix(self.mount).T  # row vectors: v_t = v_case @ M^T
        self._m_rows = [[float(x) for x in row] for row in mounting_matrix(self.mount)]
        self._lever = [float(x) for x in vehicle.imu_lever_arm_m]
        self.delay_s = receiver.course_delay_s
        if calibration is not None and calibration.magnetometer is not None:
            self.delay_s = calibration.magnetometer.course_delay_s
        self._tally = Tally()
        self._last_t: dict[str, int] = {}
        self._last_geo: tuple[float, float, float] | None = None
        self._geo_changed_t = 0.0
        self._wheel: float | None = None
        self._wheel_sign = 1.0
        self._radar_d: deque[float] = deque(maxlen=max(int(self.s.radar_window), 1))
        self._radar_ref: deque[float] = deque(maxlen=max(int(self.s.radar_window), 1))
        self._radar_ok: float | None = None
        self._gps_speed: float | None = None
        self._gps_eff: deque[tuple[float, float]] = deque(maxlen=64)
        self._imu: _ImuFilters | None = None
        self._imu_pending: tuple[float, Mapping[str, Any],
                                 tuple[float, bool | None, float] | None] | None = None
        self._imu_dt = None if imu_rate_hz is None else 1.0 / float(imu_rate_hz)
        self._mag_norm: IirBank | None = None

    @property
    def crs(self) -> str | None:
        """The global frame (None until chosen from the first fix)."""
        return self._crs

    @property
    def report(self) -> PreprocessReport:
        return self._tally.report()

    # ------------------------------------------------------------------ entry point

    def push(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> list[Measurement]:
        """One sensor message (a run-format topic, its time in UNIX ns, its fields) ->
        the measurements it yields (possibly none). Unknown topics are ignored; bad
        messages (non-finite required values, time not increasing) are skipped and counted
        in :attr:`report`."""
        req = REQUIRED.get(topic)
        if req is None:
            return []
        t_ns = int(t_ns)
        last = self._last_t.get(topic)
        if last is not None and t_ns <= last:
            self._tally.add(topic, "skipped: time going backwards or duplicated")
            return []
        for k in req:
            v = fields.get(k)
            try:
                ok = v is not None and bool(np.all(np.isfinite(np.asarray(v, dtype=float))))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                self._tally.add(topic, f"skipped: '{k}' not finite")
                return []
        self._last_t[topic] = t_ns
        t_s = (t_ns - self.t0_ns) * 1e-9
        if topic == TOPIC_FIX:
            return self._fix(t_s, fields)
        if topic == TOPIC_VEL:
            return self._vel(t_s, fields)
        if topic == TOPIC_WHEEL:
            v = float(fields["speed_mps"])
            self._wheel = v
            if v > self.s.wheel_sign_deadband_mps:
                self._wheel_sign = 1.0
            elif v < -self.s.wheel_sign_deadband_mps:
                self._wheel_sign = -1.0
            return [SpeedRecord(t_s, v, True, SpeedSource.WHEEL)]
        if topic == TOPIC_RADAR:
            return self._radar(t_s, float(fields["speed_mps"]))
        if topic == TOPIC_HITCH:
            return [HitchRecord(t_s, float(fields["angle_rad"]))]
        assert topic == TOPIC_IMU
        return self._imu_msg(t_s, fields)

    # ------------------------------------------------------------------ GPS

    def _fix(self, t_s: float, f: Mapping[str, Any]) -> list[Measurement]:
        lat, lon, alt = (float(f[k]) for k in ("latitude_deg", "longitude_deg", "altitude_m"))
        q = _int(f.get("fix_quality"), -1)
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            self._tally.add(GPS_FIX, "skipped: latitude/longitude out of range")
            return []
        if q == 0:
            self._tally.add(GPS_FIX, "skipped: fix quality 0 (no fix)")
            return []
        if q < 0:
            self._tally.add(GPS_FIX, "fix quality unknown, taken as 1 (GPS)")
            q = 1
        if self._crs is None:
            self._crs = resolve_crs(None, lat, lon)
        geo = (lat, lon, alt)
        if geo != self._last_geo:
            self._geo_changed_t = t_s
            self._last_geo = geo
        pos = geodetic_to_enu(lat, lon, alt, self._crs)
        sig = np.array([_float(f.get("sigma_east_m")), _float(f.get("sigma_north_m"))])
        return [GpsPositionRecord(t_s, pos, _float(f.get("hdop")), _float(f.get("vdop")), q,
                                  t_s - self._geo_changed_t, sig)]

    def _vel(self, t_s: float, f: Mapping[str, Any]) -> list[Measurement]:
        v = float(f["speed_mps"])
        if v < 0:
            self._tally.add(GPS_VEL, "skipped: negative speed over ground")
            return []
        psi, ven = velocity_components(np.array([v]), np.array([float(f["course_deg"])]))
        self._gps_speed = v
        self._gps_eff.append((t_s - self.delay_s, v))
        return [GpsVelocityRecord(t_s, v, float(psi[0]), ven[0], float(self.delay_s))]

    # ------------------------------------------------------------------ speeds

    def _radar(self, t_s: float, radar: float) -> list[Measurement]:
        mag = abs(radar)
        if self._wheel is not None:
            signed = mag * self._wheel_sign
            ref = self._wheel
        else:
            self._tally.note(RADAR, "no wheel speed: radar sign taken as forward")
            signed = mag
            if not self._radar_ref:
                self._radar_ref.extend([mag] * self._radar_ref.maxlen)  # type: ignore[operator]
            self._radar_ref.append(mag)
            ref = float(np.median(self._radar_ref))
        d = signed - ref
        if not self._radar_d:
            self._radar_d.extend([d] * self._radar_d.maxlen)  # type: ignore[operator]
        self._radar_d.append(d)
        med = float(np.median(self._radar_d))
        bad = abs(d - med) > self.s.radar_threshold_mps + self.s.radar_threshold_rel * abs(ref)
        if bad:
            self._tally.add(RADAR, "flagged: outlier (valid=False)")
        else:
            self._radar_ok = signed
        return [SpeedRecord(t_s, signed, not bad, SpeedSource.RADAR)]

    def _speed_now(self) -> tuple[float, bool | None, float] | None:
        """The held forward speed (m/s, the batch path's preference: radar, wheel, GPS), the
        standstill verdict of the tractor's sensors (build.forward_speed_at: moving when the
        wheel or the valid radar is at or above its threshold; None when GPS has to judge)
        and the GPS threshold (m/s), or None before any speed."""
        v = next((x for x in (self._radar_ok, self._wheel, self._gps_speed) if x is not None),
                 None)
        if v is None:
            return None
        if self._wheel is None and self._radar_ok is None:
            return v, None, standstill_threshold_mps("gps", self.s, self.receiver)
        moving = any(u is not None and abs(u) >= standstill_threshold_mps(src, self.s,
                                                                          self.receiver)
                     for u, src in ((self._wheel, "wheel"), (self._radar_ok, "radar")))
        return v, moving, 0.0

    def _gps_slow(self, t_s: float, threshold_mps: float) -> bool:
        """build.gps_slow for one time: the reports on both sides of ``t_s`` on the
        delay-corrected axis are below the threshold."""
        prev = nxt = None
        for te, v in self._gps_eff:
            if te <= t_s:
                prev = v
            if te >= t_s and nxt is None:
                nxt = v
        return (prev is not None and nxt is not None and abs(prev) < threshold_mps
                and abs(nxt) < threshold_mps)

    @staticmethod
    def _still_step(st: _ImuFilters, t_s: float, w_raw: list[float], moving: bool,
                    trim_s: float, confirmed: bool) -> bool:
        """standstill.standstill_mask and the running sums of gyro_bias_causal, one
        sample in time order (``confirmed``: no moving sample within the confirmation time
        after it); True when the sample joined the standstill sums (the caller adds its
        level acceleration to ``accel_sum``)."""
        if moving:
            st.last_moving_t = t_s
        elif confirmed and t_s - st.last_moving_t >= trim_s:
            st.n_still += 1
            for i in range(3):
                st.still_sum[i] += w_raw[i]
            return True
        return False

    def _standstill(self, st: _ImuFilters, t_s: float, w_raw: list[float],
                    held: tuple[float, bool | None, float] | None, turning: bool = False
                    ) -> list[Any] | None:
        """Queue one sample for its standstill verdict and judge the queued samples whose
        verdict is due (build.imu_block: the lag of HeldSpeed); returns the current
        sample's queue entry [t, gyro, level acceleration, moving, unconfirmed] when it
        joined the sums before its level acceleration is known (lag 0), else None."""
        s = self.s
        gps = held is not None and held[1] is None
        moving: bool | None = True if held is None else held[1]
        entry: list[Any] = [t_s, w_raw, None, moving, bool(moving), turning]
        if moving:
            # samples up to standstill_confirm_s before a moving one are not still
            confirm = max(float(s.standstill_confirm_s), 0.0)
            for e in reversed(st.pending):
                if e[4] or t_s - e[0] > confirm:
                    break
                e[4] = True
        st.pending.append(entry)
        lag = (self.delay_s + s.gps_standstill_margin_s if gps
               else max(float(s.standstill_confirm_s), 0.0))
        current = None
        while st.pending and st.pending[0][0] <= t_s - lag:
            tk, wk, ak, mk, bad, turn = st.pending.popleft()
            if mk is None:  # GPS reports late: judged once the reports around it are in
                assert held is not None
                mk = turn or not self._gps_slow(tk, held[2])
            if self._still_step(st, tk, wk, mk, s.standstill_trim_s, not bad):
                if ak is None:
                    current = entry
                else:
                    for i in range(3):
                        st.accel_sum[i] += ak[i]
        return current

    # ------------------------------------------------------------------ IMU

    def _imu_msg(self, t_s: float, f: Mapping[str, Any]) -> list[Measurement]:
        if self._imu is None:
            if self._imu_dt is None:
                if self._imu_pending is None:
                    # held with the speed it saw, so that later messages do not leak in
                    self._imu_pending = (t_s, dict(f), self._speed_now())
                    return []
                self._imu_dt = t_s - self._imu_pending[0]
            self._imu = _ImuFilters(self._imu_dt, self.s)
            out: list[Measurement] = []
            if self._imu_pending is not None:
                out = self._imu_sample(*self._imu_pending)
                self._imu_pending = None
            return out + self._imu_sample(t_s, f, self._speed_now())
        return self._imu_sample(t_s, f, self._speed_now())

    def _imu_sample(self, t_s: float, f: Mapping[str, Any],
                    held: tuple[float, bool | None, float] | None) -> list[Measurement]:
        """One IMU sample: the batch path's math (build.imu_block, standstill.py,
        attitude.py, imu.py) written out in floats, one sample at a time."""
        st = self._imu
        assert st is not None
        s = self.s
        m = self._m_rows
        a_c = [float(v) for v in f["accel_mps2"]]
        g_c = [float(v) for v in f["gyro_radps"]]
        f_t = [m[i][0] * a_c[0] + m[i][1] * a_c[1] + m[i][2] * a_c[2] for i in range(3)]
        w_raw = [m[i][0] * g_c[0] + m[i][1] * g_c[1] + m[i][2] * g_c[2] for i in range(3)]
        v_held = None if held is None else held[0]
        w_sr = st.gyro.step(w_raw)  # raw rates smoothed and differentiated (build.imu_block)
        # standstill gyro and accelerometer bias (standstill.py); with GPS speed, not
        # while the gyro turns (build.imu_block)
        turning = (held is not None and held[1] is None and math.sqrt(
            w_sr[0] ** 2 + w_sr[1] ** 2 + w_sr[2] ** 2) > s.gps_standstill_max_rate_radps)
        current = self._standstill(st, t_s, w_raw, held, turning)
        if st.n_still >= st.min_still:
            st.bias = [v / st.n_still for v in st.still_sum]
        w_t = [w_raw[i] - st.bias[i] for i in range(3)]
        w_s = [w_sr[i] - st.bias[i] for i in range(3)]
        v = st.speed.step([0.0 if v_held is None else v_held])[0]
        if st.t_prev is None:
            w_dot = [0.0, 0.0, 0.0]
            v_dot = 0.0
        else:
            dt = t_s - st.t_prev
            w_dot = [(w_sr[i] - st.w_prev[i]) / dt for i in range(3)]
            v_dot = (v - st.v_prev) / dt
        st.t_prev, st.w_prev, st.v_prev = t_s, w_sr, v
        lev = lever_arm_terms_of(w_s, w_dot, self._lever)  # eq. (10) terms
        f_o = [f_t[i] - lev[i] for i in range(3)]
        # gravity reaction: minus the origin's [dv/dt, w_z v, -w_y v] (attitude.py)
        gx, gy, gz = f_o[0] - v_dot, f_o[1] - w_s[2] * v, f_o[2] + w_s[1] * v
        acc = [math.atan2(gy, gz), math.atan2(-gx, math.hypot(gy, gz))]
        pre = st.pre.step(acc)
        rates = euler_rates_of(w_t, math.sin(pre[0]), math.cos(pre[0]), math.tan(pre[1]),
                               math.cos(pre[1]))[:2]  # eq. (8)-(9)
        ref = st.ref.step(acc)
        rat = st.rate.step(rates)
        roll, pitch = ref[0] + rat[0], ref[1] + rat[1]
        e = f.get("euler_rad")
        unit = False
        use_unit = e is not None and (self.s.roll_pitch_source is RollPitchSource.UNIT
                                      or held is None)  # RollPitchSource's rule
        if use_unit:
            e = [float(x) for x in np.asarray(e, dtype=float).reshape(-1)]
            if len(e) == 3 and all(math.isfinite(x) for x in e):
                unit = True
                sr, cr = math.sin(e[0]), math.cos(e[0])
                sp, cp = math.sin(e[1]), math.cos(e[1])
                bc = (-sp, sr * cp, cr * cp)  # the case's bottom row, yaw-free (imu.py)
                b = [bc[0] * m[i][0] + bc[1] * m[i][1] + bc[2] * m[i][2] for i in range(3)]
                roll = math.atan2(b[1], b[2])
                pitch = -math.asin(min(1.0, max(-1.0, b[0])))
        sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
        a_raw = list(accel_level_of(f_o, sr, cr, sp, cp, s.gravity_mps2))  # eq. (10)
        st.pending[-1][2] = a_raw
        if current is not None:
            for i in range(3):
                st.accel_sum[i] += a_raw[i]
        if held is not None and st.n_still >= st.min_still:  # as build.imu_block
            # horizontally only with the unit's angles (the filter's tilt absorbs it)
            a_raw = list(a_raw)  # the queued entry keeps the uncorrected value
            for i in (range(3) if unit else (2,)):
                a_raw[i] -= st.accel_sum[i] / st.n_still
        a_lvl = np.array(a_raw)
        out: list[Measurement] = [ImuRecord(t_s, np.array(f_t), np.array(w_raw), roll, pitch,
                                            a_lvl, yaw_rate_of(w_t[1], w_t[2], sr, cr, cp))]
        mag = f.get("mag")
        if mag is not None and np.asarray(mag, dtype=float).shape == (3,):
            m_t = np.asarray(mag, dtype=float)[None, :] @ self._mt
            if np.all(np.isfinite(m_t)):
                out.extend(self._heading(t_s, m_t, np.array([roll]), np.array([pitch])))
        return out

    def _heading(self, t_s: float, m_t: np.ndarray, r1: np.ndarray, p1: np.ndarray
                 ) -> list[Measurement]:
        cal = self.calibration
        if cal is None or cal.magnetometer is None:
            self._tally.note(MAG, "magnetometer not calibrated: no magnetometer heading")
            return []
        psi = float(np.asarray(mag_heading_rad(m_t, r1, p1, cal.magnetometer),
                               dtype=float).reshape(-1)[0])
        finite = bool(np.isfinite(psi))
        if not finite:
            self._tally.add(MAG, "flagged: heading not finite (valid=False)")
        norm = float(np.linalg.norm(corrected_field(m_t, cal.magnetometer)))
        if self._mag_norm is None:
            assert self._imu is not None
            self._mag_norm = IirBank(lowpass1(self.s.mag_norm_tau_s, self._imu.dt_s), 1)
        ref = self._mag_norm.step([norm])[0]
        calm = abs(norm - ref) <= self.s.mag_norm_tolerance * abs(ref)
        if finite and not calm:
            self._tally.add(MAG, "flagged: field magnitude disturbed (valid=False)")
        return [HeadingRecord(t_s, psi if finite else 0.0, finite and calm,
                              HeadingSource.MAGNETOMETER)]


def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _int(v: Any, default: int) -> int:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return default
    return int(f) if np.isfinite(f) else default
