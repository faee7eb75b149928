"""The measurement stream: what the front end hands to every back end.

One time-ordered set of typed measurements in the global frame (a projected CRS, axes
East, North, Up; DESIGN.md "Frames"). Batch consumers take the per-kind blocks as whole
arrays; streaming consumers iterate :meth:`MeasurementStream.records`, which yields one
typed record per measurement in time order.

Times inside the stream are float seconds since ``t0_ns`` (UNIX ns, UTC). Headings are
radians counter-clockwise from East. The tractor frame is x forward, y left, z up with the
origin on the ground under the rear axle centre (paper Section IV).

What the front end has done (paper Section V.B-C) and what is left to a back end:

- IMU: mounting rotation removed, so vectors are in tractor axes; roll and pitch of the
  tractor are given (from the unit's own ``euler_rad`` or the front end's attitude filter);
  the yaw rate is eq. (8)-(9)'s omega_z; ``accel_level_mps2`` is eq. (10) but for the final
  rotation about the vertical: lever-arm tangential and centripetal terms and gravity are
  removed and the vector is expressed in the *level heading frame* (x horizontal along the
  tractor's heading, z up). A back end rotates it by its own heading estimate:
  ``a_enu = Rz(psi) @ accel_level_mps2``. Raw specific force and rates in tractor axes are
  kept for IMU preintegration.
- GPS position: the antenna's position in the global frame. Eq. (3)'s lever-arm removal
  needs the heading, so a back end applies it with its own attitude
  (:func:`agrinav.frames.antenna_to_origin`).
- GPS velocity: split into East/North components, eq. (4)-(5), and the course converted to
  an ENU heading; ``delay_s`` is the receiver's course delay (calibrated or from the
  receiver model) that a back end compensates.
- Wheel and radar speeds: signed forward speeds (radar sign from the wheel speed, radar
  outliers flagged ``valid=False``); eq. (6)-(7)'s rotation into global components needs the
  heading and is :func:`agrinav.frames.forward_speed_to_enu`.
- Magnetometer: calibrated heading in ENU (Section III.A).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import Enum
from typing import Union

import numpy as np

from agrinav.config import ReceiverModel, VehicleConfig


class SpeedSource(Enum):
    WHEEL = "wheel"
    RADAR = "radar"


class HeadingSource(Enum):
    MAGNETOMETER = "magnetometer"


@dataclass(frozen=True)
class ImuBlock:
    """IMU samples in tractor axes (N samples).

    Attributes:
        t_s: sample times, s since t0.
        accel_tractor_mps2: (N, 3) specific force at the IMU, tractor axes, m/s^2 (gravity
            included: about +9.81 on z when level and at rest).
        gyro_tractor_radps: (N, 3) angular rate, tractor axes, rad/s.
        roll_rad, pitch_rad: (N,) tractor roll and pitch, rad.
        accel_level_mps2: (N, 3) kinematic acceleration of the tractor origin in the level
            heading frame, m/s^2 (eq. 10 without the yaw rotation; gravity removed).
        yaw_rate_radps: (N,) heading rate dpsi/dt from eq. (8)-(9), rad/s.
        gyro_bias_radps: (N, 3) the front end's gyro bias estimate (tractor axes, rad/s;
            from standstills, zero until one is seen) or None. ``gyro_tractor_radps`` is
            raw (bias included); roll, pitch, ``accel_level_mps2`` and ``yaw_rate_radps``
            are computed from the bias-corrected rates.
    """

    t_s: np.ndarray
    accel_tractor_mps2: np.ndarray
    gyro_tractor_radps: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    accel_level_mps2: np.ndarray
    yaw_rate_radps: np.ndarray
    gyro_bias_radps: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class GpsPositionBlock:
    """GPS antenna fixes in the global frame (M fixes).

    Attributes:
        t_s: fix times, s since t0.
        pos_enu_m: (M, 3) antenna position, m (East, North, ellipsoidal Up).
        hdop, vdop: (M,) dilution of precision (NaN when the source has none).
        fix_quality: (M,) NMEA GGA quality code (1 GPS, 2 DGPS, 4 RTK fixed, 5 float, 6 DR).
        age_s: (M,) age of the position, s: 0 for a fresh fix, the time since the position
            last changed when the receiver repeats an old one (the freshness rule).
        sigma_en_m: (M, 2) the source's own East/North sigma, m (NaN when unknown).
    """

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    fix_quality: np.ndarray
    age_s: np.ndarray
    sigma_en_m: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class GpsVelocityBlock:
    """GPS speed and course (M samples).

    Attributes:
        t_s: report times, s since t0.
        speed_mps: (M,) speed over ground, m/s.
        course_rad: (M,) course as an ENU heading (CCW from East), rad.
        vel_en_mps: (M, 2) East/North velocity, eq. (4)-(5), m/s.
        delay_s: the receiver's course/speed delay, s: the values describe t_s - delay_s.
    """

    t_s: np.ndarray
    speed_mps: np.ndarray
    course_rad: np.ndarray
    vel_en_mps: np.ndarray
    delay_s: float = 0.0

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class SpeedBlock:
    """Forward speed of the tractor (wheel-based or radar).

    Attributes:
        t_s: times, s since t0.
        speed_mps: (K,) signed forward speed, m/s (+ forward).
        valid: (K,) False where the front end flagged an outlier.
        source: which sensor.
    """

    t_s: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    source: SpeedSource

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class HeadingBlock:
    """Heading measurements (calibrated magnetometer), ENU, rad; ``valid`` False where the
    field was unusable (e.g. far from the calibrated magnitude)."""

    t_s: np.ndarray
    heading_rad: np.ndarray
    valid: np.ndarray
    source: HeadingSource = HeadingSource.MAGNETOMETER

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class HitchBlock:
    """Drawbar angle vs the tractor x axis, rad (+ left)."""

    t_s: np.ndarray
    angle_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


# ------------------------------------------------------------------ streaming records


@dataclass(frozen=True)
class ImuRecord:
    t_s: float
    accel_tractor_mps2: np.ndarray
    gyro_tractor_radps: np.ndarray
    roll_rad: float
    pitch_rad: float
    accel_level_mps2: np.ndarray
    yaw_rate_radps: float


@dataclass(frozen=True)
class GpsPositionRecord:
    t_s: float
    pos_enu_m: np.ndarray
    hdop: float
    vdop: float
    fix_quality: int
    age_s: float
    sigma_en_m: np.ndarray


@dataclass(frozen=True)
class GpsVelocityRecord:
    t_s: float
    speed_mps: float
    course_rad: float
    vel_en_mps: np.ndarray
    delay_s: float


@dataclass(frozen=True)
class SpeedRecord:
    t_s: float
    speed_mps: float
    valid: bool
    source: SpeedSource


@dataclass(frozen=True)
class HeadingRecord:
    t_s: float
    heading_rad: float
    valid: bool
    source: HeadingSource


@dataclass(frozen=True)
class HitchRecord:
    t_s: float
    angle_rad: float


Measurement = Union[  # noqa: UP007 - a runtime alias, kept readable
    ImuRecord, GpsPositionRecord, GpsVelocityRecord, SpeedRecord, HeadingRecord, HitchRecord
]


@dataclass(frozen=True)
class PreprocessReport:
    """What preprocessing skipped or flagged, counts per (sensor, reason)."""

    counts: dict[tuple[str, str], int] = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [f"{sensor}: {n} {reason}" for (sensor, reason), n in sorted(self.counts.items())]


@dataclass(frozen=True)
class MeasurementStream:
    """Everything a back end needs from one run, in the global frame.

    Attributes:
        t0_ns: time origin, UNIX ns (UTC); all ``t_s`` are seconds since it.
        crs: the global frame's CRS (e.g. ``"EPSG:32635"``), for converting estimates back.
        vehicle: geometry (lever arms, hitch).
        receiver: the cheap receiver's error model (colored-noise states).
        imu, gps_pos, gps_vel, wheel, radar, mag_heading, hitch: per-kind blocks, each
            None when the run has no such sensor.
        report: preprocessing counts.
    """

    t0_ns: int
    crs: str
    vehicle: VehicleConfig
    receiver: ReceiverModel
    imu: ImuBlock | None = None
    gps_pos: GpsPositionBlock | None = None
    gps_vel: GpsVelocityBlock | None = None
    wheel: SpeedBlock | None = None
    radar: SpeedBlock | None = None
    mag_heading: HeadingBlock | None = None
    hitch: HitchBlock | None = None
    report: PreprocessReport = field(default_factory=PreprocessReport)

    @property
    def blocks(self) -> list[object]:
        return [b for b in (self.imu, self.gps_pos, self.gps_vel, self.wheel, self.radar,
                            self.mag_heading, self.hitch) if b is not None and len(b)]

    @property
    def start_s(self) -> float:
        return min(float(b.t_s[0]) for b in self.blocks)  # type: ignore[attr-defined]

    @property
    def end_s(self) -> float:
        return max(float(b.t_s[-1]) for b in self.blocks)  # type: ignore[attr-defined]

    def records(self) -> Iterator[Measurement]:
        """All measurements as typed records in time order (ties: IMU first, then GPS
        position, GPS velocity, wheel, radar, heading, hitch)."""
        makers = []
        if self.imu is not None and len(self.imu):
            b = self.imu
            makers.append((b.t_s, lambda i, b=b: ImuRecord(
                float(b.t_s[i]), b.accel_tractor_mps2[i], b.gyro_tractor_radps[i],
                float(b.roll_rad[i]), float(b.pitch_rad[i]), b.accel_level_mps2[i],
                float(b.yaw_rate_radps[i]))))
        if self.gps_pos is not None and len(self.gps_pos):
            g = self.gps_pos
            makers.append((g.t_s, lambda i, g=g: GpsPositionRecord(
                float(g.t_s[i]), g.pos_enu_m[i], float(g.hdop[i]), float(g.vdop[i]),
                int(g.fix_quality[i]), float(g.age_s[i]), g.sigma_en_m[i])))
        if self.gps_vel is not None and len(self.gps_vel):
            v = self.gps_vel
            makers.append((v.t_s, lambda i, v=v: GpsVelocityRecord(
                float(v.t_s[i]), float(v.speed_mps[i]), float(v.course_rad[i]),
                v.vel_en_mps[i], float(v.delay_s))))
        for s in (self.wheel, self.radar):
            if s is not None and len(s):
                makers.append((s.t_s, lambda i, s=s: SpeedRecord(
                    float(s.t_s[i]), float(s.speed_mps[i]), bool(s.valid[i]), s.source)))
        if self.mag_heading is not None and len(self.mag_heading):
            h = self.mag_heading
            makers.append((h.t_s, lambda i, h=h: HeadingRecord(
                float(h.t_s[i]), float(h.heading_rad[i]), bool(h.valid[i]), h.source)))
        if self.hitch is not None and len(self.hitch):
            k = self.hitch
            makers.append((k.t_s, lambda i, k=k: HitchRecord(float(k.t_s[i]),
                                                             float(k.angle_rad[i]))))
        if not makers:
            return
        t_all = np.concatenate([t for t, _ in makers])
        which = np.concatenate([np.full(len(t), j, dtype=np.int32)
                                for j, (t, _) in enumerate(makers)])
        row = np.concatenate([np.arange(len(t)) for t, _ in makers])
        for j in np.lexsort((which, t_all)):
            yield makers[which[j]][1](int(row[j]))
