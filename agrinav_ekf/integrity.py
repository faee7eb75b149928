"""Integrity of the EKF: innovation monitoring around the paper's filter (issue 11.1).

The paper's EKF trusts its model: with Table I's process noise the velocity may wander
0.03 m/s per sqrt(s), so an IMU whose level acceleration is off by a tenth of a m/s^2 (a
pitch error of half a degree, a vehicle without wheel or radar speed) walks away from the
fixes faster than the covariance admits. The chi-square gates then reject the very fixes
that would bring it back, and an ungated fix with a tiny covariance moves it only a little:
the filter stays off for many seconds.

Nothing here changes the model's equations or tables. A :class:`NisMonitor` per GPS
measurement kind watches the normalized innovation squared (NIS) of every update, used or
gated out, and says when the filter's covariance is no longer believable:

- **a run of rejections**: ``inflate_after`` in a row (one when the fix follows a
  stretch of dead reckoning: after an outage a rejected fix means the dead reckoning
  drifted, not the receiver) -> inflate the covariance so that the fix's innovation is
  about as large as its new predicted spread, and use the fix at once. After an outage the
  inflation has the shape of the drift: a white velocity noise over the outage
  (:func:`velocity_noise_q`), so that the fix corrects the velocity too;
- **a window that is too large**: the sum of the last ``w`` NIS values of the updates used
  (each capped at the gate, so that one outlier counts no more than a gated fix) above the
  chi-square quantile of ``w * dof`` degrees of freedom, for a short and a long window ->
  inflate the
  covariance by the ratio of the mean NIS to its expectation, and the process noise of
  (p, v, psi) with it: the
  model's noise is too small for this vehicle and sensor (a hand-held IMU, a car without
  speed sensors), and one inflation would only be used up within seconds. Each window
  that stays below its expectation relaxes that scale back towards 1 (Table I);
- **a run that inflation did not end**: ``reset_after`` in a row -> re-initialise the
  state from the receiver.

Inflation scales the (p, v, psi) block of P by the factor and its cross terms with the
other states by its square root (a congruence, so P stays positive definite): the filter's
information about position, velocity and heading is discounted as a whole. Every
inflation and reset becomes a :class:`~agrinav.trajectory.BackendEvent`. The RTS pass
(:mod:`agrinav_ekf.smoother`) takes every inflation into its priors: a correction the
forward pass let in by discounting its past is not carried back into that past.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np

from agrinav_ekf.update import chi2_gate


class Action(Enum):
    """What the monitor asks of the filter after one update."""

    NONE = "none"
    INFLATE = "inflate"
    """Inflate the covariance by ``factor`` (a run of rejections)."""
    ADAPT = "adapt"
    """Inflate the covariance and the process noise by ``factor`` (the window test)."""
    RELAX = "relax"
    """Scale the process noise by ``factor`` < 1 (a window well inside its expectation)."""
    RESET = "reset"


@dataclass(frozen=True)
class Verdict:
    """The monitor's answer: the action, the covariance factor of an inflation (>= 1), and
    the evidence in one line."""

    action: Action
    factor: float = 1.0
    detail: str = ""


NO_ACTION = Verdict(Action.NONE)


class NisMonitor:
    """The NIS of one measurement kind over sliding windows and its run of rejections.

    Args:
        name: the measurement's name for the event lines ("GPS fix").
        dof: rows of the measurement (3 for a GPS position, 2 for a velocity).
        windows: lengths of the windows tested (updates; a short one catches a fast
            divergence, a long one a slow inconsistency); the longest is also the period
            of the relaxation.
        window_probability: the windows' chi-square probability (a consistent filter fails
            a window with ``1 - p``).
        inflate_after: rejections in a row that inflate the covariance.
        reset_after: rejections in a row that re-initialise the state (None: never).
        gate: the measurement's gate (NIS values are capped at it in the windows).
        max_factor: the largest inflation factor.
    """

    def __init__(self, name: str, dof: int, windows: tuple[int, ...],
                 window_probability: float, inflate_after: int, reset_after: int | None,
                 gate: float, max_factor: float, plural: str | None = None) -> None:
        self.name = name
        self.plural = plural or name + "s"
        self.dof = dof
        self.windows = tuple(sorted(set(int(w) for w in windows)))
        self.limits = tuple(chi2_gate(window_probability, w * dof) for w in self.windows)
        self.inflate_after = inflate_after
        self.reset_after = reset_after
        self.cap = gate if gate < float("inf") else chi2_gate(0.9999, dof)
        self.max_factor = max_factor
        self.rejects = 0
        self._nis: deque[float] = deque(maxlen=self.windows[-1])
        self._run_nis = 0.0  # largest NIS of the current run of rejections
        self._since_check = 0  # updates since the last relaxation verdict

    def clear(self, keep_run: bool = False) -> None:
        """Forget the windows (after an inflation or a reset) and, unless ``keep_run``,
        the run of rejections."""
        self._nis.clear()
        self._since_check = 0
        if not keep_run:
            self.rejects = 0
            self._run_nis = 0.0

    def _factor(self, mean_nis: float) -> float:
        return min(max(mean_nis / self.dof, 1.0), self.max_factor)

    def used(self) -> None:
        """An update of this kind was used without being judged (the retry after an
        inflation): the run of rejections ends."""
        self.rejects = 0
        self._run_nis = 0.0

    def add(self, nis: float, accepted: bool, after_outage: bool = False) -> Verdict:
        """One update's NIS (NaN: S was not positive definite), whether the gate let it
        through, and whether it is the first after a stretch of dead reckoning."""
        if not nis == nis:  # NaN: no information about consistency
            return NO_ACTION
        if accepted:
            self.used()
        else:
            self.rejects += 1
            self._run_nis = max(self._run_nis, nis)
            if self.reset_after is not None and self.rejects >= self.reset_after:
                detail = (f"{self.rejects} {self.plural} in a row outside the gate after "
                          f"inflation (NIS {nis:.0f})")
                self.clear()
                return Verdict(Action.RESET, 1.0, detail)
            if self.rejects == self.inflate_after or (after_outage and self.rejects == 1):
                why = ("after dead reckoning" if after_outage and self.rejects == 1
                       else f"{self.rejects} in a row")
                factor = self._factor(self._run_nis)
                detail = (f"{self.name} outside the gate {why} (NIS {self._run_nis:.0f}, "
                          f"{self.dof} expected): covariance x{factor:.3g}")
                self.clear(keep_run=True)  # the run goes on until one is used
                return Verdict(Action.INFLATE, factor, detail)
            return NO_ACTION  # the windows judge the updates used; a run has its own rule
        self._nis.append(min(nis, self.cap))
        self._since_check += 1
        h = list(self._nis)
        for w, limit in zip(self.windows, self.limits, strict=True):
            if len(h) < w:
                break
            total = sum(h[-w:])
            if total > limit:
                mean = total / w
                detail = (f"mean NIS of the last {w} {self.plural} {mean:.1f} "
                          f"({self.dof} expected)")
                self.clear(keep_run=True)
                return Verdict(Action.ADAPT, self._factor(mean), detail)
        w = self.windows[-1]
        if self._since_check >= w and len(h) == w:  # once per window: relax the adapted noise
            self._since_check = 0
            mean = sum(h) / w
            if mean < self.dof:
                return Verdict(Action.RELAX, max(mean / self.dof, 0.5))
        return NO_ACTION


def velocity_noise_q(n: int, q_m2ps3: float, t_s: float) -> np.ndarray:
    """(n, n) covariance of a white East/North velocity noise of intensity ``q_m2ps3``
    (m^2/s^3) integrated over ``t_s`` s: ``q [[t^3/3, t^2/2], [t^2/2, t]]`` per axis on
    (p_E, v_E) and (p_N, v_N)."""
    dq = np.zeros((n, n))
    for i in (0, 1):
        dq[i, i] = q_m2ps3 * t_s**3 / 3.0
        dq[i, i + 3] = dq[i + 3, i] = q_m2ps3 * t_s * t_s / 2.0
        dq[i + 3, i + 3] = q_m2ps3 * t_s
    return dq
