"""IMU input preprocessing (paper Section V.C): mounting correction, Euler rates eq. (8)-(9)
and the acceleration compensation of eq. (10).

Arrays carry a leading sample axis: vectors (N, 3) in tractor axes (x forward, y left,
z up), angles (N,) in rad, times (N,) in s.
"""

from __future__ import annotations

import numpy as np

from agrinav.config import Calibration, VehicleConfig
from agrinav.frames import mounting_matrix


def mounting_rpy(vehicle: VehicleConfig, calibration: Calibration | None) -> np.ndarray:
    """The IMU case's roll, pitch, yaw relative to the tractor (rad). A mounting calibration
    (paper Section III.B) measures roll and pitch only: its values replace the vehicle
    file's roll and pitch; the yaw stays the vehicle file's."""
    r, p, y = vehicle.imu_mounting_rpy_rad
    if calibration is not None and calibration.mounting is not None:
        r, p = calibration.mounting.roll_rad, calibration.mounting.pitch_rad
    return np.array([r, p, y], dtype=float)


def case_to_tractor(vec_case: np.ndarray, mounting_rpy_rad: np.ndarray) -> np.ndarray:
    """Vectors (N, 3) in IMU case axes to tractor axes (``v_t = R(mounting) v_case``)."""
    return rotate_rows(vec_case, mounting_matrix(mounting_rpy_rad))


def rotate_rows(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``m @ v[i]`` for every row of ``v`` (N, 3), written per column: on long runs this is
    several times faster than ``v @ m.T``, which goes through BLAS threads."""
    v = np.asarray(v, dtype=float)
    m = np.asarray(m, dtype=float)
    return np.stack([v[:, 0] * m[i, 0] + v[:, 1] * m[i, 1] + v[:, 2] * m[i, 2]
                     for i in range(3)], -1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (or one of them (3,)), written out: faster
    than :func:`numpy.cross` on the small arrays of the streaming path."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], -1)


def tractor_roll_pitch_from_unit(euler_case_rad: np.ndarray, mounting_rpy_rad: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """Tractor roll and pitch (rad) from the unit's own case attitude (N, 3) (roll, pitch,
    yaw of the case vs the global frame): ``R_tractor = R_case M^T``. Roll and pitch depend
    only on the bottom row of R, so the unit's (often unusable) yaw drops out."""
    return roll_pitch_from_unit_m(euler_case_rad, mounting_matrix(mounting_rpy_rad))


def roll_pitch_from_unit_m(euler_case_rad: np.ndarray, mount_m: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tractor_roll_pitch_from_unit` with the mounting given as its matrix
    (:func:`agrinav.frames.mounting_matrix`)."""
    e = np.asarray(euler_case_rad, dtype=float)
    sr, cr, sp, cp = np.sin(e[:, 0]), np.cos(e[:, 0]), np.sin(e[:, 1]), np.cos(e[:, 1])
    bottom_case = np.stack([-sp, sr * cp, cr * cp], -1)  # R_case[2, :], yaw-free
    b = rotate_rows(bottom_case, mount_m)  # R_tractor[2, :] = M R_case[2, :] (as rows)
    return np.arctan2(b[:, 1], b[:, 2]), -np.arcsin(np.clip(b[:, 0], -1.0, 1.0))


def backward_difference(t_s: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Causal derivative ``(x[k] - x[k-1]) / (t[k] - t[k-1])`` (0 at the first sample)."""
    out = np.zeros_like(np.asarray(x, dtype=float))
    if x.shape[0] > 1:
        dt = np.diff(t_s)
        dt = dt.reshape((-1,) + (1,) * (x.ndim - 1))
        out[1:] = np.diff(x, axis=0) / dt
    return out


def lever_arm_acceleration(omega_radps: np.ndarray, omega_dot_radps2: np.ndarray,
                           lever_arm_m: np.ndarray) -> np.ndarray:
    """Eq. (10)'s rotational terms at the IMU lever arm r (m): tangential
    ``Omega_dot r = omega_dot x r`` plus centripetal ``Omega Omega r = omega x (omega x r)``,
    (N, 3) m/s^2 in tractor axes."""
    r = np.asarray(lever_arm_m, dtype=float)
    return cross(omega_dot_radps2, r) + cross(omega_radps, cross(omega_radps, r))


def specific_force_at_origin(accel_tractor_mps2: np.ndarray, omega_radps: np.ndarray,
                             omega_dot_radps2: np.ndarray, lever_arm_m: np.ndarray
                             ) -> np.ndarray:
    """Eq. (10)'s bracket: the IMU's specific force moved to the tractor origin (m/s^2,
    tractor axes), ``a_raw - Omega_dot r - Omega Omega r``."""
    return accel_tractor_mps2 - lever_arm_acceleration(omega_radps, omega_dot_radps2,
                                                       lever_arm_m)


def accel_level(f_origin_mps2: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray,
                gravity_mps2: float) -> np.ndarray:
    """Eq. (10) up to the final yaw rotation: ``Ry(pitch) Rx(roll) f - [0, 0, g]``, the
    kinematic acceleration (m/s^2) of the tractor origin in the level heading frame; a back
    end applies ``Rz(heading)`` for the global frame."""
    f = np.asarray(f_origin_mps2, dtype=float)
    sr, cr, sp, cp = np.sin(roll_rad), np.cos(roll_rad), np.sin(pitch_rad), np.cos(pitch_rad)
    y = cr * f[:, 1] - sr * f[:, 2]  # Rx(roll) f, then Ry(pitch) (level_from_tractor)
    z = sr * f[:, 1] + cr * f[:, 2]
    return np.stack([cp * f[:, 0] + sp * z, y, -sp * f[:, 0] + cp * z - gravity_mps2], -1)


def euler_rates(omega_radps: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray
                ) -> np.ndarray:
    """Eq. (8): body rates (N, 3) (rad/s, tractor axes) to [droll, dpitch, dyaw]/dt (rad/s)
    through eq. (9)'s matrix."""
    w = np.asarray(omega_radps, dtype=float)
    sr, cr, tp = np.sin(roll_rad), np.cos(roll_rad), np.tan(pitch_rad)
    turn = sr * w[:, 1] + cr * w[:, 2]  # rows of euler_rate_matrix, written out
    return np.stack([w[:, 0] + turn * tp, cr * w[:, 1] - sr * w[:, 2],
                     turn / np.cos(pitch_rad)], -1)


def yaw_rate(omega_radps: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray
             ) -> np.ndarray:
    """Eq. (8)-(9)'s omega_z: the heading rate dpsi/dt (rad/s), ``(sin(roll) w_y +
    cos(roll) w_z) / cos(pitch)``."""
    w = np.asarray(omega_radps, dtype=float)
    return (np.sin(roll_rad) * w[:, 1] + np.cos(roll_rad) * w[:, 2]) / np.cos(pitch_rad)
