"""Scoring (DESIGN.md "Scoring", paper Section VI): pure functions on arrays.

- Absolute error: horizontal distance between an estimate and the RTK reference at the
  reference epochs; the estimate is interpolated linearly in time and never across a gap
  longer than ``max_gap_s`` (nor extrapolated beyond its ends).
- Relative path: the reference plus the Gaussian-smoothed (cheap GPS - reference) error,
  smoothing standard deviation ``sigma_s`` (default :data:`DEFAULT_SIGMA_S`); the relative
  error is the distance to that path. A constant GPS bias is carried into the relative path
  whole, so it does not count against an estimator that keeps it.
- CEP95: the radius holding 95 % of the horizontal errors (the 0.95 quantile of the
  distances, linear interpolation between order statistics).
- Improvement %: ``100 (1 - (r_est / r_gps)^2)``, the reduction of the 95 % circle's area.
- Pass-to-pass: the 0.95 quantile of ``|e(t + 900 s) - e(t)|`` over the run.

Times are float seconds (any common origin); positions are East/North(/Up) metres in one
projected frame.

One cohesive thing: every score the reports print, and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.accuracy import cep95_m, horizontal_distance_m, max_m, rmse_m
from agrinav.frames import wrap_angle

DEFAULT_SIGMA_S = 120.0
"""Default relative-path smoothing sigma, s (DESIGN.md explains the choice)."""

SIGMA_SWEEP_S: tuple[float, ...] = (30.0, 60.0, 120.0, 300.0)
"""The sigmas of the relative-improvement-vs-sigma plot, s."""

GRID_PER_SIGMA = 20.0
"""Grid nodes per smoothing sigma in :func:`gaussian_smooth`."""

PASS_TO_PASS_WINDOW_S = 900.0
"""The pass-to-pass window, s (15 min)."""

GAP_FACTOR = 3.5
"""With ``max_gap_s=None`` a track is not interpolated across an interval longer than this
many times its median sample spacing (a 1 Hz track bridges 3 s, not a 60 s outage)."""


# ----------------------------------------------------------------------- interpolation


def default_max_gap_s(t_s: np.ndarray) -> float:
    """The longest interval (s) a track with sample times ``t_s`` (s) is interpolated across:
    :data:`GAP_FACTOR` times its median spacing."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return 0.0
    return float(GAP_FACTOR * np.median(np.diff(t)))


