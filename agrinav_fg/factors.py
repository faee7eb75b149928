"""Custom factors of the smoother: residuals and analytic Jacobians as pure numpy functions,
wrapped as ``gtsam.CustomFactor``.

State conventions (see ``agrinav_fg/__init__.py``): the pose ``X`` is the tractor frame's
attitude (x forward, y left, z up) placed at the IMU point ``r_imu`` (the IMU's lever arm),
so IMU preintegration needs no lever-arm correction; the velocity ``V`` is the IMU point's
ENU velocity. A GTSAM Pose3 tangent is ``[dtheta (body), dt (body)]``: ``R' = R Exp(dtheta)``
and ``p' = p + R dt`` to first order; every Jacobian below is with respect to that tangent.
A point ``l`` (tractor frame, relative to the IMU) is at ``p + R l`` in ENU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gtsam
import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x w = v x w``."""
    a, b, c = v.tolist()  # Python floats: building the matrix from them is ~5x faster
    return np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])


# --------------------------------------------------------------------- pure functions


def gps_position_residual(rot: np.ndarray, pos_m: np.ndarray, colored: np.ndarray | None,
                          lever_m: np.ndarray, c_e: np.ndarray, c_n: np.ndarray,
                          meas_enu_m: np.ndarray, jac: bool = True):
    """GPS antenna position: ``p + R l + [C_E d_E, C_N d_N, 0] - z`` (eq. 3 and eq. 2).

    Args:
        rot: (3, 3) tractor-to-ENU rotation.  pos_m: (3,) IMU point, ENU, m.
        colored: (2n,) colored-noise states [d_E, d_N] (None: white-noise model).
        lever_m: (3,) antenna relative to the IMU, tractor frame, m.
        c_e, c_n: (n,) output rows C of the East and North error models, m per state unit.
        meas_enu_m: (3,) measured antenna position, m.
    Returns: residual (3,) m, and when ``jac`` the Jacobians (3, 6) pose and (3, 2n) colored.
    """
    # scalar math on Python floats (numpy costs microseconds per 3x3 operation): this runs
    # in a solver callback on every linearization
    rr = rot.tolist()
    lx, ly, lz = lever_m.tolist()
    res = [row[0] * lx + row[1] * ly + row[2] * lz + p - z
           for row, p, z in zip(rr, pos_m.tolist(), meas_enu_m.tolist(), strict=True)]
    n = c_e.shape[0]
    if colored is not None:
        res[0] += float(c_e @ colored[:n])
        res[1] += float(c_n @ colored[n:])
    r = np.array(res)
    if not jac:
        return r, None, None
    # [-R [l]x, R]; row i of -R [l]x is l x R_i (R_i the row)
    h_pose = np.array([[r2 * ly - r1 * lz, r0 * lz - r2 * lx, r1 * lx - r0 * ly, r0, r1, r2]
                       for r0, r1, r2 in rr])
    h_col = np.zeros((3, 2 * n))
    h_col[0, :n] = c_e
    h_col[1, n:] = c_n
    return r, h_pose, h_col


