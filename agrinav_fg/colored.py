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

With ``with_bias`` each axis gets one more state: the receiver's per-run constant bias
(``bias_sigma_m``; Phi 1, no driving noise but the covariance floor), measured with the
colored error (C row entry 1). Without it the zero-mean colored states must carry a
constant offset of metres, against their own dynamics, and leak it into the position.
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
        with_bias: append a constant-bias state per axis (when the receiver's
            ``bias_sigma_m`` > 0).
    """

    receiver: ReceiverModel
    rel_floor: float = 1e-7
    with_bias: bool = False
    _cache: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._bias = self.with_bias and self.receiver.bias_sigma_m > 0
        p = block_diag(self._axis(self.receiver.x.stationary_covariance(),
                                  self.receiver.bias_sigma_m ** 2),
                       self._axis(self.receiver.y.stationary_covariance(),
                                  self.receiver.bias_sigma_m ** 2))
        self._d = np.sqrt(np.maximum(np.diag(p), 1e-300))
        self._p_scaled = p / np.outer(self._d, self._d)

    def _axis(self, colored: np.ndarray, bias: float) -> np.ndarray:
        """One axis' block with the bias state appended (when enabled)."""
        return block_diag(colored, np.array([[bias]])) if self._bias else colored

    def _c_row(self, c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, dtype=float)
        return np.append(c, 1.0) if self._bias else c

    @property
    def n(self) -> int:
        """States per axis (the model order, plus one with the bias state)."""
        return self.receiver.x.order + (1 if self._bias else 0)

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
        return self._c_row(self.receiver.x.C) * self._d[:self.n]

    @property
    def c_n(self) -> np.ndarray:
        """Output row of the North axis in scaled units, m per unit."""
        return self._c_row(self.receiver.y.C) * self._d[self.n:]

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi', Qd' floored) in scaled units for a step of ``dt_s`` s, axes stacked."""
        key = int(round(dt_s * 1e4))  # 0.1 ms buckets: keyframe steps repeat exactly
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        phx, qx = self.receiver.x.discretize(key / 1e4)
        phy, qy = self.receiver.y.discretize(key / 1e4)
        d = self._d
        one = np.ones((1, 1))
        phi = block_diag(self._axis(phx, 1.0), self._axis(phy, 1.0))
        phi = phi * (d[None, :] / d[:, None])
        qd = block_diag(block_diag(qx, 0.0 * one) if self._bias else qx,
                        block_diag(qy, 0.0 * one) if self._bias else qy)
        qd = floored_covariance(qd / np.outer(d, d), self.rel_floor)
        out = (phi, qd)
        if len(self._cache) < 4096:
            self._cache[key] = out
        return out

    def stationary_covariance(self) -> np.ndarray:
        """Stationary covariance (2n, 2n) of the stacked scaled states: the start-up prior."""
        return floored_covariance(self._p_scaled, self.rel_floor)

    def stationary_sigma_en_m(self) -> np.ndarray:
        """Stationary East/North sigma of the colored error alone (no bias), m."""
        return np.array([self.receiver.x.stationary_sigma_m(),
                         self.receiver.y.stationary_sigma_m()])

    def output_m(self, c: np.ndarray) -> np.ndarray:
        """The colored error [East, North] (m) of stacked scaled states ``c``."""
        n = self.n
        return np.array([self.c_e @ c[:n], self.c_n @ c[n:]])
