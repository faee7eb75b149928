"""The GPS course's delay identified on the run itself (a tuning's, ``fit_course_delay``).

A receiver's course and speed describe the motion ``delay`` earlier (the HI-204E's 2 s;
Doppler velocity of most receivers: none). The receiver model names a delay, but a
receiver taken for another (an unknown one under the HI-204E's name, an emulated one) has
its own, and a GPS velocity trusted at 0.3 m/s with a 2 s timing error drags the filter
in every turn. The course turns like the IMU's heading ``delay`` earlier (no side slip at
the vehicle origin), so the delay is the lag that best matches the course's changes over
:data:`PAIR_S` with the gyro's heading changes: for each lag on a grid from 0 up to the
model's delay + :data:`SEARCH_ABOVE_S`, the speed-squared weighted mean of the squared
misfit (clipped at :data:`CLIP_RAD2`, so that a multipath course or a U-turn's wrap does
not rule) is computed and the smallest wins. A receiver cannot report the future: the grid
starts at 0 and a minimum on that edge is 0. A minimum at the upper edge, or too few pairs
above :data:`MIN_SPEED_MPS` (a slow rover's course is its noise), keeps the model's delay.

The course is taken at the vehicle origin (:func:`agrinav_ekf.filter.gps_velocity_at_origin`
vectorized): the antenna ahead of the axle slides sideways at turn entry, which would read
as a lead of the course.

Pure functions on arrays (times s, rates rad/s, velocities m/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAIR_S = 1.0
"""Course changes are compared over this span, s."""
MIN_SPEED_MPS = 1.0
"""Both GPS velocities of a pair must be at least this fast, m/s."""
MIN_PAIRS = 30
"""Fewer pairs than this keep the model's delay."""
GRID_STEP_S = 0.05
"""Step of the lag grid, s."""
SEARCH_ABOVE_S = 1.0
"""The grid reaches this far above the model's delay, s."""
CLIP_RAD2 = 0.05
"""A pair's squared misfit counts at most this much, rad^2 (13 deg)."""


@dataclass(frozen=True)
class DelayFit:
    """A fitted course delay.

    Attributes:
        delay_s: the delay in use, s.
        model_delay_s: the receiver model's, s.
        pairs: course pairs compared.
        misfit_rad2: weighted mean squared misfit at ``delay_s``, rad^2.
        fitted: False when the model's delay was kept (``reason`` says why).
        reason: why the fit was not used ('' when it was).
    """

    delay_s: float
    model_delay_s: float
    pairs: int
    misfit_rad2: float
    fitted: bool
    reason: str = ""

    def line(self) -> str:
        """One line for a report."""
        if not self.fitted:
            return (f"GPS course delay {self.model_delay_s:.2f} s (the receiver model's; "
                    f"not fitted: {self.reason})")
        return (f"GPS course delay {self.delay_s:.2f} s fitted on the run (receiver model "
                f"{self.model_delay_s:.2f} s; {self.pairs} course pairs, misfit "
                f"{np.degrees(np.sqrt(self.misfit_rad2)):.1f} deg RMS)")


def _course_pairs(t_s: np.ndarray, speed_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of GPS velocities ``PAIR_S`` apart (within 5 %), both at speed."""
    fast = speed_mps >= MIN_SPEED_MPS
    j = np.searchsorted(t_s, t_s + PAIR_S * 0.95)
    ok = fast & (j < t_s.size)
    jj = np.minimum(j, t_s.size - 1)
    ok &= fast[jj] & (np.abs(t_s[jj] - t_s - PAIR_S) <= 0.05 * PAIR_S)
    i = np.flatnonzero(ok)
    return i, jj[i]


def fit_course_delay(imu_t_s: np.ndarray, yaw_rate_radps: np.ndarray, vel_t_s: np.ndarray,
                     vel_en_mps: np.ndarray, lever_level_m: np.ndarray,
                     model_delay_s: float) -> DelayFit:
    """The course delay (s) that best explains the course's turns by the gyro's.

    Args:
        imu_t_s: (N,) IMU times, s (sorted).
        yaw_rate_radps: (N,) heading rate, rad/s (held over each sample).
        vel_t_s: (K,) GPS velocity times, s (sorted).
        vel_en_mps: (K, 2) GPS East/North velocity at the antenna, m/s.
        lever_level_m: (2,) antenna lever arm, forward and left, m.
        model_delay_s: the receiver model's delay, s.
    """
    d0 = max(float(model_delay_s), 0.0)
    t = np.asarray(imu_t_s, dtype=float)
    v = np.asarray(vel_en_mps, dtype=float)
    tv = np.asarray(vel_t_s, dtype=float)
    speed = np.hypot(v[:, 0], v[:, 1])
    i, j = _course_pairs(tv, speed)
    if i.size < MIN_PAIRS or t.size < 2:
        return DelayFit(d0, d0, int(i.size), float("nan"), False,
                        f"{i.size} course pairs above {MIN_SPEED_MPS:g} m/s, "
                        f"{MIN_PAIRS} needed")
    w = np.concatenate([[0.0], np.cumsum(yaw_rate_radps[:-1] * np.diff(t))])
    lags = np.arange(0.0, d0 + SEARCH_ABOVE_S + 1e-9, GRID_STEP_S)
    course = np.arctan2(v[:, 1], v[:, 0])
    c, s = np.cos(course), np.sin(course)
    lx, ly = float(lever_level_m[0]), float(lever_level_m[1])
    weight = speed[i] ** 2
    misfit = np.empty(lags.size)
    for k, lag in enumerate(lags.tolist()):
        tb = tv - lag
        om = np.interp(tb, t, yaw_rate_radps)
        fx, fy = -om * ly, om * lx  # the antenna's turn velocity, heading frame
        crs = np.arctan2(v[:, 1] - (s * fx + c * fy), v[:, 0] - (c * fx - s * fy))
        wb = np.interp(tb, t, w)
        r = (crs[j] - crs[i]) - (wb[j] - wb[i])
        r = (r + np.pi) % (2.0 * np.pi) - np.pi
        misfit[k] = float(np.sum(weight * np.minimum(r * r, CLIP_RAD2)) / np.sum(weight))
    best = int(np.argmin(misfit))
    if best == lags.size - 1:
        return DelayFit(d0, d0, int(i.size), float(misfit[best]), False,
                        f"the best lag is at the search's upper edge ({lags[-1]:.2f} s)")
    return DelayFit(float(lags[best]), d0, int(i.size), float(misfit[best]), True)
