"""Compiled kernels (numba) of the EKF's two hottest steps: the covariance predict
``F P F^T + Q`` and the wheel/radar speed update. Each computes the same numbers as the
readable form in :mod:`agrinav_ekf.reference` (``transition``/``process_noise`` with a dense
``F P F^T + Q``; eq. (6)-(7)'s ``h_forward_speed`` with the dense Joseph update), which the
tests hold them to node by node (tests/agrinav_ekf/test_fastpath.py).

Why compiled: per node the filter does a few hundred flops on 13 x 13 arrays, where each
numpy call costs more than its arithmetic; the predict and the speed update were 60 % of
the batch EKF's time (py-spy, one simulated hour of parallel-ii), and a plain Python loop
cannot go below the numpy call overhead. The policy around them (gates' thresholds, slip
and scale learning, counts, integrity) stays in Python in :class:`~agrinav_ekf.core.EkfCore`.

``cache=True``: compiled once per machine into ``__pycache__`` (a few seconds), then
loaded in milliseconds by every process (the fleet's workers too).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agrinav_ekf.model import NAV, PSI

_V0 = 3  # the first velocity column (SPEED_COLS = v_E, v_N, v_U, psi)


@njit(cache=True)
def sandwich(f: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``F P F^T + Q`` (n, n), a new array; F's zero entries (most of it) are skipped."""
    n = p.shape[0]
    fp = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            fik = f[i, k]
            if fik != 0.0:
                for j in range(n):
                    fp[i, j] += fik * p[k, j]
    out = q.copy()
    for j in range(n):
        for k in range(n):
            fjk = f[j, k]
            if fjk != 0.0:
                for i in range(n):
                    out[i, j] += fp[i, k] * fjk
    return out


@njit(cache=True)
def predict_segment(x: np.ndarray, p: np.ndarray, f0: np.ndarray, q0: np.ndarray,
                    t_s: float, dpsi_rad: float, dv0: float, dv1: float, dv2: float,
                    dp0: float, dp1: float, dp2: float, p_psi_add: float):
    """Eq. (16) over one segment of ``t_s`` s (the paper's layout, no bias states): the
    mean (``SegmentModel.step``: the level-frame increments ``dv``, ``dp`` (m/s, m) turned
    by the start heading, the heading by ``dpsi_rad``, wrapped; the colored states by their
    block of ``f0``) and ``F (P + p_psi_add e_psi e_psi^T) F^T + Q0`` with ``F`` the
    segment's template ``f0`` and its heading column (the template's own entries there
    are not read: ``SegmentModel.step`` rewrites them in place). Returns new (x, P)."""
    n = x.shape[0]
    psi = x[PSI]
    c, s = math.cos(psi), math.sin(psi)
    out = np.empty(n)
    out[0] = x[0] + x[3] * t_s + c * dp0 - s * dp1
    out[1] = x[1] + x[4] * t_s + s * dp0 + c * dp1
    out[2] = x[2] + x[5] * t_s + dp2
    out[3] = x[3] + c * dv0 - s * dv1
    out[4] = x[4] + s * dv0 + c * dv1
    out[5] = x[5] + dv2
    # wrapped as SegmentModel.step(wrap=True) does (frames.wrap_angle on one float)
    out[PSI] = (psi + dpsi_rad + math.pi) % (2.0 * math.pi) - math.pi
    for i in range(NAV, n):
        acc = 0.0
        for j in range(NAV, n):
            acc += f0[i, j] * x[j]
        out[i] = acc
    f = f0.copy()
    f[0, PSI], f[1, PSI] = -s * dp0 - c * dp1, c * dp0 - s * dp1
    f[3, PSI], f[4, PSI] = -s * dv0 - c * dv1, c * dv0 - s * dv1
    pp = p.copy()
    pp[PSI, PSI] += p_psi_add
    return out, sandwich(f, pp, q0)


@njit(cache=True)
def _nis3(s00, s01, s02, s11, s12, s22, r0, r1, r2):
    """``r^T S^-1 r`` of a symmetric 3x3 S (upper triangle) by cofactors; NaN when S is not
    positive definite (a gate then rejects)."""
    c0 = s11 * s22 - s12 * s12
    c1 = s02 * s12 - s01 * s22
    c2 = s01 * s12 - s02 * s11
    c8 = s00 * s11 - s01 * s01
    det = s00 * c0 + s01 * c1 + s02 * c2
    if not (det > 0.0 and s00 > 0.0 and c8 > 0.0):
        return math.nan
    return (c0 * r0 * r0 + (s00 * s22 - s02 * s02) * r1 * r1 + c8 * r2 * r2
            + 2.0 * (c1 * r0 * r1 + c2 * r0 * r2 + (s01 * s02 - s00 * s12) * r1 * r2)) / det