def body_velocity_residual(rot: np.ndarray, vel_enu_mps: np.ndarray, omega_term: np.ndarray,
                           rows: Sequence[int], meas: np.ndarray, jac: bool = True,
                           scale: np.ndarray | None = None,
                           scale_index: Sequence[int] | None = None):
    """Tractor-origin velocity in tractor axes, selected rows (eq. 6-7 inverted; NHC).

    ``u = R^T v + omega_term`` where ``omega_term = omega x (-r_imu)`` moves the IMU-point
    velocity to the tractor origin (omega measured, tractor axes). A row may repeat (wheel
    and radar both measure row 0). With speed-scale states, row i's measurement is
    ``scale[scale_index[i]] * meas[i]`` (a wheel reading times its slip factor, a radar
    reading times its scale factor; ``scale_index[i] < 0``: unscaled, e.g. the NHC rows).

    Args:
        rot: (3, 3) tractor-to-ENU rotation.  vel_enu_mps: (3,) ENU velocity, m/s.
        omega_term: (3,) m/s.  rows: measured tractor axes (0 forward, 1 left, 2 up).
        meas: (len(rows),) measured body velocities, m/s.
        scale: (m,) speed-scale states (dimensionless, 1: exact), or None.
        scale_index: (len(rows),) which scale multiplies each row (-1: none).
    Returns: residual, and Jacobians w.r.t. the pose (k, 6) and the velocity (k, 3), and
    with ``scale`` the scale (k, m).
    """
    rt = rot.T
    u0 = rt @ vel_enu_mps
    zs = meas
    if scale is not None:
        idx = np.asarray(scale_index, dtype=np.intp)
        k = np.where(idx >= 0, scale[np.maximum(idx, 0)], 1.0)
        zs = k * meas
    r = (u0 + omega_term)[rows] - zs
    if not jac:
        return (r, None, None) if scale is None else (r, None, None, None)
    h_pose = np.zeros((len(rows), 6))
    h_pose[:, :3] = skew(u0)[rows]
    if scale is None:
        return r, h_pose, rt[rows]
    h_s = np.zeros((len(rows), scale.shape[0]))
    used = np.flatnonzero(idx >= 0)
    h_s[used, idx[used]] = -meas[used]
    return r, h_pose, rt[rows], h_s


def heading_of(rot: np.ndarray) -> float:
    """Heading (yaw, rad CCW from East) of a tractor-to-ENU rotation."""
    return math.atan2(float(rot[1, 0]), float(rot[0, 0]))


def heading_residual(rot: np.ndarray, meas_rad: float, jac: bool = True):
    """Heading factor: ``wrap(yaw(R) - psi_meas)`` (rad), Jacobian (1, 6) w.r.t. the pose."""
    # scalar math on Python floats: this runs in a solver callback on every linearization
    (r00, r01, r02), (r10, r11, r12) = rot[:2].tolist()
    e = (math.atan2(r10, r00) - float(meas_rad) + math.pi) % (2.0 * math.pi) - math.pi
    r = np.array([e])
    if not jac:
        return r, None
    # d(R e_x) = R (dtheta x e_x) = R [0, dth_z, -dth_y]:
    # d r10 = [0, -r12, r11] dtheta, d r00 = [0, -r02, r01] dtheta
    den = r00 * r00 + r10 * r10
    h = np.zeros((1, 6))
    h[0, 1] = (r10 * r02 - r00 * r12) / den
    h[0, 2] = (r00 * r11 - r10 * r01) / den
    return r, h


def gps_velocity_residual(rot: np.ndarray, vel_a: np.ndarray, vel_b: np.ndarray, w_b: float,
                          omega_x_lever: np.ndarray, meas_en_mps: np.ndarray, jac: bool = True):
    """GPS antenna East/North velocity (eq. 4-5): ``((1-w) v_a + w v_b + R (omega x l))[:2]``.

    Args:
        rot: (3, 3) rotation at the keyframe nearest the measurement.
        vel_a, vel_b: (3,) bracketing keyframe velocities, m/s; ``w_b`` weight of ``vel_b``.
        omega_x_lever: (3,) omega x (antenna - IMU), tractor axes, m/s.
        meas_en_mps: (2,) measured East/North velocity, m/s.
    Returns: residual (2,), Jacobians pose (2, 6), vel_a (2, 3), vel_b (2, 3).
    """
    # scalar math on Python floats, as gps_position_residual
    wa = 1.0 - w_b
    ox, oy, oz = omega_x_lever.tolist()
    (r00, r01, r02), (r10, r11, r12) = rot[:2].tolist()
    (ae, an), (be, bn), (ze, zn) = vel_a[:2].tolist(), vel_b[:2].tolist(), meas_en_mps.tolist()
    r = np.array([wa * ae + w_b * be + r00 * ox + r01 * oy + r02 * oz - ze,
                  wa * an + w_b * bn + r10 * ox + r11 * oy + r12 * oz - zn])
    if not jac:
        return r, None, None, None
    # rows of -R [o]x: o x R_i
    h_pose = np.zeros((2, 6))
    h_pose[:, :3] = [[r02 * oy - r01 * oz, r00 * oz - r02 * ox, r01 * ox - r00 * oy],
                     [r12 * oy - r11 * oz, r10 * oz - r12 * ox, r11 * ox - r10 * oy]]
    h_a = np.zeros((2, 3))
    h_a[0, 0] = h_a[1, 1] = wa
    h_b = np.zeros((2, 3))
    h_b[0, 0] = h_b[1, 1] = w_b
    return r, h_pose, h_a, h_b


