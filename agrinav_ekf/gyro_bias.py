"""The yaw gyro's remaining bias, tracked from the GPS course (the paper has no bias state).

The front end removes the gyro bias measured while standing (``ImuBlock.gyro_bias_radps``);
a few seconds of standstill leave about 0.03 deg/s (the rate noise averaged over a few
hundred samples), and a drive without stops never improves on it. Integrated over the half
minute in which the colored GPS error changes, that is a heading error of a degree, which
at road speed moves the dead reckoning sideways by metres: the filter then cannot tell its
own drift from the receiver's wander.

Here the course over ground (white 2 deg noise, independent of the position error) is
compared with the integrated yaw rate. Their difference ``e(t) = course(t) - W(t - delay)``
is a constant (the unknown start heading) plus ``b t`` (the bias) plus noise, so ``b`` is
the slope of ``e`` over time: a least-squares line fitted with exponential forgetting
(time constant ``tau_s``) so that a slowly drifting bias is followed. The slope is used only
once the weighted spread of the sample times is ``min_span_s``; until then the estimate is
zero (the front end's bias stands). Courses below ``min_speed_mps`` (noise over speed) and
while reversing are not used. The course must describe the tractor origin (the antenna's
turn velocity removed, :func:`agrinav_ekf.filter.gps_velocity_at_origin`).

The tracker is a plain scalar recursion, fed the same samples in the same order by the
batch and streaming filters, so both get the same estimate.
"""

from __future__ import annotations

import math


class GyroBiasTracker:
    """Exponentially forgetting straight-line fit of ``course - W`` against time.

    Args:
        tau_s: forgetting time constant, s.
        min_span_s: weighted standard deviation of the sample times needed before the slope
            is trusted, s.
        min_speed_mps: courses at lower speeds are not used, m/s.
    """

    def __init__(self, tau_s: float, min_span_s: float, min_speed_mps: float) -> None:
        self.tau_s = tau_s
        self.min_span_s = min_span_s
        self.min_speed_mps = min_speed_mps
        self.bias_radps = 0.0
        self.active = False
        self._t: float | None = None
        self._e: float | None = None
        # weighted sums over u = t_i - t_now: sum w, sum w u, sum w u^2, sum w e, sum w u e
        self._s0 = self._s1 = self._s2 = self._se = self._sue = 0.0

    def add(self, t_s: float, course_rad: float, yaw_integral_rad: float, speed_mps: float,
            reversing: bool) -> float:
        """One GPS course (origin course, rad ENU, describing ``t - delay``), the raw yaw
        integral at ``t - delay`` (rad), the speed (m/s) and whether the tractor reverses;
        returns the bias estimate, rad/s (to be subtracted from the yaw rate)."""
        if reversing or not speed_mps >= self.min_speed_mps or not math.isfinite(course_rad):
            return self.bias_radps
        e = course_rad - yaw_integral_rad
        if self._e is not None:  # unwrap against the previous difference
            e = self._e + (e - self._e + math.pi) % (2.0 * math.pi) - math.pi
        if self._t is not None:
            d = t_s - self._t
            if d < 0:
                return self.bias_radps
            k = math.exp(-d / self.tau_s) if self.tau_s > 0 else 0.0
            # age the sums (u -> u - d), then forget
            s0, s1, s2, se, sue = self._s0, self._s1, self._s2, self._se, self._sue
            s2 = s2 - 2.0 * d * s1 + d * d * s0
            sue = sue - d * se
            s1 = s1 - d * s0
            self._s0, self._s1, self._s2 = k * s0, k * s1, k * s2
            self._se, self._sue = k * se, k * sue
        self._t = t_s
        self._e = e
        self._s0 += 1.0
        self._se += e
        den = self._s0 * self._s2 - self._s1 * self._s1
        if den > (self.min_span_s * self._s0) ** 2:
            # slope of e(t) = heading offset + integral of (true rate - measured rate):
            # the measured rate reads high by b when e falls, so b = -slope
            self.bias_radps = -(self._s0 * self._sue - self._s1 * self._se) / den
            self.active = True
        return self.bias_radps