@njit(cache=True)
def speed_update(x: np.ndarray, p: np.ndarray, roll_rad: float, pitch_rad: float,
                 wheel_mps: float, var_wheel: float, has_wheel: bool, radar_mps: float,
                 var_radar: float, has_radar: bool, gate: float):
    """Eq. (6)-(7): wheel and radar forward speeds (m/s; the wheel slip-corrected, the radar
    scaled) of one instant against ``R^T v`` of state ``x`` (n,) with covariance ``p``;
    each gated on its own (3 rows: forward, lateral 0, vertical 0; ``gate`` chi-square),
    those that pass fused by inverse-variance weight into one 3-row Joseph update (the
    joint update of two identical H blocks with a diagonal R). Returns (x, P, wheel
    used, radar used): new arrays when anything was used, else the inputs."""
    psi = x[PSI]
    ve, vn, vu = x[_V0], x[_V0 + 1], x[_V0 + 2]
    c, s = math.cos(psi), math.sin(psi)
    l0, l1 = c * ve + s * vn, -s * ve + c * vn  # Rz^T v
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    a1, b1, d1 = sp * sr, cr, cp * sr
    a2, b2, d2 = sp * cr, -sr, cp * cr
    z0 = cp * l0 - sp * vu
    z1 = a1 * l0 + b1 * l1 + d1 * vu
    z2 = a2 * l0 + b2 * l1 + d2 * vu
    h = np.empty((3, 4))  # d(R^T v)/d(v_E, v_N, v_U, psi); zero in every other column
    h[0, 0], h[0, 1], h[0, 2], h[0, 3] = cp * c, cp * s, -sp, cp * l1
    h[1, 0], h[1, 1], h[1, 2], h[1, 3] = a1 * c - b1 * s, a1 * s + b1 * c, d1, a1 * l1 - b1 * l0
    h[2, 0], h[2, 1], h[2, 2], h[2, 3] = a2 * c - b2 * s, a2 * s + b2 * c, d2, a2 * l1 - b2 * l0
    n = p.shape[0]
    hp = np.zeros((3, n))  # H P
    for r in range(3):
        for k in range(4):
            hk = h[r, k]
            for j in range(n):
                hp[r, j] += hk * p[_V0 + k, j]
    m = np.zeros((3, 3))  # H P H^T
    for r in range(3):
        for q in range(r, 3):
            acc = 0.0
            for k in range(4):
                acc += hp[r, _V0 + k] * h[q, k]
            m[r, q] = acc
    ok_w = ok_r = False
    rw0 = rr0 = 0.0
    if has_wheel:
        rw0 = wheel_mps - z0
        nis = _nis3(m[0, 0] + var_wheel, m[0, 1], m[0, 2], m[1, 1] + var_wheel, m[1, 2],
                    m[2, 2] + var_wheel, rw0, -z1, -z2)
        ok_w = nis <= gate  # NaN: False
    if has_radar:
        rr0 = radar_mps - z0
        nis = _nis3(m[0, 0] + var_radar, m[0, 1], m[0, 2], m[1, 1] + var_radar, m[1, 2],
                    m[2, 2] + var_radar, rr0, -z1, -z2)
        ok_r = nis <= gate
    if not (ok_w or ok_r):
        return x, p, False, False
    if ok_w and ok_r:
        iw, ir = 1.0 / var_wheel, 1.0 / var_radar
        var = 1.0 / (iw + ir)
        r0 = (iw * rw0 + ir * rr0) * var
    elif ok_w:
        r0, var = rw0, var_wheel
    else:
        r0, var = rr0, var_radar
    r1, r2 = -z1, -z2
    s00, s01, s02 = m[0, 0] + var, m[0, 1], m[0, 2]
    s11, s12, s22 = m[1, 1] + var, m[1, 2], m[2, 2] + var
    c0 = s11 * s22 - s12 * s12
    c1 = s02 * s12 - s01 * s22
    c2 = s01 * s12 - s02 * s11
    c8 = s00 * s11 - s01 * s01
    det = s00 * c0 + s01 * c1 + s02 * c2
    if not (det > 0.0 and s00 > 0.0 and c8 > 0.0):  # the fused S is not PD: nothing used
        return x, p, False, False
    xi = np.empty((3, 3))  # S^-1 by cofactors
    xi[0, 0], xi[0, 1], xi[0, 2] = c0 / det, c1 / det, c2 / det
    xi[1, 1], xi[1, 2], xi[2, 2] = (s00 * s22 - s02 * s02) / det, \
        (s01 * s02 - s00 * s12) / det, c8 / det
    xi[1, 0], xi[2, 0], xi[2, 1] = xi[0, 1], xi[0, 2], xi[1, 2]
    sm = np.empty((3, 3))
    sm[0, 0], sm[0, 1], sm[0, 2] = s00, s01, s02
    sm[1, 0], sm[1, 1], sm[1, 2] = s01, s11, s12
    sm[2, 0], sm[2, 1], sm[2, 2] = s02, s12, s22
    # Joseph weight W = 2 X - X S X of the computed inverse X (joseph_gain_block)
    t = sm @ xi
    w = 2.0 * xi - xi @ t
    a0 = xi[0, 0] * r0 + xi[0, 1] * r1 + xi[0, 2] * r2
    a1_ = xi[1, 0] * r0 + xi[1, 1] * r1 + xi[1, 2] * r2
    a2_ = xi[2, 0] * r0 + xi[2, 1] * r1 + xi[2, 2] * r2
    x_new = x.copy()
    for j in range(n):
        x_new[j] += a0 * hp[0, j] + a1_ * hp[1, j] + a2_ * hp[2, j]
    v = x_new[PSI]
    if not -math.pi <= v < math.pi:  # frames.wrap_angle on one float
        x_new[PSI] = (v + math.pi) % (2.0 * math.pi) - math.pi
    g = w @ hp  # (3, n)
    p_new = p.copy()
    for i in range(n):
        h0, h1, h2 = hp[0, i], hp[1, i], hp[2, i]
        for j in range(n):
            p_new[i, j] -= h0 * g[0, j] + h1 * g[1, j] + h2 * g[2, j]
    return x_new, p_new, ok_w, ok_r