def cv_motion_residual(rot_i: np.ndarray, p_i: np.ndarray, v_i: np.ndarray, rot_j: np.ndarray,
                       p_j: np.ndarray, v_j: np.ndarray, dt_s: float, jac: bool = True):
    """Constant-velocity motion model (no IMU): ``[p_j - p_i - v_i dt, v_j - v_i]``.

    Returns: residual (6,), Jacobians pose_i (6, 6), vel_i (6, 3), pose_j (6, 6), vel_j (6, 3).
    """
    r = np.concatenate([p_j - p_i - v_i * dt_s, v_j - v_i])
    if not jac:
        return r, None, None, None, None
    hxi = np.zeros((6, 6))
    hxi[:3, 3:] = -rot_i
    hxj = np.zeros((6, 6))
    hxj[:3, 3:] = rot_j
    hvi = np.vstack([-np.eye(3) * dt_s, -np.eye(3)])
    hvj = np.vstack([np.zeros((3, 3)), np.eye(3)])
    return r, hxi, hvi, hxj, hvj


def cv_covariance(q_m2ps3: float, dt_s: float) -> np.ndarray:
    """Covariance (6, 6) of ``cv_motion_residual`` for white acceleration of PSD ``q``."""
    blk = q_m2ps3 * np.array([[dt_s ** 3 / 3.0, dt_s ** 2 / 2.0], [dt_s ** 2 / 2.0, dt_s]])
    out = np.zeros((6, 6))
    for a in range(3):
        out[np.ix_([a, a + 3], [a, a + 3])] = blk
    return out


# ---------------------------------------------------------------- gtsam CustomFactors


def _robust(base: gtsam.noiseModel.Base, huber_k: float | None) -> gtsam.noiseModel.Base:
    if huber_k is None or huber_k <= 0:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)


def gps_position_factor(x_key: int, c_key: int | None, lever_m: np.ndarray, c_e: np.ndarray,
                        c_n: np.ndarray, meas_enu_m: np.ndarray, sigmas_m: np.ndarray,
                        huber_k: float | None) -> gtsam.CustomFactor:
    """GPS position factor on (pose, colored states) or (pose) when ``c_key`` is None."""
    lever = np.asarray(lever_m, dtype=float).copy()
    z = np.asarray(meas_enu_m, dtype=float).copy()
    noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas_m, dtype=float)),
                    huber_k)

    def err(this, values, H):  # noqa: N803 - gtsam's callback signature
        pose = values.atPose3(x_key)
        col = values.atVector(c_key) if c_key is not None else None
        r, hp, hc = gps_position_residual(pose.rotation().matrix(), pose.translation(), col,
                                          lever, c_e, c_n, z, H is not None)
        if H is not None:
            H[0] = hp
            if c_key is not None:
                H[1] = hc
        return r

    keys = [x_key] if c_key is None else [x_key, c_key]
    return gtsam.CustomFactor(noise, keys, err)


