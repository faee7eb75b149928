"""The receiver's colored position error as smoother states (paper Section II.B, V.D).

Per horizontal axis the receiver model's state vector (order n, eq. 1); both axes are stacked
into one key ``c = [d_E, d_N]`` of size 2n. Between keyframes ``c_j = Phi c_i + w`` with the
exact discretization Phi = exp(A dt), w ~ N(0, Qd) (:meth:`AxisNoiseModel.discretize`), and the
GPS measures the antenna position plus ``[C_E d_E, C_N d_N]`` (eq. 2).

The states are kept in scaled units, ``d = D d'`` with D the stationary standard deviation
of each state: the paper's states differ by orders of magnitude (C = [486, -20, -3.8] m per
unit), and the solver's thresholds (relinearization, wildfire) are absolute. In the scaled
units Phi' = D^-1 Phi D, Qd' = D^-1 Qd D^-1, C' = C D, and the stationary covariance has a
unit diagonal.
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

    def __post_init__(self) -> None:
        p = block_diag(self.receiver.x.stationary_covariance(),
                       self.receiver.y.stationary_covariance())
        self._d = np.sqrt(np.maximum(np.diag(p), 1e-300))
        self._p_scaled = p / np.outer(self._d, self._d)

    @property
    def n(self) -> int:
        return self.receiver.x.order

    @property
    def state_scale(self) -> np.ndarray:
        """D: the stationary sigma of each (unscaled) state, stacked East then North."""
        return self._d.copy()

    @property
    def dim(self) -> int:
        return 2 * self.n

    @property
    def c_e(self) -> np.ndarray:
        """Output row of the East axis in scaled units, m per unit."""
        return np.asarray(self.receiver.x.C, dtype=float) * self._d[:self.n]

    @property
    def c_n(self) -> np.ndarray:
        """Output row of the North axis in scaled units, m per unit."""
        return np.asarray(self.receiver.y.C, dtype=float) * self._d[self.n:]

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi', Qd' floored) in scaled units for a step of ``dt_s`` s, axes stacked."""
        key = int(round(dt_s * 1e4))  # 0.1 ms buckets: keyframe steps repeat exactly
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        phx, qx = self.receiver.x.discretize(key / 1e4)
        phy, qy = self.receiver.y.discretize(key / 1e4)
        d = self._d
        phi = block_diag(phx, phy) * (d[None, :] / d[:, None])
        qd = floored_covariance(block_diag(qx, qy) / np.outer(d, d), self.rel_floor)
        out = (phi, qd)
        if len(self._cache) < 4096:
            self._cache[key] = out
        return out

    def stationary_covariance(self) -> np.ndarray:
        """Stationary covariance (2n, 2n) of the stacked scaled states: the start-up prior."""
        return floored_covariance(self._p_scaled, self.rel_floor)

    def stationary_sigma_en_m(self) -> np.ndarray:
        """Stationary East/North output sigma, m."""
        return np.array([self.receiver.x.stationary_sigma_m(),
                         self.receiver.y.stationary_sigma_m()])

    def output_m(self, c: np.ndarray) -> np.ndarray:
        """The colored error [East, North] (m) of stacked scaled states ``c``."""
        n = self.n
        return np.array([self.c_e @ c[:n], self.c_n @ c[n:]])
