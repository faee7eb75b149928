"""The measurement update: chi-square gate, Joseph form, covariance kept symmetric PD."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from agrinav.frames import wrap_angle
from agrinav_ekf.model import PSI


@lru_cache(maxsize=64)
def chi2_gate(probability: float | None, dof: int) -> float:
    """The chi-square quantile for a gate probability and ``dof`` rows (inf: no gate)."""
    if probability is None:
        return float("inf")
    from scipy.special import chdtri  # inverse survival function; lighter than scipy.stats

    return float(chdtri(dof, 1.0 - probability))


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one update: the new state and covariance, the normalized innovation
    squared (NIS, dimensionless) and whether the gate let it through."""

    x: np.ndarray
    p: np.ndarray
    nis: float
    accepted: bool


def inverse_small(s: np.ndarray) -> np.ndarray:
    # 1- to 3-row innovations are the common case; numpy's inv costs more than the math
    n = s.shape[0]
    if n == 1:
        return np.array([[1.0 / s.item(0)]])
    if n == 2:
        (a, b), (c, d) = s.tolist()
        det = a * d - b * c
        return np.array([[d, -b], [-c, a]]) / det
    if n == 3:
        (a, b, c), (d, e, f), (g, h, i) = s.tolist()
        ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
        det = a * ca + b * cb + c * cc
        return np.array([[ca, c * h - b * i, b * f - c * e],
                         [cb, a * i - c * g, c * d - a * f],
                         [cc, b * g - a * h, a * e - b * d]]) / det
    return np.linalg.inv(s)


def innovation(z: np.ndarray, z_pred: np.ndarray, angle_rows: tuple[int, ...]) -> np.ndarray:
    """``z - z_pred`` with angle rows wrapped to [-pi, pi)."""
    r = z - z_pred
    for i in angle_rows:
        r[i] = wrap_angle(r[i])
    return r


def joseph_update(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h: np.ndarray,
                  r: np.ndarray, gate: float, pht: np.ndarray | None = None,
                  s: np.ndarray | None = None) -> UpdateResult:
    """EKF update with residual ``resid`` (m), Jacobian ``h`` (m x n) and noise ``r`` (m x m).

    Rejected (state unchanged) when the NIS exceeds ``gate``. The covariance update is the
    Joseph form ``(I - K H) P (I - K H)^T + K R K^T``; the heading is wrapped. ``pht``
    (``P H^T``) and ``s`` (``H P H^T + R``) may be passed when the caller has them.

    The plain dense form: the filter runs :func:`joseph_update_rows` (the same update with
    the zero columns of H left out and the Joseph product expanded, see
    :func:`joseph_gain_block`), which the tests check against this.
    """
    if pht is None:
        pht = p @ h.T
    if s is None:
        s = h @ pht + r
    s_inv = inverse_small(s)
    nis = float(resid @ s_inv @ resid)
    if not nis <= gate:  # also catches NaN
        return UpdateResult(x, p, nis, False)
    k = pht @ s_inv
    x_new = x + k @ resid
    x_new[PSI] = wrap_angle(x_new[PSI])
    a = _eye(x.shape[0]) - k @ h
    # symmetric by construction up to rounding; EkfCore symmetrizes it periodically
    return UpdateResult(x_new, a @ p @ a.T + k @ r @ k.T, nis, True)