@njit(cache=True)
def rows_update(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h_block: np.ndarray,
                c0: int, r_diag: np.ndarray, gate: float):
    """:func:`agrinav_ekf.update.joseph_update_rows` compiled: the gated Joseph update of
    1 to 3 rows with a diagonal noise ``r_diag`` (m,), ``h_block`` (m, w) the non-zero
    columns ``c0 : c0 + w`` of H, ``resid`` (m,). S is symmetrized from its upper triangle
    and inverted by cofactors; not positive definite: NIS NaN, nothing used. Returns
    (x, P, NIS, used): new arrays when used, else the inputs."""
    m, w = h_block.shape
    n = p.shape[0]
    hp = np.zeros((m, n))  # H P from the rows of P under H's columns
    for r in range(m):
        for k in range(w):
            hk = h_block[r, k]
            if hk != 0.0:
                for j in range(n):
                    hp[r, j] += hk * p[c0 + k, j]
    s = np.zeros((m, m))
    for r in range(m):
        for q in range(r, m):
            acc = 0.0
            for k in range(w):
                acc += hp[r, c0 + k] * h_block[q, k]
            s[r, q] = acc
        s[r, r] += r_diag[r]
    for r in range(m):
        for q in range(r):
            s[r, q] = s[q, r]
    xi = np.empty((m, m))
    if m == 1:
        if not s[0, 0] > 0.0:
            return x, p, math.nan, False
        xi[0, 0] = 1.0 / s[0, 0]
    elif m == 2:
        det = s[0, 0] * s[1, 1] - s[0, 1] * s[0, 1]
        if not (det > 0.0 and s[0, 0] > 0.0):
            return x, p, math.nan, False
        xi[0, 0], xi[1, 1] = s[1, 1] / det, s[0, 0] / det
        xi[0, 1] = xi[1, 0] = -s[0, 1] / det
    else:
        s00, s01, s02, s11, s12, s22 = s[0, 0], s[0, 1], s[0, 2], s[1, 1], s[1, 2], s[2, 2]
        c0_ = s11 * s22 - s12 * s12
        c1 = s02 * s12 - s01 * s22
        c2 = s01 * s12 - s02 * s11
        c8 = s00 * s11 - s01 * s01
        det = s00 * c0_ + s01 * c1 + s02 * c2
        if not (det > 0.0 and s00 > 0.0 and c8 > 0.0):
            return x, p, math.nan, False
        xi[0, 0], xi[0, 1], xi[0, 2] = c0_ / det, c1 / det, c2 / det
        xi[1, 1], xi[1, 2], xi[2, 2] = (s00 * s22 - s02 * s02) / det, \
            (s01 * s02 - s00 * s12) / det, c8 / det
        xi[1, 0], xi[2, 0], xi[2, 1] = xi[0, 1], xi[0, 2], xi[1, 2]
    a = xi @ resid
    nis = 0.0
    for r in range(m):
        nis += resid[r] * a[r]
    if not nis <= gate:  # also NaN
        return x, p, nis, False
    wgt = 2.0 * xi - xi @ (s @ xi)  # the Joseph weight of the computed inverse
    x_new = x.copy()
    for r in range(m):
        for j in range(n):
            x_new[j] += a[r] * hp[r, j]
    v = x_new[PSI]
    if not -math.pi <= v < math.pi:  # frames.wrap_angle on one float
        x_new[PSI] = (v + math.pi) % (2.0 * math.pi) - math.pi
    g = wgt @ hp
    p_new = p.copy()
    for i in range(n):
        for r in range(m):
            hri = hp[r, i]
            for j in range(n):
                p_new[i, j] -= hri * g[r, j]
    return x_new, p_new, nis, True
