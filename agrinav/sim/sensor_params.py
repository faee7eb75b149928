"""Simulator sensor parameters: the ``sensors`` section of a vehicle JSON file, typed.

Every key is optional; a missing key takes the default below (the values of
``data/vehicles/default-tractor.json``). A present key with a bad value raises
:class:`~agrinav.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from agrinav.errors import ConfigError


@dataclass(frozen=True)
class SensorParams:
    """Sensor models of the simulated tractor (units in the names).

    IMU (MT9 class, case axes): white noise per sample, per-run biases (accelerometer
    ~N(0, accel_bias_sigma); gyro magnitude uniform in ``gyro_bias_range_radps`` with a
    random sign per axis). Magnetometer in uT, see :mod:`agrinav.sim.imu` for the model.
    ``euler_*``: the unit's own orientation filter (lag, noise, and the fraction of the
    accelerometer's apparent tilt under acceleration that leaks into roll/pitch).
    Speeds at their own rates; wheel slip per field pass drawn in ``wheel_slip_range``
    (``wheel_slip_road`` on the road); radar outliers as a fraction of samples.
    ``reference_*``: RTK reference noise per axis. ``*_lsb_*``: output resolution (the
    sensors' quantization step; ISOBUS speeds resolve 1 mm/s).
    """

    imu_rate_hz: float = 100.0
    accel_noise_mps2: float = 0.08
    accel_bias_sigma_mps2: float = 0.05
    gyro_noise_radps: float = 0.01
    gyro_bias_range_radps: tuple[float, float] = (0.0087, 0.0175)
    mag_noise_uT: float = 0.3
    mag_hard_iron_uT: tuple[float, float, float] = (6.0, -4.0, 3.0)
    mag_soft_iron: tuple[tuple[float, float, float], ...] = (
        (1.06, 0.04, -0.02), (0.04, 0.95, 0.015), (-0.02, 0.015, 1.02))
    mag_disturbance_sigma_uT: float = 0.8
    mag_disturbance_tau_s: float = 30.0
    earth_field_total_uT: float = 52.0
    earth_field_inclination_deg: float = 74.5
    earth_field_declination_deg: float = 9.5
    euler_noise_rad: float = 0.003
    euler_lag_s: float = 0.3
    euler_accel_tilt_fraction: float = 0.15
    wheel_rate_hz: float = 10.0
    wheel_noise_mps: float = 0.02
    wheel_slip_range: tuple[float, float] = (0.02, 0.10)
    wheel_slip_road: float = 0.01
    radar_rate_hz: float = 10.0
    radar_noise_mps: float = 0.03
    radar_scale_error: float = 0.01
    radar_outlier_fraction: float = 0.03
    radar_outlier_sigma_mps: float = 1.5
    steering_noise_rad: float = 0.003
    steering_offset_rad: float = 0.01
    hitch_noise_rad: float = 0.005
    reference_sigma_m: float = 0.01
    reference_sigma_up_m: float = 0.02
    accel_lsb_mps2: float = 0.001
    gyro_lsb_radps: float = 0.0001
    mag_lsb_uT: float = 0.01
    euler_lsb_rad: float = 0.0001
    speed_lsb_mps: float = 0.001
    angle_lsb_rad: float = 0.0001

    @staticmethod
    def from_dict(obj: dict[str, Any], where: str = "vehicle sensors") -> SensorParams:
        """Typed parameters from a vehicle file's ``sensors`` section (unknown keys such
        as notes are ignored)."""
        d = SensorParams()
        kw: dict[str, Any] = {}
        for f in fields(SensorParams):
            if f.name not in obj:
                continue
            default = getattr(d, f.name)
            val = obj[f.name]
            try:
                if f.name == "mag_soft_iron":
                    m = np.asarray(val, dtype=float)
                    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
                        raise ValueError
                    if abs(np.linalg.det(m)) < 1e-6:
                        raise ConfigError(f"{where}: 'mag_soft_iron' is singular")
                    kw[f.name] = tuple(tuple(float(x) for x in r) for r in m)
                elif isinstance(default, tuple):
                    t = tuple(float(x) for x in val)
                    if len(t) != len(default) or not all(math.isfinite(x) for x in t):
                        raise ValueError
                    kw[f.name] = t
                else:
                    x = float(val)
                    if not math.isfinite(x):
                        raise ValueError
                    kw[f.name] = x
            except (TypeError, ValueError):
                raise ConfigError(f"{where}: '{f.name}' has a bad value {val!r} (expected "
                                  f"the shape of {default!r})") from None
        p = SensorParams(**kw)
        for name in ("imu_rate_hz", "wheel_rate_hz", "radar_rate_hz", "euler_lag_s",
                     "mag_disturbance_tau_s", "accel_lsb_mps2", "gyro_lsb_radps", "mag_lsb_uT",
                     "euler_lsb_rad", "speed_lsb_mps", "angle_lsb_rad"):
            if getattr(p, name) <= 0.0:
                raise ConfigError(f"{where}: '{name}' must be > 0, got {getattr(p, name)}")
        if not 0.0 <= p.radar_outlier_fraction < 0.5:
            raise ConfigError(f"{where}: 'radar_outlier_fraction' must be in [0, 0.5)")
        return p

    def earth_field_enu_uT(self) -> np.ndarray:
        """The earth's field in East, North, Up (uT): horizontal part towards magnetic North
        (declination east of true North), pointing down by the inclination."""
        inc = math.radians(self.earth_field_inclination_deg)
        dec = math.radians(self.earth_field_declination_deg)
        h = self.earth_field_total_uT * math.cos(inc)
        return np.array([h * math.sin(dec), h * math.cos(dec),
                         -self.earth_field_total_uT * math.sin(inc)])
