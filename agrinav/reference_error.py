"""A run's own GPS error against its reference track (for ``agrinav identify`` on a run with
a reference, paper Section II.B): is a run moving, the reference interpolated at each fix's
time, the fix-reference time offset, and the error series with its summary.

Pure functions on arrays; :mod:`agrinav.identify` identifies the error model from the
series these give.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.errors import InputError
from agrinav.preprocess.gps import fix_interval_s

REFERENCE_MAX_GAP_S = 2.0
"""Longest reference gap a fix is interpolated across, s."""
MOVING_SPREAD_M = 25.0
"""Fixes spread wider than this (95% about their median, m) are a moving run."""
MOVING_SPEED_MPS = 0.5
"""A median speed a cheap receiver reports above this (m/s) is a moving run."""
REFERENCE_MOVING_SPEED_MPS = 0.1
"""A median reference speed above this (m/s) is a moving run (an RTK track's speed noise
is a few cm/s)."""
MAX_REFERENCE_OFFSET_S = 5.0
"""Widest fix-reference time offset searched, s."""
OFFSET_STEP_S = 0.05
"""Step of that search, s (refined by a parabola)."""


def is_moving(pos_en_m: np.ndarray, speed_mps: np.ndarray | None = None,
              speed_threshold_mps: float = MOVING_SPEED_MPS) -> bool:
    """Whether fixes come from a moving receiver: their 95% spread about the median
    exceeds :data:`MOVING_SPREAD_M` (m), or the median speed (m/s, optional) exceeds
    ``speed_threshold_mps``. A stationary cheap receiver wanders a few metres and reports
    speeds of a few cm/s."""
    p = np.asarray(pos_en_m, dtype=float)
    p = p[np.all(np.isfinite(p), axis=1)]
    if p.shape[0] and float(np.percentile(np.hypot(*(p - np.median(p, axis=0)).T), 95.0)) \
            > MOVING_SPREAD_M:
        return True
    if speed_mps is not None:
        v = np.asarray(speed_mps, dtype=float)
        v = v[np.isfinite(v)]
        if v.size and float(np.median(v)) > speed_threshold_mps:
            return True
    return False


def reference_at(t_s: np.ndarray, t_ref_s: np.ndarray, ref_m: np.ndarray,
                 max_gap_s: float = REFERENCE_MAX_GAP_S) -> tuple[np.ndarray, np.ndarray]:
    """The reference interpolated linearly at ``t_s`` (s), only between reference samples
    at most ``max_gap_s`` apart (s). Returns (mask of the usable times (K,), (K_used, m)
    reference values)."""
    t = np.asarray(t_s, dtype=float)
    tr = np.asarray(t_ref_s, dtype=float)
    r = np.asarray(ref_m, dtype=float).reshape(tr.shape[0], -1)
    if tr.size < 2:
        return np.zeros(t.shape[0], dtype=bool), np.zeros((0, r.shape[1]))
    j = np.clip(np.searchsorted(tr, t, side="right"), 1, tr.size - 1)
    ok = (t >= tr[0]) & (t <= tr[-1]) & (tr[j] - tr[j - 1] <= max_gap_s)
    out = np.column_stack([np.interp(t[ok], tr, r[:, k]) for k in range(r.shape[1])])
    return ok, out


def reference_time_offset_s(t_fix_s: np.ndarray, pos_fix_en_m: np.ndarray,
                            t_ref_s: np.ndarray, pos_ref_en_m: np.ndarray,
                            max_offset_s: float = MAX_REFERENCE_OFFSET_S,
                            step_s: float = OFFSET_STEP_S) -> tuple[float, float, float]:
    """The time offset between a moving run's fixes and its reference: the ``d`` (s) that
    minimizes the RMS of ``fix(t) - ref(t + d)`` about its mean (a scan every ``step_s``
    over +-``max_offset_s``, refined by a parabola). Positive: the reference's stamps are
    late (or the fixes' early) by ``d``.

    Returns:
        (offset s, horizontal RMS at offset 0 m, RMS at the offset m); NaN when fewer than
        10 fixes have a reference around them at every offset.
    """
    t = np.asarray(t_fix_s, dtype=float)
    p = np.asarray(pos_fix_en_m, dtype=float)
    offsets = np.arange(-max_offset_s, max_offset_s + 0.5 * step_s, step_s)
    common = np.ones(t.shape[0], dtype=bool)
    for d in (offsets[0], 0.0, offsets[-1]):
        common &= reference_at(t + d, t_ref_s, pos_ref_en_m)[0]
    nan = (float("nan"),) * 3
    if int(common.sum()) < 10:
        return nan
    tc, pc = t[common], p[common]

    def rms(d: float) -> float:
        ok, r = reference_at(tc + d, t_ref_s, pos_ref_en_m, max_gap_s=np.inf)
        e = pc[ok] - r
        e = e - e.mean(axis=0)
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))

    cost = np.array([rms(float(d)) for d in offsets])  # ~200 interpolations of one run
    i = int(np.argmin(cost))
    best = float(offsets[i])
    if 0 < i < offsets.size - 1:
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        den = c0 - 2.0 * c1 + c2
        if den > 0:
            best += 0.5 * step_s * (c0 - c2) / den
    return best, rms(0.0), rms(best)


@dataclass(frozen=True)
class ReferenceComparison:
    """A run's fixes minus its reference at the antenna.

    Attributes:
        used: (M,) which of the run's fixes have a reference around them.
        t_s: (K,) their times, s.
        error_enu_m: (K, 3) fix minus reference (East, North, Up), m.
        unreferenced: fixes without a reference within the allowed gap (not used).
        moving: whether the run moves (:func:`is_moving` on the reference and its speed).
        fix_interval_s: the receiver's median fix interval, s.
        offset_s, rms_m, rms_at_offset_m: :func:`reference_time_offset_s` (moving runs;
            NaN when stationary), for the report: the offset is not applied unless asked.
        applied_offset_s: the offset applied to the reference's stamps, s.
    """

    used: np.ndarray
    t_s: np.ndarray
    error_enu_m: np.ndarray
    unreferenced: int
    moving: bool
    fix_interval_s: float
    offset_s: float
    rms_m: float
    rms_at_offset_m: float
    applied_offset_s: float = 0.0

    def summary(self) -> str:
        motion = "moving" if self.moving else "stationary"
        rate = (f"{1.0 / self.fix_interval_s:.3g} Hz" if np.isfinite(self.fix_interval_s)
                and self.fix_interval_s > 0 else "rate unknown")
        out = (f"{motion} run against its reference ({self.t_s.size} fixes at {rate}"
               + (f", {self.unreferenced} without a reference around them" if
                  self.unreferenced else "") + ")")
        if np.isfinite(self.offset_s):
            out += (f"; best fix-reference time offset {self.offset_s:+.2f} s (RMS "
                    f"{self.rms_m:.2f} -> {self.rms_at_offset_m:.2f} m), "
                    + ("applied" if self.applied_offset_s else "not applied"))
        return out


def reference_error(t_fix_s: np.ndarray, pos_fix_enu_m: np.ndarray, t_ref_s: np.ndarray,
                    pos_ref_enu_m: np.ndarray, offset_s: float | None = 0.0,
                    max_gap_s: float = REFERENCE_MAX_GAP_S) -> ReferenceComparison:
    """The receiver's error on a run with a reference track at the same antenna point: each
    fix minus the reference interpolated at its time (moving or not).

    Args:
        t_fix_s: (K,) fix times, s; pos_fix_enu_m: (K, 3) fixes in a projected frame, m.
        t_ref_s: (R,) reference times on the same clock, s (increasing);
            pos_ref_enu_m: (R, 3) reference antenna positions, m.
        offset_s: added to the fixes' times when looking up the reference, s (0: the
            stamps as recorded); None: the fitted offset (:func:`reference_time_offset_s`).
        max_gap_s: longest reference gap interpolated across, s.

    Raises:
        InputError: fewer than 4 fixes with a reference around them.
    """
    t = np.asarray(t_fix_s, dtype=float)
    p = np.asarray(pos_fix_enu_m, dtype=float)
    tr = np.asarray(t_ref_s, dtype=float)
    pr = np.asarray(pos_ref_enu_m, dtype=float)
    dt = np.diff(tr)
    pos_ok = dt > 0
    speed = np.hypot(*np.diff(pr[:, :2], axis=0)[pos_ok].T) / dt[pos_ok]
    moving = is_moving(pr[:, :2], speed, REFERENCE_MOVING_SPEED_MPS)
    if moving:
        off, rms0, rms1 = reference_time_offset_s(t, p[:, :2], tr, pr[:, :2])
    else:
        off = rms0 = rms1 = float("nan")
    applied = (off if np.isfinite(off) else 0.0) if offset_s is None else float(offset_s)
    ok, ref = reference_at(t + applied, tr, pr, max_gap_s)
    if int(ok.sum()) < 4:
        raise InputError(f"identify: only {int(ok.sum())} fixes have a reference around "
                         f"them (reference gaps up to {max_gap_s:g} s are bridged); are the "
                         f"fixes and the reference on the same clock?")
    return ReferenceComparison(ok, t[ok], p[ok] - ref, int((~ok).sum()), moving, fix_interval_s(t),
                          off, rms0, rms1, applied)