def interpolate_track(t_s: np.ndarray, values: np.ndarray, t_query_s: np.ndarray,
                      max_gap_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of a track at query times, never across gaps.

    Args:
        t_s: (K,) sample times, s, increasing.
        values: (K,) or (K, d) samples (any unit).
        t_query_s: (N,) query times, s.
        max_gap_s: longest sample interval (s) to interpolate across; None uses
            :func:`default_max_gap_s`.

    Returns:
        (values at the queries, (N,) or (N, d), NaN where invalid; (N,) bool valid), valid
        where the query lies inside ``[t_s[0], t_s[-1]]`` and its bracketing interval is no
        longer than ``max_gap_s``. A query equal to a sample time is always valid.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    q = np.asarray(t_query_s, dtype=float)
    flat = v.ndim == 1
    v2 = v[:, None] if flat else v.reshape(v.shape[0], -1)
    out = np.full((q.shape[0], v2.shape[1]), np.nan)
    valid = np.zeros(q.shape[0], dtype=bool)
    if t.size == 0 or q.size == 0:
        return (out[:, 0] if flat else out.reshape((q.shape[0],) + v.shape[1:])), valid
    gap = default_max_gap_s(t) if max_gap_s is None else float(max_gap_s)
    hi = np.clip(np.searchsorted(t, q, side="left"), 0, t.size - 1)
    lo = np.clip(hi - 1, 0, t.size - 1)
    exact = t[hi] == q
    lo = np.where(exact, hi, lo)
    inside = (q >= t[0]) & (q <= t[-1])
    span = t[hi] - t[lo]
    valid = inside & (exact | (span <= gap + 1e-9))
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(span > 0, (q - t[lo]) / np.where(span > 0, span, 1.0), 0.0)
    res = v2[lo] + w[:, None] * (v2[hi] - v2[lo])
    out[valid] = res[valid]
    valid &= np.all(np.isfinite(out), axis=1)
    shaped = out[:, 0] if flat else out.reshape((q.shape[0],) + v.shape[1:])
    return shaped, valid


def interpolate_angle(t_s: np.ndarray, angle_rad: np.ndarray, t_query_s: np.ndarray,
                      max_gap_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interpolate_track` for angles (rad): interpolated along the short way round,
    result wrapped to [-pi, pi)."""
    a = np.unwrap(np.asarray(angle_rad, dtype=float)) if len(angle_rad) else np.zeros(0)
    out, valid = interpolate_track(t_s, a, t_query_s, max_gap_s)
    return wrap_angle(out), valid


# ------------------------------------------------------------------------ statistics


def error_cdf(err_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF of the horizontal errors: (sorted distances m, fraction <= each)."""
    d = horizontal_distance_m(err_m)
    d = np.sort(d[np.isfinite(d)])
    return d, np.arange(1, d.size + 1) / max(d.size, 1)


def improvement_pct(r_est_m: float, r_gps_m: float) -> float:
    """Reduction (%) of the 95 % circle's area against raw GPS: ``100 (1 - (r_est/r_gps)^2)``
    (Table III); NaN when either radius is missing or the GPS radius is zero."""
    if not (np.isfinite(r_est_m) and np.isfinite(r_gps_m)) or r_gps_m <= 0:
        return float("nan")
    return float(100.0 * (1.0 - (r_est_m / r_gps_m) ** 2))


# ------------------------------------------------------------------- error series


@dataclass(frozen=True)
class ErrorSeries:
    """Errors of one track against a reference at the reference epochs.

    Attributes:
        t_s: (N,) reference epochs, s.
        err_enu_m: (N, 3) estimate minus reference, East/North/Up, m (NaN where invalid).
        valid: (N,) True where the estimate could be interpolated there.
    """

    t_s: np.ndarray
    err_enu_m: np.ndarray
    valid: np.ndarray

    @property
    def horizontal_m(self) -> np.ndarray:
        """Horizontal distances at the valid epochs, m."""
        return horizontal_distance_m(self.err_enu_m[self.valid])

    @property
    def n(self) -> int:
        return int(np.count_nonzero(self.valid))


def _as3(pos: np.ndarray) -> np.ndarray:
    p = np.asarray(pos, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"positions must be (N, 2) or (N, 3), got {p.shape}")
    if p.shape[1] == 2:
        p = np.column_stack([p, np.full(p.shape[0], np.nan)])
    return p


def errors_against(est_t_s: np.ndarray, est_pos_m: np.ndarray, ref_t_s: np.ndarray,
                   ref_pos_m: np.ndarray, max_gap_s: float | None = None) -> ErrorSeries:
    """Estimate minus reference at the reference epochs (estimate interpolated, never across
    gaps longer than ``max_gap_s`` s); positions (K, 2|3) and (N, 2|3) in m, times in s.
    Only the horizontal part decides validity; Up is NaN where either lacks it."""
    est = _as3(est_pos_m)
    ref = _as3(ref_pos_m)
    horiz, valid_h = interpolate_track(est_t_s, est[:, :2], ref_t_s, max_gap_s)
    up, _ = interpolate_track(est_t_s, est[:, 2], ref_t_s, max_gap_s)
    err = np.column_stack([horiz - ref[:, :2], up - ref[:, 2]])
    valid = valid_h & np.all(np.isfinite(ref[:, :2]), axis=1)
    err[~valid] = np.nan
    return ErrorSeries(np.asarray(ref_t_s, dtype=float), err, valid)


def absolute_errors(est_t_s: np.ndarray, est_pos_m: np.ndarray, ref_t_s: np.ndarray,
                    ref_pos_m: np.ndarray, max_gap_s: float | None = None) -> ErrorSeries:
    """Absolute errors: the estimate against the RTK reference (see :func:`errors_against`)."""
    return errors_against(est_t_s, est_pos_m, ref_t_s, ref_pos_m, max_gap_s)


def gaussian_smooth(t_s: np.ndarray, values: np.ndarray, sigma_s: float) -> np.ndarray:
    """Gaussian smoothing in time of irregular samples (normalized convolution).

    Each output is the Gaussian-weighted (standard deviation ``sigma_s`` s) mean of the
    finite samples around it, so gaps and run ends are handled without bias: a constant
    stays exactly that constant. Samples are spread linearly onto a uniform grid of
    ``sigma_s / 20`` spacing (weights split between the two nearest nodes), smoothed there
    and read back by linear interpolation, so a long run costs O(N + span / sigma) and the
    grid's error is of order (1/20)^2 of the signal's curvature over sigma.

    Args:
        t_s: (N,) sample times, s, increasing.
        values: (N,) or (N, d) samples (any unit), NaN where missing.
        sigma_s: smoothing standard deviation, s (> 0).
    """
    from scipy.ndimage import gaussian_filter1d

    if not sigma_s > 0:
        raise ValueError(f"sigma_s must be > 0, got {sigma_s}")
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    flat = v.ndim == 1
    v2 = v[:, None] if flat else v
    if t.size == 0:
        return v.copy()
    dt = sigma_s / GRID_PER_SIGMA
    f = (t - t[0]) / dt
    i0 = np.floor(f).astype(np.int64)
    w1 = f - i0
    nbin = int(i0[-1]) + 2
    sig_b = sigma_s / dt
    out = np.empty_like(v2)
    for j in range(v2.shape[1]):  # columns: 2 or 3 per call
        ok = np.isfinite(v2[:, j])
        x = np.where(ok, v2[:, j], 0.0)
        c0, c1 = np.where(ok, 1.0 - w1, 0.0), np.where(ok, w1, 0.0)
        s = (np.bincount(i0, weights=x * c0, minlength=nbin)
             + np.bincount(i0 + 1, weights=x * c1, minlength=nbin))
        c = (np.bincount(i0, weights=c0, minlength=nbin)
             + np.bincount(i0 + 1, weights=c1, minlength=nbin))
        s_f = gaussian_filter1d(s, sig_b, mode="constant", truncate=4.0)
        c_f = gaussian_filter1d(c, sig_b, mode="constant", truncate=4.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            sm = s_f / c_f
        # The filter leaves rounding residue where the kernel barely reaches a sample.
        sm[c_f < 1e-9 * max(float(c_f.max()), 1.0)] = np.nan
        out[:, j] = sm[i0] + w1 * (sm[np.minimum(i0 + 1, nbin - 1)] - sm[i0])
    return out[:, 0] if flat else out


@dataclass(frozen=True)
class RelativePath:
    """The relative path at the reference epochs.

    Attributes:
        t_s: (N,) reference epochs, s.
        pos_enu_m: (N, 3) reference + smoothed GPS error, m (NaN where undefined).
        gps_error_enu_m: (N, 3) raw GPS minus reference at those epochs, m (NaN where the
            GPS track could not be interpolated).
        sigma_s: the Gaussian sigma used, s.
    """

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    gps_error_enu_m: np.ndarray
    sigma_s: float


def reference_rel_cep95_m(path: RelativePath, ref_pos_enu_m: np.ndarray) -> float:
    """The relative CEP95 (m) the reference itself scores: a perfect estimator's.

    The relative path keeps the receiver's error slower than ``path.sigma_s``, so an
    estimator on the true track is scored by that smoothed error alone. On a run not much
    longer than a few sigma (the smoothing then averages the whole run) that can exceed
    the receiver's own relative score: no estimator that removes the receiver's error can
    beat the receiver there on the relative score, and a suite should say so, not judge it.

    Args:
        path: the relative path at the reference epochs.
        ref_pos_enu_m: (N, 2|3) the reference at the same epochs, m.
    """
    return cep95_m(path.pos_enu_m[:, :2] - np.asarray(ref_pos_enu_m, dtype=float)[:, :2])


def relative_path(ref_t_s: np.ndarray, ref_pos_m: np.ndarray, gps_t_s: np.ndarray,
                  gps_pos_m: np.ndarray, sigma_s: float = DEFAULT_SIGMA_S,
                  max_gap_s: float | None = None) -> RelativePath:
    """The relative path (paper Section VI): reference + Gaussian-smoothed (GPS - reference).

    Args:
        ref_t_s, ref_pos_m: (N,) s and (N, 2|3) m: the RTK reference.
        gps_t_s, gps_pos_m: (M,) s and (M, 2|3) m: the cheap receiver at the same point.
        sigma_s: smoothing standard deviation, s.
        max_gap_s: the GPS track is not interpolated across longer gaps, s (None: default).

    The GPS error is formed at the reference epochs and smoothed there; during a GPS outage
    the smoothed error is the Gaussian-weighted mean of the error around it, so the path
    stays defined (within about 4 sigma of any GPS error sample).
    """
    ref = _as3(ref_pos_m)
    gps_err = errors_against(gps_t_s, gps_pos_m, ref_t_s, ref, max_gap_s).err_enu_m
    smooth = gaussian_smooth(ref_t_s, gps_err, sigma_s)
    return RelativePath(np.asarray(ref_t_s, dtype=float), ref + smooth, gps_err,
                        float(sigma_s))


def relative_errors(est_t_s: np.ndarray, est_pos_m: np.ndarray, path: RelativePath,
                    max_gap_s: float | None = None) -> ErrorSeries:
    """Relative errors: the estimate against the relative path (its Up column is the
    relative altitude error, m)."""
    return errors_against(est_t_s, est_pos_m, path.t_s, path.pos_enu_m, max_gap_s)


def pass_to_pass_m(t_s: np.ndarray, err_en_m: np.ndarray,
                   window_s: float = PASS_TO_PASS_WINDOW_S,
                   max_gap_s: float | None = None) -> float:
    """Pass-to-pass error (m): the 0.95 quantile of ``|e(t + window) - e(t)|`` (horizontal).

    Args:
        t_s: (N,) error epochs, s.
        err_en_m: (N, 2+) horizontal errors, m (NaN where invalid).
        window_s: the window, s (15 min by default).
        max_gap_s: ``e(t + window)`` is interpolated across no longer gap, s.

    Returns NaN when the run is shorter than the window or no pair is valid.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(err_en_m, dtype=float)[:, :2]
    ok = np.all(np.isfinite(e), axis=1)
    t, e = t[ok], e[ok]
    if t.size < 2 or t[-1] - t[0] < window_s:
        return float("nan")
    gap = default_max_gap_s(t) if max_gap_s is None else max_gap_s
    later, valid = interpolate_track(t, e, t + window_s, gap)
    if not np.any(valid):
        return float("nan")
    return cep95_m(later[valid] - e[valid])


# ------------------------------------------------------ altitude, velocity, heading


def quantile95_abs(x: np.ndarray) -> float:
    """The 0.95 quantile of ``|x|`` over finite values (any unit); NaN when empty."""
    a = np.abs(np.asarray(x, dtype=float))
    a = a[np.isfinite(a)]
    return float(np.quantile(a, 0.95)) if a.size else float("nan")


def reference_velocity(ref_t_s: np.ndarray, ref_pos_m: np.ndarray,
                       max_gap_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Velocity of a reference track by central differences: ((N, d) m/s, (N,) valid).

    Valid where both neighbouring intervals (one at the ends) are at most ``max_gap_s``.
    """
    t = np.asarray(ref_t_s, dtype=float)
    p = np.asarray(ref_pos_m, dtype=float)
    n = t.size
    vel = np.full(p.shape, np.nan)
    valid = np.zeros(n, dtype=bool)
    if n < 2:
        return vel, valid
    gap = default_max_gap_s(t) if max_gap_s is None else max_gap_s
    lo = np.maximum(np.arange(n) - 1, 0)
    hi = np.minimum(np.arange(n) + 1, n - 1)
    dt_lo = t - t[lo]
    dt_hi = t[hi] - t
    valid = (dt_lo <= gap) & (dt_hi <= gap) & (t[hi] > t[lo])
    with np.errstate(invalid="ignore", divide="ignore"):
        vel = (p[hi] - p[lo]) / (t[hi] - t[lo])[:, None]
    vel[~valid] = np.nan
    return vel, valid & np.all(np.isfinite(vel), axis=1)


def velocity_errors_mps(est_t_s: np.ndarray, est_vel_mps: np.ndarray, ref_t_s: np.ndarray,
                        ref_vel_mps: np.ndarray, max_gap_s: float | None = None) -> np.ndarray:
    """Horizontal velocity error magnitudes (m/s) at the reference epochs (NaN if invalid)."""
    est, valid = interpolate_track(est_t_s, np.asarray(est_vel_mps, dtype=float)[:, :2],
                                   ref_t_s, max_gap_s)
    d = est - np.asarray(ref_vel_mps, dtype=float)[:, :2]
    out = np.hypot(d[:, 0], d[:, 1])
    out[~valid] = np.nan
    return out


def heading_errors_rad(est_t_s: np.ndarray, est_heading_rad: np.ndarray, ref_t_s: np.ndarray,
                       ref_heading_rad: np.ndarray, max_gap_s: float | None = None
                       ) -> np.ndarray:
    """Heading errors (rad, wrapped to [-pi, pi)) at the reference epochs; NaN if invalid."""
    est, valid = interpolate_angle(est_t_s, est_heading_rad, ref_t_s, max_gap_s)
    d = wrap_angle(est - np.asarray(ref_heading_rad, dtype=float))
    d[~valid] = np.nan
    return d


def relative_altitude_errors_m(est_t_s: np.ndarray, est_pos_m: np.ndarray,
                               path: RelativePath, max_gap_s: float | None = None
                               ) -> np.ndarray:
    """Relative altitude errors (m): estimate Up minus the relative path's Up at its epochs
    (NaN where invalid)."""
    return relative_errors(est_t_s, est_pos_m, path, max_gap_s).err_enu_m[:, 2]


CHI2_2DOF_95 = 5.991464547107979
"""The 95 % quantile of the chi-square distribution with 2 degrees of freedom (-2 ln 0.05)."""


def inside_95_ellipse(err_en_m: np.ndarray, sigma_en_m: np.ndarray) -> np.ndarray:
    """Per epoch, whether the horizontal error (N, 2+) m lies inside the 95 % ellipse of
    the reported per-axis sigmas (N, 2) m: ``(e_E / s_E)^2 + (e_N / s_N)^2 <= 5.991``.

    The chi-square 2-dof ellipse is exact for a Gaussian error with independent East and
    North sigmas (no correlation term is reported); for equal sigmas it is the circle of
    radius ``2.4477 s``. NaN where the error or a sigma is unknown or a sigma not > 0."""
    e = np.asarray(err_en_m, dtype=float)[:, :2]
    s = np.asarray(sigma_en_m, dtype=float)[:, :2]
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(s) & (s > 0), axis=1)
    d2 = np.sum((e / np.where(ok[:, None], s, 1.0)) ** 2, axis=1)
    return np.where(ok, d2 <= CHI2_2DOF_95, np.nan)


def coverage95_pct(err_en_m: np.ndarray, sigma_en_m: np.ndarray) -> float:
    """Share (%) of the epochs with a known error and sigma whose horizontal error lies
    inside the reported 95 % ellipse (:func:`inside_95_ellipse`); NaN when none has one. An
    honest sigma gives about 95 %."""
    inside = inside_95_ellipse(err_en_m, sigma_en_m)
    known = np.isfinite(inside)
    return float(100.0 * np.mean(inside[known])) if np.any(known) else float("nan")


# ------------------------------------------------------------------------- records


@dataclass(frozen=True)
class ErrorStats:
    """Summary of horizontal errors, m (NaN when there were no valid epochs)."""

    n: int
    cep95_m: float
    rmse_m: float
    max_m: float
    mean_m: float

    @staticmethod
    def of(err_m: np.ndarray) -> ErrorStats:
        """Statistics of (N, 2+) errors or (N,) distances, m."""
        d = horizontal_distance_m(err_m)
        d = d[np.isfinite(d)]
        if d.size == 0:
            nan = float("nan")
            return ErrorStats(0, nan, nan, nan, nan)
        return ErrorStats(int(d.size), cep95_m(d), rmse_m(d), max_m(d), float(np.mean(d)))


@dataclass(frozen=True)
class EstimatorScore:
    """One estimator's scores on one run.

    Attributes:
        name: estimator name.
        absolute: horizontal errors against the reference (None without a reference).
        relative: horizontal errors against the relative path (None without reference).
        abs_improvement_pct, rel_improvement_pct: against raw GPS (None for ``gps`` itself
            or without a reference).
        pass_to_pass_m: 95 % of the 15-min change of the absolute error, m (NaN if shorter).
        rel_altitude_95_m: 95 % of |relative altitude error|, m.
        velocity_95_mps: 95 % of the horizontal velocity error, m/s.
        heading_95_deg: 95 % of |heading error|, deg.
        rel_improvement_by_sigma: {sigma_s: relative improvement %} for the sigma sweep.
        coverage95_pct: share (%) of the scored epochs whose absolute horizontal error lies
            inside the estimate's reported 95 % ellipse (:func:`coverage95_pct`; the
            tractor origin's sigma, used at the antenna), NaN without sigmas.
    """

    name: str
    absolute: ErrorStats | None
    relative: ErrorStats | None
    abs_improvement_pct: float | None = None
    rel_improvement_pct: float | None = None
    pass_to_pass_m: float = float("nan")
    rel_altitude_95_m: float = float("nan")
    velocity_95_mps: float = float("nan")
    heading_95_deg: float = float("nan")
    rel_improvement_by_sigma: tuple[tuple[float, float], ...] = ()
    coverage95_pct: float = float("nan")


def with_improvements(score: EstimatorScore, gps: EstimatorScore,
                      rel_cep_by_sigma: dict[float, float] | None = None,
                      gps_rel_cep_by_sigma: dict[float, float] | None = None) -> EstimatorScore:
    """``score`` with its improvement figures against the ``gps`` score filled in."""
    from dataclasses import replace

    if score.name == gps.name or score.absolute is None or gps.absolute is None:
        return score
    sweep: tuple[tuple[float, float], ...] = ()
    if rel_cep_by_sigma and gps_rel_cep_by_sigma:
        sweep = tuple((s, improvement_pct(rel_cep_by_sigma[s], gps_rel_cep_by_sigma[s]))
                      for s in sorted(rel_cep_by_sigma) if s in gps_rel_cep_by_sigma)
    return replace(
        score,
        abs_improvement_pct=improvement_pct(score.absolute.cep95_m, gps.absolute.cep95_m),
        rel_improvement_pct=(improvement_pct(score.relative.cep95_m, gps.relative.cep95_m)
                             if score.relative is not None and gps.relative is not None
                             else None),
        rel_improvement_by_sigma=sweep,
    )
