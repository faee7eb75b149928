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
    from scipy.stats import chi2

    return float(chi2.ppf(probability, dof))


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one update: the new state and covariance, the normalized innovation
    squared (NIS, dimensionless) and whether the gate let it through."""

    x: np.ndarray
    p: np.ndarray
    nis: float
    accepted: bool


def _inverse(s: np.ndarray) -> np.ndarray:
    # 1- and 2-row innovations are the common case; numpy's inv costs more than the math
    n = s.shape[0]
    if n == 1:
        return np.array([[1.0 / s[0, 0]]])
    if n == 2:
        a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
        det = a * d - b * c
        return np.array([[d, -b], [-c, a]]) / det
    return np.linalg.inv(s)


def innovation(z: np.ndarray, z_pred: np.ndarray, angle_rows: tuple[int, ...]) -> np.ndarray:
    """``z - z_pred`` with angle rows wrapped to [-pi, pi)."""
    r = z - z_pred
    for i in angle_rows:
        r[i] = wrap_angle(r[i])
    return r


def joseph_update(x: np.ndarray, p: np.ndarray, resid: np.ndarray, h: np.ndarray,
                  r: np.ndarray, gate: float) -> UpdateResult:
    """EKF update with residual ``resid`` (m), Jacobian ``h`` (m x n) and noise ``r`` (m x m).

    Rejected (state unchanged) when the NIS exceeds ``gate``. The covariance update is the
    Joseph form ``(I - K H) P (I - K H)^T + K R K^T``, symmetrized; the heading is wrapped.
    """
    pht = p @ h.T
    s = h @ pht + r
    s_inv = _inverse(s)
    nis = float(resid @ s_inv @ resid)
    if not np.isfinite(nis) or nis > gate:
        return UpdateResult(x, p, nis, False)
    k = pht @ s_inv
    x_new = x + k @ resid
    x_new[PSI] = (x_new[PSI] + np.pi) % (2.0 * np.pi) - np.pi
    a = -k @ h
    a[np.diag_indices_from(a)] += 1.0
    p_new = a @ p @ a.T + k @ r @ k.T
    p_new = 0.5 * (p_new + p_new.T)
    return UpdateResult(x_new, p_new, nis, True)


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
