"""The measurement update: chi-square gate, Joseph form, covariance kept symmetric PD."""

from __future__ import annotations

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
        return np.array([[1.0 / s[0, 0]]])
    if n == 2:
        a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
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


def inv3(s: list[list[float]]) -> list[list[float]]:
    """Inverse of a 3x3 matrix given as nested Python lists (scalar math)."""
    (a, b, c), (d, e, f), (g, h, i) = s
    ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * ca + b * cb + c * cc
    return [[ca / det, (c * h - b * i) / det, (b * f - c * e) / det],
            [cb / det, (a * i - c * g) / det, (c * d - a * f) / det],
            [cc / det, (b * g - a * h) / det, (a * e - b * d) / det]]


def joseph_known_gain(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h: np.ndarray,
                      pht: np.ndarray, s_inv: np.ndarray, var: float) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """:func:`joseph_update` for an isotropic ``R = var I`` with ``P H^T`` and ``S^-1``
    already known (the speed updates' hot path); no gate."""
    k = pht @ s_inv
    x_new = x + k @ resid
    x_new[PSI] = (x_new[PSI] + np.pi) % (2.0 * np.pi) - np.pi
    a = _eye(x.shape[0]) - k @ h
    return x_new, a @ p @ a.T + var * (k @ k.T)


def nis3(s: list[list[float]], r: list[float]) -> float:
    """``r^T S^-1 r`` for a 3x3 ``s`` and 3-vector ``r`` given as Python lists (scalar math:
    cheaper than any numpy call at this size)."""
    (a, b, c), (d, e, f), (g, h, i) = s
    ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * ca + b * cb + c * cc
    inv = ((ca, c * h - b * i, b * f - c * e), (cb, a * i - c * g, c * d - a * f),
           (cc, b * g - a * h, a * e - b * d))
    r0, r1, r2 = r
    return (r0 * (inv[0][0] * r0 + inv[0][1] * r1 + inv[0][2] * r2)
            + r1 * (inv[1][0] * r0 + inv[1][1] * r1 + inv[1][2] * r2)
            + r2 * (inv[2][0] * r0 + inv[2][1] * r1 + inv[2][2] * r2)) / det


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
