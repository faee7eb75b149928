"""The receiver's colored position error as smoother states (paper Section II.B, V.D).

Per horizontal axis the receiver model's state vector (order n, eq. 1); both axes are stacked
into one key ``c = [d_E, d_N]`` of size 2n. Between keyframes ``c_j = Phi c_i + w`` with the
exact discretization Phi = exp(A dt), w ~ N(0, Qd) (:meth:`AxisNoiseModel.discretize`), and the
GPS measures the antenna position plus ``[C_E d_E, C_N d_N]`` (eq. 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import block_diag

from agrinav.config import ReceiverModel


def floored_covariance(cov: np.ndarray, rel_floor: float) -> np.ndarray:
    """Symmetric ``cov`` with eigenvalues floored at ``rel_floor`` times the largest.

    Qd over a fraction of a second is nearly rank one (one driving noise per axis), so its
    inverse, the factor's information, would be numerically singular without a floor.
    """
    c = 0.5 * (cov + cov.T)
    w, v = np.linalg.eigh(c)
    top = max(float(w.max()), 1e-300)
    w = np.maximum(w, rel_floor * top)
    return (v * w) @ v.T


@dataclass
class ColoredNoiseModel:
    """Stacked East/North colored-noise model with cached discretizations.

    Attributes:
        receiver: the receiver model (per-axis A, B, C).
        rel_floor: relative eigenvalue floor for the covariances.
    """

    receiver: ReceiverModel
    rel_floor: float = 1e-7
    _cache: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return self.receiver.x.order

    @property
    def dim(self) -> int:
        return 2 * self.n

    @property
    def c_e(self) -> np.ndarray:
        return np.asarray(self.receiver.x.C, dtype=float)

    @property
    def c_n(self) -> np.ndarray:
        return np.asarray(self.receiver.y.C, dtype=float)

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Qd floored) for a step of ``dt_s`` s, both axes stacked."""
        key = int(round(dt_s * 1e4))  # 0.1 ms buckets: keyframe steps repeat exactly
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        phx, qx = self.receiver.x.discretize(key / 1e4)
        phy, qy = self.receiver.y.discretize(key / 1e4)
        phi = block_diag(phx, phy)
        qd = floored_covariance(block_diag(qx, qy), self.rel_floor)
        out = (phi, qd)
        if len(self._cache) < 4096:
            self._cache[key] = out
        return out

    def stationary_covariance(self) -> np.ndarray:
        """Stationary covariance (2n, 2n) of the stacked states: the prior at start-up."""
        return floored_covariance(block_diag(self.receiver.x.stationary_covariance(),
                                             self.receiver.y.stationary_covariance()),
                                  self.rel_floor)

    def stationary_sigma_en_m(self) -> np.ndarray:
        """Stationary East/North output sigma, m."""
        return np.array([self.receiver.x.stationary_sigma_m(),
                         self.receiver.y.stationary_sigma_m()])

    def output_m(self, c: np.ndarray) -> np.ndarray:
        """The colored error [East, North] (m) of stacked states ``c``."""
        n = self.n
        return np.array([self.c_e @ c[:n], self.c_n @ c[n:]])
