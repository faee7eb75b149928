"""Frames (DESIGN.md, "Frames and conventions") and the rotations between them.

Global frame: a projected CRS with axes East, North, Up (pyproj). Tractor frame: x forward,
y left, z up, origin on the ground under the rear axle centre. Attitude is roll phi, pitch
theta, yaw psi (ZYX): a tractor-frame vector v_t is ``R(phi, theta, psi) @ v_t`` in the
global frame, with ``R = Rz(psi) Ry(theta) Rx(phi)``; psi is the heading, CCW from East.

All functions take scalars or arrays (a leading sample axis) and are vectorized.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from agrinav.errors import InputError


def rot_x(phi_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about x by ``phi_rad`` (rad); shape (..., 3, 3)."""
    c, s = np.cos(phi_rad), np.sin(phi_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def rot_y(theta_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about y by ``theta_rad`` (rad); shape (..., 3, 3)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def rot_z(psi_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about z by ``psi_rad`` (rad); shape (..., 3, 3)."""
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def rot_rpy(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (rad): tractor (or case) axes to the parent frame."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def rpy_from_matrix(r: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad) of ZYX rotation matrices (..., 3, 3) -> (..., 3)."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], -1)


def wrap_angle(a_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a_rad) + np.pi) % (2.0 * np.pi) - np.pi


def course_deg_to_heading_rad(course_deg: np.ndarray | float) -> np.ndarray:
    """GPS course (deg clockwise from North) to heading (rad CCW from East), wrapped."""
    return wrap_angle(np.deg2rad(90.0 - np.asarray(course_deg, dtype=float)))


def heading_rad_to_course_deg(heading_rad: np.ndarray | float) -> np.ndarray:
    """Heading (rad CCW from East) to course (deg clockwise from North) in [0, 360)."""
    return (90.0 - np.rad2deg(np.asarray(heading_rad, dtype=float))) % 360.0


def antenna_to_origin(antenna_enu_m: np.ndarray, roll_rad, pitch_rad, yaw_rad,
                      lever_arm_m: np.ndarray) -> np.ndarray:
    """Eq. (3): tractor origin from the antenna position, ``p_t = p_GPS - R r^GPS``.

    Args:
        antenna_enu_m: (..., 3) antenna position in the global frame, m.
        roll_rad, pitch_rad, yaw_rad: tractor attitude, rad (yaw = heading CCW from East).
        lever_arm_m: (3,) antenna position in the tractor frame, m.
    """
    r = rot_rpy(roll_rad, pitch_rad, yaw_rad)
    return np.asarray(antenna_enu_m) - r @ np.asarray(lever_arm_m, dtype=float)


def origin_to_point(origin_enu_m: np.ndarray, roll_rad, pitch_rad, yaw_rad,
                    point_m: np.ndarray) -> np.ndarray:
    """A tractor-frame point (m) in the global frame: ``p_t + R r`` (inverse of eq. 3)."""
    r = rot_rpy(roll_rad, pitch_rad, yaw_rad)
    return np.asarray(origin_enu_m) + r @ np.asarray(point_m, dtype=float)


def forward_speed_to_enu(speed_mps, roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Eq. (6)-(7): a forward speed (m/s) as a global velocity ``R [v, 0, 0]^T``; (..., 3)."""
    r = rot_rpy(roll_rad, pitch_rad, yaw_rad)
    return r[..., :, 0] * np.asarray(speed_mps, dtype=float)[..., None]


@lru_cache(maxsize=16)
def _transformer(crs: str, inverse: bool):
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    try:
        target = CRS.from_user_input(crs)
    except CRSError:
        raise InputError(f"unknown CRS '{crs}' (expected e.g. EPSG:32635 or EPSG:2393)") from None
    if not target.is_projected:
        raise InputError(f"CRS '{crs}' is not a projected CRS (expected metres East/North)")
    src = CRS.from_epsg(4979)  # WGS84 3D: ellipsoidal heights pass through
    if inverse:
        return Transformer.from_crs(target, src, always_xy=True)
    return Transformer.from_crs(src, target, always_xy=True)


def _utm_exception_zone(lat_deg: float, lon_deg: float) -> int | None:
    """The zone of the UTM grid's two exceptions, which EPSG's areas of use do not encode:
    southern Norway (band V, 56-64 N) takes 3-12 E into zone 32, and Svalbard (band X,
    72-84 N) has zones 31, 33, 35 and 37 only."""
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:
        return 32
    if 72.0 <= lat_deg <= 84.0 and 0.0 <= lon_deg < 42.0:
        return 31 if lon_deg < 9.0 else 33 if lon_deg < 21.0 else 35 if lon_deg < 33.0 else 37
    return None


def _utm_band_zone(lat_deg: float, lon_deg: float) -> int | None:
    """The zone of a point strictly inside UTM's latitudes and off a zone edge: its 6-degree
    band, as EPSG's areas of use give it (a test holds the two equal); None for the rest,
    which pyproj's lookup decides. pyproj's database query costs about 0.1 s of CPU, a
    noticeable part of ``agrinav run`` on a short run."""
    if -80.0 < lat_deg < 84.0 and -180.0 <= lon_deg < 180.0 and lon_deg % 6.0 != 0.0:
        return int((lon_deg + 180.0) // 6.0) + 1
    return None


@lru_cache(maxsize=256)
def _utm_zone_from_pyproj(lat_deg: float, lon_deg: float) -> int:
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    found = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(
        lon_deg, lat_deg, lon_deg, lat_deg))
    # on a zone's edge both neighbours contain the point: the eastern one, as a zone's
    # range is [west, east)
    zones = sorted({int(c.code) % 100 for c in found if c.code.startswith(("326", "327"))})
    if not zones:
        raise InputError(f"no WGS 84 UTM zone contains {lat_deg:g}, {lon_deg:g} (UTM covers "
                         "80 S to 84 N; pass --crs)")
    if len(zones) == 2 and zones == [1, 60]:
        return 1
    return zones[-1]


def utm_crs_for(lat_deg: float, lon_deg: float) -> str:
    """The WGS84 UTM zone CRS (``EPSG:326zz`` north, ``EPSG:327zz`` south) of a point (deg):
    the zone from pyproj's UTM lookup (EPSG's areas of use), with the Norway and Svalbard
    exceptions applied.

    Raises:
        InputError: a non-finite position, or one outside UTM's 80 S - 84 N.
    """
    if not (np.isfinite(lat_deg) and np.isfinite(lon_deg)):
        raise InputError("cannot choose a UTM zone from a non-finite position")
    lat, lon = float(lat_deg), (float(lon_deg) + 180.0) % 360.0 - 180.0
    zone = _utm_exception_zone(lat, lon) or _utm_band_zone(lat, lon) or \
        _utm_zone_from_pyproj(lat, lon)
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def geodetic_to_enu(lat_deg, lon_deg, alt_m, crs: str) -> np.ndarray:
    """WGS84 latitude/longitude (deg) and ellipsoidal height (m) to (..., 3) E, N, U (m)."""
    t = _transformer(crs, False)
    e, n = t.transform(np.asarray(lon_deg, dtype=float), np.asarray(lat_deg, dtype=float))
    return np.stack([np.asarray(e, dtype=float), np.asarray(n, dtype=float),
                     np.asarray(alt_m, dtype=float)], -1)


def enu_to_geodetic(pos_enu_m: np.ndarray, crs: str) -> np.ndarray:
    """(..., 3) E, N, U (m) in ``crs`` back to (..., 3) latitude, longitude (deg), height (m)."""
    p = np.asarray(pos_enu_m, dtype=float)
    t = _transformer(crs, True)
    lon, lat = t.transform(p[..., 0], p[..., 1])
    return np.stack([np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), p[..., 2]], -1)


def level_from_tractor(roll_rad, pitch_rad) -> np.ndarray:
    """``Ry(pitch) Rx(roll)``: tractor axes to the level heading frame (x horizontal along
    the heading, z up); the global frame is one more ``Rz(heading)`` away. (..., 3, 3).

    Written out entry by entry: each entry of the product has one term that is not a
    multiple of an exact 0, so it is that term, bit for bit the matrix product (``+ 0.0``
    gives a zero the sign the product's sum gives it); a whole run's samples at once.
    """
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    out = np.empty(np.broadcast_shapes(np.shape(cr), np.shape(cp)) + (3, 3))
    out[..., 0, 0] = cp + 0.0
    out[..., 0, 1] = sp * sr + 0.0
    out[..., 0, 2] = sp * cr + 0.0
    out[..., 1, 0] = 0.0
    out[..., 1, 1] = cr + 0.0
    out[..., 1, 2] = -sr + 0.0
    out[..., 2, 0] = -sp + 0.0
    out[..., 2, 1] = cp * sr + 0.0
    out[..., 2, 2] = cp * cr + 0.0
    return out


def euler_rate_matrix(roll_rad, pitch_rad) -> np.ndarray:
    """Eq. (9): the matrix E that maps body rates (tractor axes, rad/s) to the ZYX Euler
    angle rates [droll, dpitch, dyaw]/dt, eq. (8). Singular at pitch = +-90 deg. (..., 3, 3)."""
    sf, cf = np.sin(roll_rad), np.cos(roll_rad)
    tt, ct = np.tan(pitch_rad), np.cos(pitch_rad)
    o, z = np.ones_like(sf), np.zeros_like(sf)
    return np.stack([np.stack([o, sf * tt, cf * tt], -1),
                     np.stack([z, cf, -sf], -1),
                     np.stack([z, sf / ct, cf / ct], -1)], -2)


def mounting_matrix(mounting_rpy_rad) -> np.ndarray:
    """Rotation from IMU case axes to tractor axes for a mounting (roll, pitch, yaw) of the
    case relative to the tractor (rad): ``v_tractor = M @ v_case`` with ``M = R(rpy)``
    (VehicleConfig.imu_mounting_rpy_rad). (3, 3)."""
    r, p, y = (float(v) for v in mounting_rpy_rad)
    return rot_rpy(r, p, y)


def resolve_crs(crs: str | None, lat_deg: float, lon_deg: float) -> str:
    """The global frame's CRS: ``crs`` when given (any EPSG code / pyproj string, checked to
    be projected), else the UTM zone of the point (deg). Raises InputError when unusable."""
    if crs is None or str(crs).strip() == "":
        return utm_crs_for(lat_deg, lon_deg)
    _transformer(str(crs), False)  # validates: unknown or geographic CRSs raise InputError
    return str(crs)