def joseph_gain_block(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h_block: np.ndarray,
                      c0: int, hp: np.ndarray, s_inv: np.ndarray, r: np.ndarray | float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The accepted update of :func:`joseph_update` for an ``H`` that is zero outside the
    columns ``c0 : c0 + w``, with ``H P`` and ``S^-1`` already known (no gate).

    Args:
        x: (n,) state; p: (n, n) covariance (symmetric).
        resid: (m,) residual, measurement units.
        h_block: (m, w) the non-zero columns of H.
        c0: index of the first of them.
        hp: (m, n) ``H P`` (``= (P H^T)^T``).
        s_inv: (m, m) ``X``, the inverse of ``S = H P H^T + R`` (any matrix: the gain is
            ``K = (H P)^T X^T``).
        r: (m, m) measurement noise R, or a float ``var`` for ``R = var I``.

    The covariance is the Joseph form ``(I - K H) P (I - K H)^T + K R K^T``, expanded:
    with ``K^T = X H P`` it is ``P - K H P - (K H P)^T + K S K^T``, i.e.
    ``P - (H P)^T W (H P)`` with the (m, m) weight ``W = X + X^T - X^T S X``
    (:func:`joseph_weight`). The identity holds for any X, so an error in the gain still
    enters P only to second order (``W = S^-1 - E^T S E`` for ``X = S^-1 + E``), as in
    the textbook product; it needs two (m, n) products instead of the (n, n) ones of
    ``I - K H``. The filter's hot paths run the same with W in scalar math
    (:func:`joseph_apply`).
    """
    w = h_block.shape[1]
    rm = r * _eye(hp.shape[0]) if isinstance(r, (float, int)) else r
    s = hp[:, c0:c0 + w].dot(h_block.T) + rm
    weight = s_inv + s_inv.T - s_inv.T.dot(s).dot(s_inv)
    return joseph_apply(x, p, hp, s_inv.T.dot(resid).tolist() + weight.ravel().tolist())


def joseph_apply(x: np.ndarray, p: np.ndarray, hp: np.ndarray, a_w: list[float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """State and Joseph-form covariance after an update (:func:`joseph_gain_block`):
    ``x + (H P)^T a`` with ``a = X^T resid`` (``K resid``; heading wrapped) and
    ``P - (H P)^T W (H P)`` with the Joseph weight W; ``hp`` (m, n) ``H P``, ``a_w`` the
    m floats of ``a`` then the m x m of W row by row. One (m+1, m) x (m, n) product gives
    both (numpy calls cost more than the flops)."""
    m = hp.shape[0]
    g = np.array(a_w).reshape(m + 1, m).dot(hp)
    return _wrapped(x + g[0]), p - hp.T.dot(g[1:])  # symmetric up to rounding


def _wrapped(x: np.ndarray) -> np.ndarray:
    """``x`` with its heading wrapped to [-pi, pi) (in place; written only when outside):
    frames.wrap_angle on one float, without its array conversion, for the per-update path."""
    v = x.item(PSI)
    if not -math.pi <= v < math.pi:
        x[PSI] = (v + math.pi) % (2.0 * math.pi) - math.pi
    return x


def joseph_update_block(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h_block: np.ndarray,
                        c0: int, r: np.ndarray, gate: float) -> UpdateResult:
    """:func:`joseph_update` (same gate, same Joseph covariance, heading wrapped) for an
    ``H`` that is zero outside the columns ``c0 : c0 + w``; ``h_block`` (m, w) holds those
    columns, ``r`` (m, m) the noise (diagonal R: :func:`joseph_update_rows`)."""
    m = h_block.shape[0]
    r = np.asarray(r, dtype=float)
    if m <= 3 and not np.any(r - np.diag(np.diag(r))):
        res = joseph_update_rows(x, p, np.asarray(resid, dtype=float).tolist(), h_block, c0,
                                 np.diag(r).tolist(), gate)
        if res[0] is None:
            return UpdateResult(x, p, res[2], False)
        return UpdateResult(res[0], res[1], res[2], True)
    w = h_block.shape[1]
    hp = h_block.dot(p[c0:c0 + w])  # H P: only the rows of P under H's columns
    s = hp[:, c0:c0 + w].dot(h_block.T) + r
    s_inv = inverse_small(s)
    nis = float(resid.dot(s_inv.dot(resid)))
    if not nis <= gate:  # also catches NaN
        return UpdateResult(x, p, nis, False)
    x_new, p_new = joseph_gain_block(x, p, resid, h_block, c0, hp, s_inv, r)
    return UpdateResult(x_new, p_new, nis, True)


def joseph_update_rows(x: np.ndarray, p: np.ndarray, resid: list[float], h_block: np.ndarray,
                       c0: int, r_diag: list[float], gate: float
                       ) -> tuple[np.ndarray | None, np.ndarray | None, float]:
    """The gated Joseph update of 1 to 3 rows with a diagonal noise, the inverse, NIS and
    Joseph weight in scalar math (:func:`sym_weights`).

    Args:
        x: (n,) state; p: (n, n) covariance.
        resid: m residuals (Python floats), measurement units.
        h_block: (m, w) the non-zero columns ``c0 : c0 + w`` of H.
        r_diag: m noise variances, measurement units squared.
        gate: chi-square threshold on the NIS.

    Returns:
        (x, P, NIS) after the update, or (None, None, NIS) when gated out or S is not
        positive definite (NIS NaN then).
    """
    w = h_block.shape[1]
    hp = h_block.dot(p[c0:c0 + w]) if (c0 or w != p.shape[0]) else h_block.dot(p)
    s = hp[:, c0:c0 + w].dot(h_block.T).tolist()
    nis, a_w = sym_weights(s, r_diag, resid)
    if not nis <= gate:  # also catches NaN
        return None, None, nis
    x_new, p_new = joseph_apply(x, p, hp, a_w)
    return x_new, p_new, nis


def sym_weights(m: list[list[float]], r_diag: list[float], resid: list[float]
                ) -> tuple[float, list[float]]:
    """For ``S = m + diag(r_diag)`` (1 to 3 rows, symmetrized from its upper triangle):
    the NIS ``resid^T S^-1 resid`` and, as one list for :func:`joseph_apply`,
    ``a = S^-1 resid`` then the Joseph weight ``W = 2 X - X S X`` of the computed inverse
    X row by row (:func:`joseph_gain_block`), in scalar math on Python floats; NaN NIS
    (and an empty list) when S is not positive definite."""
    k = len(r_diag)
    if k == 3:
        s0, s1, s2 = m
        r0, r1, r2 = resid
        a_w = joseph3_weights(s0[0] + r_diag[0], s0[1], s0[2], s1[1] + r_diag[1], s1[2],
                              s2[2] + r_diag[2], r0, r1, r2)
        if a_w is None:
            return math.nan, []
        return r0 * a_w[0] + r1 * a_w[1] + r2 * a_w[2], a_w
    if k == 2:
        s00, s01, s11 = m[0][0] + r_diag[0], m[0][1], m[1][1] + r_diag[1]
        det = s00 * s11 - s01 * s01
        if not (det > 0.0 and s00 > 0.0):
            return math.nan, []
        x00, x01, x11 = s11 / det, -s01 / det, s00 / det
        r0, r1 = resid
        a0, a1 = x00 * r0 + x01 * r1, x01 * r0 + x11 * r1
        t00, t01 = s00 * x00 + s01 * x01, s00 * x01 + s01 * x11  # S X
        t10, t11 = s01 * x00 + s11 * x01, s01 * x01 + s11 * x11
        w01 = 2.0 * x01 - (x00 * t01 + x01 * t11)
        return (r0 * a0 + r1 * a1,
                [a0, a1, 2.0 * x00 - (x00 * t00 + x01 * t10), w01,
                 w01, 2.0 * x11 - (x01 * t01 + x11 * t11)])
    if k == 1:
        s00 = m[0][0] + r_diag[0]
        if not s00 > 0.0:
            return math.nan, []
        x00 = 1.0 / s00
        a0 = x00 * resid[0]
        return resid[0] * a0, [a0, 2.0 * x00 - x00 * s00 * x00]
    raise ValueError(f"sym_weights takes 1 to 3 rows, not {k}")


def joseph3_weights(s00: float, s01: float, s02: float, s11: float, s12: float, s22: float,
                    r0: float, r1: float, r2: float) -> list[float] | None:
    """For the symmetric 3x3 ``S = [[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]]``
    and a residual ``r``: ``a = X r`` then the Joseph weight ``W = 2 X - X S X`` row by
    row (12 floats, :func:`joseph_apply`), X the inverse by cofactors; None when S is not
    positive definite (or NaN). Scalar math on Python floats, one call."""
    c0 = s11 * s22 - s12 * s12
    c1 = s02 * s12 - s01 * s22
    c2 = s01 * s12 - s02 * s11
    c8 = s00 * s11 - s01 * s01
    det = s00 * c0 + s01 * c1 + s02 * c2
    if not (det > 0.0 and s00 > 0.0 and c8 > 0.0):
        return None
    x00, x01, x02 = c0 / det, c1 / det, c2 / det
    x11, x12, x22 = (s00 * s22 - s02 * s02) / det, (s01 * s02 - s00 * s12) / det, c8 / det
    # T = S X
    t00 = s00 * x00 + s01 * x01 + s02 * x02
    t01 = s00 * x01 + s01 * x11 + s02 * x12
    t02 = s00 * x02 + s01 * x12 + s02 * x22
    t10 = s01 * x00 + s11 * x01 + s12 * x02
    t11 = s01 * x01 + s11 * x11 + s12 * x12
    t12 = s01 * x02 + s11 * x12 + s12 * x22
    t20 = s02 * x00 + s12 * x01 + s22 * x02
    t21 = s02 * x01 + s12 * x11 + s22 * x12
    t22 = s02 * x02 + s12 * x12 + s22 * x22
    w01 = 2.0 * x01 - (x00 * t01 + x01 * t11 + x02 * t21)
    w02 = 2.0 * x02 - (x00 * t02 + x01 * t12 + x02 * t22)
    w12 = 2.0 * x12 - (x01 * t02 + x11 * t12 + x12 * t22)
    return [x00 * r0 + x01 * r1 + x02 * r2, x01 * r0 + x11 * r1 + x12 * r2,
            x02 * r0 + x12 * r1 + x22 * r2,
            2.0 * x00 - (x00 * t00 + x01 * t10 + x02 * t20), w01, w02,
            w01, 2.0 * x11 - (x01 * t01 + x11 * t11 + x12 * t21), w12,
            w02, w12, 2.0 * x22 - (x02 * t02 + x12 * t12 + x22 * t22)]


@lru_cache(maxsize=8)
def _eye(n: int) -> np.ndarray:
    e = np.eye(n)
    e.flags.writeable = False
    return e


def nis_of(p: np.ndarray, resid: np.ndarray, h: np.ndarray, r: np.ndarray) -> float:
    """Normalized innovation squared of a residual against the current covariance."""
    return float(resid @ inverse_small(h @ p @ h.T + r) @ resid)


def ensure_pd(p: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """``p`` symmetrized, with eigenvalues below ``floor`` raised to it when it is not
    positive definite (round-off after many updates)."""
    p = 0.5 * (p + p.T)
    try:
        np.linalg.cholesky(p)
        return p
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(p)
        return (v * np.maximum(w, floor)) @ v.T
