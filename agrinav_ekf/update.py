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

    The plain dense form: the filter runs :func:`joseph_update_block` (the same update with
    the zero columns of H left out), which the tests check against this.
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
    x_new[PSI] = (x_new[PSI] + np.pi) % (2.0 * np.pi) - np.pi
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
        s_inv: (m, m) inverse of ``S = H P H^T + R``.
        r: (m, m) measurement noise R, or a float ``var`` for ``R = var I``.

    The covariance is the Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` evaluated as
    ``N - K (H N - R K^T)`` with ``N = P (I - K H)^T = P - (H P)^T K^T``: the same product,
    with the zero columns of H left out (H N needs only the rows ``c0 : c0 + w`` of N) and
    the common factor K taken out. Like the textbook product it holds for any gain (an
    error in K enters P only to second order). A handful of numpy calls on (m, n) arrays
    instead of the (n, n) products of I - K H: at n = 13 the call overhead is the cost.
    """
    # ndarray.dot: the method skips np.dot's dispatch, a good part of the cost at this size
    kt = s_inv.dot(hp)  # K^T (m, n), as P is symmetric
    x_new = x + resid.dot(kt)
    x_new[PSI] = (x_new.item(PSI) + math.pi) % (2.0 * math.pi) - math.pi
    n_ = p - hp.T.dot(kt)
    hn = h_block.dot(n_[c0:c0 + h_block.shape[1]])
    rkt = r * kt if isinstance(r, (float, int)) else r.dot(kt)
    # symmetric up to rounding; EkfCore symmetrizes it periodically
    return x_new, n_ - kt.T.dot(hn - rkt)


def joseph_update_block(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h_block: np.ndarray,
                        c0: int, r: np.ndarray, gate: float) -> UpdateResult:
    """:func:`joseph_update` (same gate, same Joseph covariance, heading wrapped) for an
    ``H`` that is zero outside the columns ``c0 : c0 + w``; ``h_block`` (m, w) holds those
    columns, ``r`` (m, m) the noise."""
    w = h_block.shape[1]
    hp = h_block.dot(p[c0:c0 + w])  # H P: only the rows of P under H's columns
    s = hp[:, c0:c0 + w].dot(h_block.T) + r
    nis, s_inv = _nis_inverse(s, resid)
    if not nis <= gate:  # also catches NaN
        return UpdateResult(x, p, nis, False)
    x_new, p_new = joseph_gain_block(x, p, resid, h_block, c0, hp, s_inv, r)
    return UpdateResult(x_new, p_new, nis, True)


def _nis_inverse(s: np.ndarray, resid: np.ndarray) -> tuple[float, np.ndarray]:
    """NIS ``resid^T S^-1 resid`` and ``S^-1``; for 2 and 3 rows in scalar math (NaN when S
    is not positive definite, so that the update is rejected whatever the gate)."""
    m = s.shape[0]
    if m == 3:
        nis, inv = nis3_plus(s.tolist(), 0.0, resid.tolist())
        return nis, np.array(inv)
    if m == 2:
        (a, b), (c, d) = s.tolist()
        det = a * d - b * c
        if not (det > 0.0 and a > 0.0):
            return math.nan, np.full((2, 2), math.nan)
        i00, i01, i10, i11 = d / det, -b / det, -c / det, a / det
        r0, r1 = resid.tolist()
        return r0 * (i00 * r0 + i01 * r1) + r1 * (i10 * r0 + i11 * r1), np.array(
            [[i00, i01], [i10, i11]])
    s_inv = inverse_small(s)
    return float(resid.dot(s_inv.dot(resid))), s_inv


def nis3_plus(m: list[list[float]], var: float, r: list[float]
              ) -> tuple[float, list[list[float]]]:
    """``r^T S^-1 r`` and ``S^-1`` for ``S = m + var I``, with ``m`` 3x3 and ``r`` 3 given as
    Python lists (scalar math: cheaper than any numpy call at this size); NaN when S is not
    positive definite, so that the update is rejected whatever the gate."""
    (a, b, c), (d, e, f), (g, h, i) = m
    a += var
    e += var
    i += var
    ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * ca + b * cb + c * cc
    if not (det > 0.0 and a > 0.0 and a * e > b * d):  # S not positive definite, or NaN
        return math.nan, [[math.nan] * 3 for _ in range(3)]
    inv = [[ca / det, (c * h - b * i) / det, (b * f - c * e) / det],
           [cb / det, (a * i - c * g) / det, (c * d - a * f) / det],
           [cc / det, (b * g - a * h) / det, (a * e - b * d) / det]]
    r0, r1, r2 = r
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = inv
    nis = (r0 * (i00 * r0 + i01 * r1 + i02 * r2) + r1 * (i10 * r0 + i11 * r1 + i12 * r2)
           + r2 * (i20 * r0 + i21 * r1 + i22 * r2))
    return nis, inv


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
