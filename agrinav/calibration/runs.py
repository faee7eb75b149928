"""Calibrations from a whole run and the calibration file: the notebook-level entry points
behind ``agrinav calibrate`` (they read nothing from disk themselves but the file writer).

Case vectors (magnetometer, gyro) go to tractor axes with the mounting the front end uses
(:func:`agrinav.preprocess.imu.mounting_rpy`: a mounting calibration's roll and pitch over
the vehicle file's); roll and pitch come from the preprocessed stream (the unit's own
``euler_rad`` when the run has it, else the front end's attitude filter).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from agrinav.atomic import write_text_atomic
from agrinav.calibration.magnetometer import (
    DEFAULT_INCLINATION_RAD,
    MagFit,
    fit_magnetometer,
)
from agrinav.calibration.mounting import (
    MountingFit,
    gravity_direction,
    mounting_path,
    mounting_static,
    stationary_mask,
)
from agrinav.config import Calibration, load_calibration, merge_calibrations
from agrinav.errors import ConfigError, InputError
from agrinav.frames import geodetic_to_enu, mounting_matrix, resolve_crs, rot_z
from agrinav.preprocess.build import BuildMemo, build_stream
from agrinav.preprocess.imu import mounting_rpy
from agrinav.runformat import Run
from agrinav.stream import MeasurementStream

# Geomagnetic north pole of a centred dipole (about 2020), deg: only for a prior.
_DIPOLE_POLE_LAT_DEG = 80.7
_DIPOLE_POLE_LON_DEG = -72.7


def dipole_inclination_rad(lat_deg: float, lon_deg: float) -> float:
    """Inclination (rad, down from horizontal) of a centred-dipole Earth field at a point
    (deg): ``tan I = 2 tan(geomagnetic latitude)``; a few degrees off the real field, which
    is enough for the prior of the magnetometer fit."""
    p, lp = math.radians(_DIPOLE_POLE_LAT_DEG), math.radians(_DIPOLE_POLE_LON_DEG)
    f, lo = math.radians(lat_deg), math.radians(lon_deg)
    s = math.sin(f) * math.sin(p) + math.cos(f) * math.cos(p) * math.cos(lo - lp)
    lat_m = math.asin(max(-1.0, min(1.0, s)))
    return math.atan(2.0 * math.tan(lat_m))


def _stream(run: Run, calibration: Calibration | None, memo: BuildMemo | None = None
            ) -> MeasurementStream:
    return build_stream(run, calibration=calibration, memo=memo)


def _mount(run: Run, calibration: Calibration | None) -> np.ndarray:
    return mounting_rpy(run.vehicle, calibration)


def magnetometer_from_run(run: Run, calibration: Calibration | None = None,
                          inclination_rad: float | None = None, memo: BuildMemo | None = None,
                          **options: float) -> MagFit:
    """Fit the magnetometer calibration of a run (paper Section III.A).

    Args:
        run: a run with ``/imu`` magnetometer samples and ``/gps/velocity``.
        calibration: an existing calibration; its mounting is used, its magnetometer part
            ignored.
        inclination_rad: the Earth field's inclination, rad (default: a dipole model at the
            first fix).
        memo: shared with a later build of the same run (it reuses this one's IMU block).
        options: passed to :func:`~agrinav.calibration.magnetometer.fit_magnetometer`.

    Raises:
        InputError: no magnetometer, no GPS velocity, too little usable driving.
    """
    imu = run.get("/imu")
    if imu is None or not imu.has("mag"):
        raise InputError(f"{run.path}: run has no magnetometer samples (/imu 'mag' field)")
    base = None if calibration is None or calibration.mounting is None else \
        Calibration(mounting=calibration.mounting)
    stream = _stream(run, base, memo)
    if stream.gps_vel is None or len(stream.gps_vel) < 3:
        raise InputError(f"{run.path}: run has no GPS course (/gps/velocity) to calibrate "
                         f"the magnetometer against")
    if stream.imu is None:
        raise InputError(f"{run.path}: no usable IMU samples")
    mag = np.asarray(imu.data["mag"], dtype=float)
    have = np.all(np.isfinite(mag), axis=1)
    t_mag = (imu.t_ns[have] - stream.t0_ns) * 1e-9
    m = mag[have] @ mounting_matrix(_mount(run, base)).T
    roll = np.interp(t_mag, stream.imu.t_s, stream.imu.roll_rad)
    pitch = np.interp(t_mag, stream.imu.t_s, stream.imu.pitch_rad)
    if inclination_rad is None:
        fix = run.get("/gps/fix")
        inclination_rad = DEFAULT_INCLINATION_RAD if fix is None else dipole_inclination_rad(
            float(np.nanmedian(fix["latitude_deg"])), float(np.nanmedian(fix["longitude_deg"])))
    gv = stream.gps_vel
    return fit_magnetometer(t_mag, m, roll, pitch, gv.t_s, gv.course_rad, gv.speed_mps,
                            antenna_lever_arm_m=run.vehicle.gps_antenna_m,
                            inclination_rad=float(inclination_rad), **options)


def _up_case(run: Run, calibration: Calibration | None, t_s_wanted: str) -> tuple[
        np.ndarray, np.ndarray]:
    """(t_s since the run start, unit gravity direction in case axes (N, 3)).

    ``t_s_wanted``: ``"static"`` uses the unit's euler_rad, else the accelerometer (at
    rest); ``"path"`` the unit's euler_rad, else the front end's attitude filter."""
    imu = run["/imu"]
    t = (imu.t_ns - run.start_ns) * 1e-9
    if imu.has("euler_rad"):
        e = np.asarray(imu.data["euler_rad"], dtype=float)
        ok = np.all(np.isfinite(e), axis=1)
        return t[ok], gravity_direction(e[ok, 0], e[ok, 1])
    if t_s_wanted == "static":
        a = np.asarray(imu["accel_mps2"], dtype=float)
        return t, a / np.linalg.norm(a, axis=1, keepdims=True)
    stream = _stream(run, calibration)
    if stream.imu is None:
        raise InputError(f"{run.path}: no usable IMU samples")
    up_t = gravity_direction(stream.imu.roll_rad, stream.imu.pitch_rad)
    m = mounting_matrix(_mount(run, calibration))
    t_st = stream.imu.t_s + (stream.t0_ns - run.start_ns) * 1e-9
    return t_st, up_t @ m  # v_case = M^T v_tractor


def mounting_from_run(run: Run, procedure: str, calibration: Calibration | None = None,
                      **options: float) -> MountingFit:
    """The IMU installation roll and pitch from a run (paper Section III.B).

    Args:
        run: ``static``: a run standing still in two opposite headings; ``path``: a run
            driving the same line in both directions (needs ``/gps/fix``).
        procedure: ``"static"`` or ``"path"``.
        calibration: an existing calibration (its mounting is the attitude filter's
            starting mounting in the path procedure without ``euler_rad``).
        options: passed to :func:`mounting_static` / :func:`mounting_path`.

    Raises:
        InputError: no IMU, no stationary segments, no matched passes.
    """
    if procedure not in ("static", "path"):
        raise InputError(f"unknown mounting procedure '{procedure}' (expected static or path)")
    imu = run.get("/imu")
    if imu is None:
        raise InputError(f"{run.path}: run has no IMU samples (/imu)")
    t_imu, up = _up_case(run, calibration, procedure)
    if procedure == "static":
        t = (imu.t_ns - run.start_ns) * 1e-9
        gyro = np.asarray(imu["gyro_radps"], dtype=float)
        gyro_t = gyro @ mounting_matrix(_mount(run, calibration)).T
        speed = run.get("/vehicle/wheel_speed") or run.get("/gps/velocity")
        st = None if speed is None else (speed.t_ns - run.start_ns) * 1e-9
        sv = None if speed is None else speed["speed_mps"]
        still = stationary_mask(t, gyro, st, sv)
        up_t = np.array([np.interp(t, t_imu, up[:, k]) for k in range(3)]).T
        return mounting_static(t, up_t, gyro_t[:, 2], still, **options)
    fix = run.get("/gps/fix")
    vel = run.get("/gps/velocity")
    if fix is None or vel is None:
        raise InputError(f"{run.path}: the path procedure needs GPS fixes and course "
                         f"(/gps/fix, /gps/velocity)")
    lat, lon = fix["latitude_deg"], fix["longitude_deg"]
    crs = resolve_crs(None, float(lat[0]), float(lon[0]))
    pos = geodetic_to_enu(lat, lon, fix["altitude_m"], crs)[:, :2]
    t_fix = (fix.t_ns - run.start_ns) * 1e-9
    t_vel = (vel.t_ns - run.start_ns) * 1e-9
    delay = 0.0
    if calibration is not None and calibration.magnetometer is not None:
        delay = calibration.magnetometer.course_delay_s
    else:
        from agrinav.config import load_receiver

        try:
            delay = load_receiver(run.vehicle.receiver).course_delay_s
        except ConfigError:
            delay = 0.0
    from agrinav.frames import course_deg_to_heading_rad

    course = np.unwrap(course_deg_to_heading_rad(vel["course_deg"]))
    psi = np.interp(t_fix + delay, t_vel, course)
    spd = np.interp(t_fix + delay, t_vel, vel["speed_mps"])
    # The ground under the tractor's footprint centre is what the pair must share.
    ant = np.asarray(run.vehicle.gps_antenna_m, dtype=float)
    off = np.array([0.5 * run.vehicle.wheelbase_m - ant[0], -ant[1], 0.0])
    centre = pos + (rot_z(psi) @ off)[:, :2]
    return mounting_path(t_imu, up, t_fix, centre, psi, spd, **options)


def write_calibration(path: str | Path, calibration: Calibration, merge: bool = True
                      ) -> Calibration:
    """Write a calibration JSON atomically (temporary name, then rename). With ``merge``
    an existing calibration file keeps its other part (magnetometer / mounting).

    Returns:
        What was written.

    Raises:
        ConfigError: ``path`` exists but is not a calibration file (it is left untouched).
        InputError: the directory cannot be written.
    """
    p = Path(path)
    out = calibration
    if merge and p.exists():
        out = merge_calibrations(load_calibration(p), calibration) or calibration
    text = json.dumps(out.to_dict(), indent=2, allow_nan=True) + "\n"
    write_text_atomic(p, text)
    return out
