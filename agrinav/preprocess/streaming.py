"""The preprocessing of :func:`~agrinav.preprocess.build_stream`, record by record, for the
online mode: :class:`StreamingPreprocessor` takes live sensor messages (the run format's
topics and fields) and returns the stream's typed measurements.

It runs the same recursions as the batch path (the IMU filters are the same IIR filters,
stepped; speeds are held causally in both), so for the same messages the output agrees with
``build_stream`` except:

- before the first speed message the IMU's acceleration compensation uses speed 0 (batch
  holds the first speed back to the start of the run); in both, no standstill (gyro bias)
  is judged before it;
- the source of that speed is chosen as messages arrive (wheel once one has been seen, else
  valid radar, else GPS), where batch chooses once for the whole run;
- the IMU filters are designed for ``imu_rate_hz`` when given, else for the first IMU
  interval (batch: the median interval); the first IMU sample is then returned together
  with the second.
- the CRS, when not given, is the UTM zone of the first usable fix that arrives.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from agrinav.config import Calibration, ReceiverModel, VehicleConfig
from agrinav.frames import geodetic_to_enu, mounting_matrix, resolve_crs
from agrinav.preprocess.attitude import (
    AttitudeFilterDesign,
    roll_pitch_from_gravity,
    vehicle_acceleration_tractor,
)
from agrinav.preprocess.build import (
    REQUIRED,
    TOPIC_FIX,
    TOPIC_HITCH,
    TOPIC_IMU,
    TOPIC_RADAR,
    TOPIC_VEL,
    TOPIC_WHEEL,
)
from agrinav.preprocess.gps import GPS_FIX, GPS_VEL, velocity_components
from agrinav.preprocess.iir import lowpass1
from agrinav.preprocess.imu import (
    accel_level,
    euler_rates,
    mounting_rpy,
    roll_pitch_from_unit_m,
    specific_force_at_origin,
    yaw_rate,
)
from agrinav.preprocess.magnetometer import MAG
from agrinav.preprocess.settings import PreprocessSettings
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
        self.gyro = lowpass1(s.gyro_tau_s, dt_s).stepper()
        self.speed = lowpass1(s.speed_tau_s, dt_s).stepper()
        d = AttitudeFilterDesign.of(dt_s, s)
        self.pre = d.prefilter.stepper()
        self.ref = d.reference.stepper()
        self.rate = d.rate.stepper()
        self.t_prev: float | None = None
        self.w_prev = np.zeros(3)
        self.v_prev = 0.0
        self.min_still = max(int(round(s.standstill_min_s / dt_s)), 1)
        self.last_moving_t = -np.inf
        self.n_still = 0
        self.still_sum = np.zeros(3)
        self.bias = np.zeros(3)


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
        self._imu: _ImuFilters | None = None
        self._imu_pending: tuple[float, Mapping[str, Any], float | None] | None = None
        self._imu_dt = None if imu_rate_hz is None else 1.0 / float(imu_rate_hz)
        self._mag_warned = False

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

    def _speed_now(self) -> float | None:
        for v in (self._wheel, self._radar_ok, self._gps_speed):
            if v is not None:
                return v
        return None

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

    def _imu_sample(self, t_s: float, f: Mapping[str, Any], v_held: float | None
                    ) -> list[Measurement]:
        st = self._imu
        assert st is not None
        s = self.s
        f_t = np.asarray(f["accel_mps2"], float)[None, :] @ self._mt
        w_raw = np.asarray(f["gyro_radps"], float)[None, :] @ self._mt
        if v_held is not None:  # standstill gyro bias, as standstill.py does for a run
            if abs(v_held) >= s.standstill_speed_mps:
                st.last_moving_t = t_s
            elif t_s - st.last_moving_t >= s.standstill_trim_s:
                st.n_still += 1
                st.still_sum += w_raw[0]
                if st.n_still >= st.min_still:
                    st.bias = st.still_sum / st.n_still
        w_t = w_raw - st.bias
        w_s = st.gyro.step(w_t[0])
        v = float(st.speed.step(0.0 if v_held is None else v_held))
        if st.t_prev is None:
            w_dot = np.zeros(3)
            v_dot = 0.0
        else:
            dt = t_s - st.t_prev
            w_dot = (w_s - st.w_prev) / dt
            v_dot = (v - st.v_prev) / dt
        st.t_prev, st.w_prev, st.v_prev = t_s, np.array(w_s), v
        f_o = specific_force_at_origin(f_t, w_s[None, :], w_dot[None, :],
                                       self.vehicle.imu_lever_arm_m)
        g_t = f_o - vehicle_acceleration_tractor(w_s[None, :], np.array([v]),
                                                 np.array([v_dot]))
        acc = np.array([a[0] for a in roll_pitch_from_gravity(g_t)])
        pre = st.pre.step(acc)
        rates = euler_rates(w_t, pre[None, 0], pre[None, 1])[0, :2]
        ang = st.ref.step(acc) + st.rate.step(rates)
        roll, pitch = float(ang[0]), float(ang[1])
        e = f.get("euler_rad")
        if e is not None:
            e = np.asarray(e, dtype=float).reshape(-1)
            if e.shape == (3,) and np.all(np.isfinite(e)):
                r_u, p_u = roll_pitch_from_unit_m(e[None, :], self._mt.T)
                roll, pitch = float(r_u[0]), float(p_u[0])
        r1, p1 = np.array([roll]), np.array([pitch])
        a_lvl = accel_level(f_o, r1, p1, s.gravity_mps2)[0]
        out: list[Measurement] = [ImuRecord(t_s, f_t[0], w_raw[0], roll, pitch, a_lvl,
                                            float(yaw_rate(w_t, r1, p1)[0]))]
        m = f.get("mag")
        if m is not None and np.asarray(m, dtype=float).shape == (3,):
            m_t = np.asarray(m, dtype=float)[None, :] @ self._mt
            if np.all(np.isfinite(m_t)):
                out.extend(self._heading(t_s, m_t, r1, p1))
        return out

    def _heading(self, t_s: float, m_t: np.ndarray, r1: np.ndarray, p1: np.ndarray
                 ) -> list[Measurement]:
        cal = self.calibration
        if cal is None or cal.magnetometer is None:
            self._tally.note(MAG, "magnetometer not calibrated: no magnetometer heading")
            return []
        from agrinav.calibration.magnetometer import mag_heading_rad

        psi = float(np.asarray(mag_heading_rad(m_t, r1, p1, cal.magnetometer),
                               dtype=float).reshape(-1)[0])
        ok = bool(np.isfinite(psi))
        if not ok:
            self._tally.add(MAG, "flagged: heading not finite (valid=False)")
        return [HeadingRecord(t_s, psi if ok else 0.0, ok, HeadingSource.MAGNETOMETER)]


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