def body_velocity_factor(x_key: int, v_key: int, omega_term: np.ndarray,
                         rows: Sequence[int], meas: np.ndarray, sigmas: np.ndarray,
                         huber_k: float | None, s_key: int | None = None,
                         scale_index: Sequence[int] | None = None) -> gtsam.CustomFactor:
    """Forward speeds and the non-holonomic constraint on (pose, velocity) of one keyframe,
    and the keyframe's speed-scale states ``s_key`` when given (``scale_index`` per row);
    see body_velocity_residual."""
    om = np.asarray(omega_term, dtype=float).copy()
    z = np.atleast_1d(np.asarray(meas, dtype=float)).copy()
    rows_a = np.asarray(rows, dtype=np.intp)
    noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=float)), huber_k)
    if s_key is None:
        def err(this, values, H):  # noqa: N803
            rot = values.atPose3(x_key).rotation().matrix()
            r, hp, hv = body_velocity_residual(rot, values.atVector(v_key), om, rows_a, z,
                                               H is not None)
            if H is not None:
                H[0] = hp
                H[1] = hv
            return r

        return gtsam.CustomFactor(noise, [x_key, v_key], err)
    idx = np.asarray(scale_index, dtype=np.intp).copy()

    def err_s(this, values, H):  # noqa: N803
        rot = values.atPose3(x_key).rotation().matrix()
        r, hp, hv, hs = body_velocity_residual(rot, values.atVector(v_key), om, rows_a, z,
                                               H is not None, values.atVector(s_key), idx)
        if H is not None:
            H[0] = hp
            H[1] = hv
            H[2] = hs
        return r

    return gtsam.CustomFactor(noise, [x_key, v_key, s_key], err_s)


def speed_scale_between_factor(s_i_key: int, s_j_key: int,
                               sigmas: np.ndarray) -> gtsam.LinearContainerFactor:
    """Speed-scale random walk ``s_j - s_i ~ N(0, diag(sigmas^2))`` between keyframes.

    Linear, so held as a whitened JacobianFactor (evaluated in C++, as the colored-noise
    transition)."""
    w = 1.0 / np.asarray(sigmas, dtype=float)
    n = w.shape[0]
    jf = gtsam.JacobianFactor(s_i_key, -np.diag(w), s_j_key, np.diag(w), np.zeros(n),
                              gtsam.noiseModel.Unit.Create(n))
    lin = gtsam.Values()
    lin.insert(s_i_key, np.zeros(n))
    lin.insert(s_j_key, np.zeros(n))
    return gtsam.LinearContainerFactor(jf, lin)


def heading_factor(x_key: int, meas_rad: float, sigma_rad: float,
                   huber_k: float | None) -> gtsam.CustomFactor:
    """Heading factor (GPS course or magnetometer) on a pose."""
    z = float(meas_rad)
    noise = _robust(gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_rad)), huber_k)

    def err(this, values, H):  # noqa: N803
        r, h = heading_residual(values.atPose3(x_key).rotation().matrix(), z, H is not None)
        if H is not None:
            H[0] = h
        return r

    return gtsam.CustomFactor(noise, [x_key], err)


def velocity_covariance_en(course_rad: float, sigma_along_mps: float,
                           sigma_across_mps: float) -> np.ndarray:
    """East/North covariance (2, 2), m^2/s^2, of a velocity measured as speed and course:
    ``sigma_along`` along the course (speed noise), ``sigma_across`` across it (speed times
    the course noise, rad)."""
    c, s = math.cos(course_rad), math.sin(course_rad)
    rot = np.array([[c, -s], [s, c]])
    return rot @ np.diag([sigma_along_mps ** 2, sigma_across_mps ** 2]) @ rot.T


def gps_velocity_sigmas_mps(speed_mps: float, yaw_rate_radps: float, accel_along_mps2: float,
                            course_sigma_rad: float, base_sigma_mps: float,
                            delay_sigma_s: float) -> tuple[float, float]:
    """Sigmas (m/s) of a GPS velocity along and across its course.

    Speed and course are what the receiver measures: along the course the speed noise
    ``base_sigma_mps``, across it also the speed times the course noise (rad; the receiver's
    2 deg is 0.34 m/s at 9.6 m/s). The report's delay is uncertain by ``delay_sigma_s`` (s),
    so what the velocity changes within that time is noise too: across (and along) the
    course the speed times the yaw rate (rad/s), along it the acceleration (m/s^2; sign
    ignored). Without the along term a tractor starting off, with a delay known to a fifth of
    a second, reads 0.08 m/s slow at 0.4 m/s^2 for seconds, and the speed-scale states take
    that as a radar and wheel scale error and keep it for minutes (an along-track lag of 1-2
    m in the first minute of parallel-ii).

    Returns: (sigma along, sigma across), m/s.
    """
    turn = speed_mps * abs(yaw_rate_radps) * delay_sigma_s
    along = math.hypot(base_sigma_mps, turn, accel_along_mps2 * delay_sigma_s)
    across = math.hypot(base_sigma_mps, turn, course_sigma_rad * speed_mps)
    return along, across


def gps_velocity_factor(x_key: int, v_a_key: int, v_b_key: int, w_b: float,
                        omega_x_lever: np.ndarray, meas_en_mps: np.ndarray,
                        sigma_mps: float | np.ndarray,
                        huber_k: float | None) -> gtsam.CustomFactor:
    """GPS East/North velocity factor on (pose, v_a, v_b) at weight ``w_b`` between them.

    ``sigma_mps``: isotropic sigma (m/s) or a (2, 2) East/North covariance (m^2/s^2, see
    :func:`velocity_covariance_en`)."""
    om = np.asarray(omega_x_lever, dtype=float).copy()
    z = np.asarray(meas_en_mps, dtype=float).copy()
    wb = float(w_b)
    if np.ndim(sigma_mps) == 2:
        base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(sigma_mps, dtype=float))
    else:
        base = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma_mps))
    noise = _robust(base, huber_k)
    same = v_a_key == v_b_key

    def err(this, values, H):  # noqa: N803
        rot = values.atPose3(x_key).rotation().matrix()
        va = values.atVector(v_a_key)
        vb = va if same else values.atVector(v_b_key)
        r, hp, ha, hb = gps_velocity_residual(rot, va, vb, wb, om, z, H is not None)
        if H is not None:
            H[0] = hp
            if same:
                H[1] = ha + hb
            else:
                H[1] = ha
                H[2] = hb
        return r

    keys = [x_key, v_a_key] if same else [x_key, v_a_key, v_b_key]
    return gtsam.CustomFactor(noise, keys, err)


def colored_between_factor(c_i_key: int, c_j_key: int, phi: np.ndarray,
                           qd_cov: np.ndarray) -> gtsam.LinearContainerFactor:
    """Colored-noise transition ``c_j - Phi c_i ~ N(0, Qd)`` (eq. 1 discretized exactly).

    The factor is linear, so it is held as a whitened JacobianFactor in a
    LinearContainerFactor linearized at zero: exact, and evaluated in C++ (no Python
    callback on every relinearization). Whitening: ``Qd = L L^T``, rows ``L^-1 (.)``.
    """
    n = phi.shape[0]
    l_inv = np.linalg.inv(np.linalg.cholesky(qd_cov))
    jf = gtsam.JacobianFactor(c_i_key, -l_inv @ phi, c_j_key, l_inv, np.zeros(n),
                              gtsam.noiseModel.Unit.Create(n))
    lin = gtsam.Values()
    lin.insert(c_i_key, np.zeros(n))
    lin.insert(c_j_key, np.zeros(n))
    return gtsam.LinearContainerFactor(jf, lin)


def cv_motion_factor(x_i: int, v_i: int, x_j: int, v_j: int, dt_s: float,
                     q_m2ps3: float) -> gtsam.CustomFactor:
    """Constant-velocity (velocity random walk) factor between two keyframes."""
    dt = float(dt_s)
    noise = gtsam.noiseModel.Gaussian.Covariance(cv_covariance(q_m2ps3, max(dt, 1e-3)))

    def err(this, values, H):  # noqa: N803
        pi, pj = values.atPose3(x_i), values.atPose3(x_j)
        r, hxi, hvi, hxj, hvj = cv_motion_residual(
            pi.rotation().matrix(), pi.translation(), values.atVector(v_i),
            pj.rotation().matrix(), pj.translation(), values.atVector(v_j), dt, H is not None)
        if H is not None:
            H[0], H[1], H[2], H[3] = hxi, hvi, hxj, hvj
        return r

    return gtsam.CustomFactor(noise, [x_i, v_i, x_j, v_j], err)
