"""The magnetometer's least-squares calibration against GPS course (Section III.A).

Model (applied by :mod:`agrinav.preprocess.magnetometer`, which holds the heading
functions this fit uses). The tractor-axis field ``m_t`` (the case reading rotated by the
IMU mounting, ``R_mount @ m_case``) is corrected for hard and soft iron, ``m_c = S (m_t - h)``
(:class:`agrinav.config.MagCalibration`), then levelled with the tractor's roll and pitch,
``l = Ry(pitch) Rx(roll) m_c``. In the level heading frame the Earth's horizontal field
points North, so ``l = Bh [sin psi, cos psi, .]`` and the heading is
``psi = atan2(l_x, l_y) + heading_offset`` (ENU, counter-clockwise from East).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.config import MagCalibration
from agrinav.errors import EstimationError, InputError
from agrinav.frames import level_from_tractor, wrap_angle
from agrinav.preprocess.magnetometer import mag_heading_rad, rotate_transposed

# ------------------------------------------------------------------------ calibration

DEFAULT_INCLINATION_RAD = float(np.deg2rad(70.0))


@dataclass(frozen=True)
class MagFit:
    """Result of :func:`fit_magnetometer`.

    Attributes:
        calibration: hard/soft iron, delay and residual.
        n_used: samples in the final fit (after outlier rejection).
        n_candidates: samples at speed and low turn rate before outlier rejection.
        n_outliers: samples dropped as outliers (reversing, course glitches).
        delays_s: the scanned delays, s; delay_rms_rad: heading residual RMS at each, rad.
        course_span_rad: courses covered by the used samples, in 45-degree sectors, rad
            (2 pi = all around).
    """

    calibration: MagCalibration
    n_used: int
    n_candidates: int
    n_outliers: int
    delays_s: np.ndarray
    delay_rms_rad: np.ndarray
    course_span_rad: float


def _course_reference(t_s: np.ndarray, gps_t_s: np.ndarray, course_unwrapped: np.ndarray,
                      good_gps: np.ndarray, delay_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Course (rad) interpolated at ``t_s + delay_s`` (the course reported then describes
    ``t_s``), and a mask where both neighbouring GPS reports are good."""
    tq = t_s + delay_s
    j = np.searchsorted(gps_t_s, tq, side="right")
    inside = (j > 0) & (j < gps_t_s.size)
    jc = np.clip(j, 1, gps_t_s.size - 1)
    ok = inside & good_gps[jc - 1] & good_gps[jc]
    ref = np.interp(tq, gps_t_s, course_unwrapped)
    return ref, ok


def _fit_linear(mag: np.ndarray, rl: np.ndarray, psi: np.ndarray, kappa: float,
                prior_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Least squares ``m = P Rl^T [sin psi, cos psi, kappa] + h`` for P (3x3) and h (3).

    ``rl`` (N, 3, 3) is ``Rl = Ry(pitch) Rx(roll)`` of each sample
    (:func:`agrinav.frames.level_from_tractor`); ``kappa = -tan(inclination)``
    is the vertical field in units of the horizontal one. On level ground P's third column
    and h are collinear, so a weak prior holds the third column at an isotropic sensor's
    (0, 0, mean(P00, P11))."""
    e = np.stack([np.sin(psi), np.cos(psi), np.full_like(psi, kappa)], -1)
    g = rotate_transposed(rl, e)  # Rl^T e
    n = psi.size
    # Unknowns theta = [P row-major (9), h (3)]. Every field component r has the same
    # regressors [g, 1], so the normal equations are three copies of one 4x4 block (plus
    # the prior's coupling of the third row to the first two).
    x = np.column_stack([g, np.ones(n)])
    gram = x.T @ x
    rhs = x.T @ mag  # (4, 3)
    idx = [[3 * r, 3 * r + 1, 3 * r + 2, 9 + r] for r in range(3)]
    normal = np.zeros((12, 12))
    b = np.zeros(12)
    for r in range(3):
        normal[np.ix_(idx[r], idx[r])] = gram
        b[idx[r]] = rhs[:, r]
    w = prior_weight * np.sqrt(n)
    prior = np.zeros((3, 12))
    prior[0, 2] = w  # P[0, 2] ~ 0
    prior[1, 5] = w  # P[1, 2] ~ 0
    prior[2, 8] = w * abs(kappa)  # P[2, 2] ~ (P[0, 0] + P[1, 1]) / 2, scaled like its column
    prior[2, 0] = prior[2, 4] = -0.5 * w * abs(kappa)
    normal += prior.T @ prior
    try:
        theta = np.linalg.solve(normal, b)
    except np.linalg.LinAlgError:
        raise EstimationError("magnetometer fit is singular (course variation too small)") \
            from None
    return theta[:9].reshape(3, 3), theta[9:]


def _calibration_from_fit(p: np.ndarray, h: np.ndarray, delay_s: float,
                          rms: float) -> MagCalibration:
    try:
        s = np.linalg.inv(p)
    except np.linalg.LinAlgError:
        raise EstimationError("magnetometer fit is singular (course variation too small "
                              "or the field does not change with heading)") from None
    # Keep the raw units: the corrected horizontal field has the raw horizontal magnitude.
    s = s * np.sqrt(abs(np.linalg.det(p[:2, :2])))
    return MagCalibration(
        hard_iron=tuple(float(v) for v in h),
        soft_iron=tuple(tuple(float(v) for v in row) for row in s),
        heading_offset_rad=0.0,
        course_delay_s=float(delay_s),
        residual_rms_rad=float(rms),
    )


def fit_magnetometer(t_s: np.ndarray, mag_tractor: np.ndarray, roll_rad: np.ndarray,
                     pitch_rad: np.ndarray, gps_t_s: np.ndarray, course_rad: np.ndarray,
                     speed_mps: np.ndarray, *, min_speed_mps: float = 1.0,
                     max_turn_rate_radps: float = 0.3,
                     antenna_lever_arm_m: tuple[float, float, float] | None = None,
                     delay_range_s: tuple[float, float] = (0.0, 4.0),
                     delay_step_s: float = 0.05,
                     inclination_rad: float = DEFAULT_INCLINATION_RAD,
                     max_rate_hz: float = 10.0, prior_weight: float = 0.05) -> MagFit:
    """Least-squares magnetometer calibration against GPS course (paper Section III.A).

    The driver drives an arbitrary path with enough variation in course. Samples where
    the GPS speed exceeds ``min_speed_mps`` and the course turns slower than
    ``max_turn_rate_radps`` (where the delayed course is a good heading; in a steady turn
    the antenna's course differs from the heading by ``atan2(w r_x, v - w r_y)``, which is
    removed when the antenna lever arm r is given) are fitted to the
    linear field model of :func:`_fit_linear`; the GPS course delay is found by scanning
    ``delay_range_s`` (step ``delay_step_s``, refined by a parabola through the best three)
    for the smallest heading residual. Outliers (> max(3 RMS, 5 deg)) are dropped and the
    fit repeated once.

    What the drive makes observable: the horizontal 2x2 soft iron up to scale (its
    rotation is the heading offset, so the offset is absorbed there and written 0) and the
    horizontal hard iron. The vertical hard iron and the vertical column of the soft iron
    are seen only through the roll and pitch the terrain gives; on level ground a weak
    prior (an isotropic vertical axis and a field of inclination ``inclination_rad``)
    holds them, which affects only tilt compensation on slopes.

    Args:
        t_s: (N,) magnetometer times, s.
        mag_tractor: (N, 3) field in tractor axes (any unit).
        roll_rad, pitch_rad: (N,) tractor roll and pitch, rad.
        gps_t_s: (M,) GPS velocity report times, s (same clock as ``t_s``).
        course_rad: (M,) GPS course as an ENU heading (CCW from East), rad.
        speed_mps: (M,) GPS speed over ground, m/s (the drive is assumed forward).
        min_speed_mps: slowest speed whose course is used, m/s.
        max_turn_rate_radps: fastest course rate whose samples are used, rad/s.
        antenna_lever_arm_m: GPS antenna position in the tractor frame, m (eq. 3's r^GPS).
        delay_range_s, delay_step_s: delay scan, s.
        inclination_rad: the Earth field's inclination (down from horizontal), rad.
        max_rate_hz: magnetometer samples are thinned to this rate, Hz.
        prior_weight: weight of the vertical-axis prior (relative to one sample).

    Raises:
        InputError: too few usable samples or too little variation in course.
        EstimationError: a singular fit.
    """
    t = np.asarray(t_s, dtype=float)
    m = np.asarray(mag_tractor, dtype=float)
    roll = np.broadcast_to(np.asarray(roll_rad, dtype=float), t.shape)
    pitch = np.broadcast_to(np.asarray(pitch_rad, dtype=float), t.shape)
    gt = np.asarray(gps_t_s, dtype=float)
    crs = np.asarray(course_rad, dtype=float)
    spd = np.asarray(speed_mps, dtype=float)
    if m.shape != (t.size, 3):
        raise InputError(f"magnetometer: expected ({t.size}, 3) field samples, got {m.shape}")
    if gt.size < 3 or crs.shape != gt.shape or spd.shape != gt.shape:
        raise InputError("magnetometer calibration needs GPS course and speed (>= 3 reports)")
    fin = np.isfinite(t) & np.all(np.isfinite(m), axis=1) & np.isfinite(roll) & np.isfinite(
        pitch)
    if t.size >= 2 and max_rate_hz > 0:
        step = max(1, int(round(1.0 / (max_rate_hz * np.median(np.diff(t))))))
        thin = np.zeros(t.size, dtype=bool)
        thin[::step] = True
        fin &= thin
    t, m, roll, pitch = t[fin], m[fin], roll[fin], pitch[fin]
    # Levelled once: the delay scan fits and levels subsets of these samples 80 times
    # (elementwise, so a subset of the rotations is the rotations of the subset exactly).
    rl = level_from_tractor(roll, pitch)
    gfin = np.isfinite(gt) & np.isfinite(crs) & np.isfinite(spd)
    gt, crs, spd = gt[gfin], crs[gfin], spd[gfin]
    if gt.size < 3:
        raise InputError("magnetometer calibration: fewer than 3 finite GPS course reports")
    cu = np.unwrap(crs)
    rate = np.gradient(cu, gt)
    good = (spd > min_speed_mps) & (np.abs(rate) < max_turn_rate_radps)
    if antenna_lever_arm_m is not None:
        rx, ry = float(antenna_lever_arm_m[0]), float(antenna_lever_arm_m[1])
        cu = cu - np.arctan2(rate * rx, spd - rate * ry)  # antenna course -> heading
    kappa = -float(np.tan(inclination_rad))
    lo, hi = delay_range_s
    delays = np.arange(lo, hi + 0.5 * delay_step_s, delay_step_s)
    rms = np.full(delays.size, np.inf)
    n_cand = 0
    for k, d in enumerate(delays):  # a few dozen small least-squares problems
        ref, ok = _course_reference(t, gt, cu, good, d)
        sel = np.flatnonzero(ok)
        if sel.size < 30:
            continue
        # each subset gathered once for the fit and its residual (the same values as a
        # mask would take)
        m_k, rl_k, ref_k = m[sel], rl[sel], ref[sel]
        p, h = _fit_linear(m_k, rl_k, ref_k, kappa, prior_weight)
        try:
            cal = _calibration_from_fit(p, h, d, np.nan)
        except EstimationError:
            continue
        res = wrap_angle(mag_heading_rad(m_k, roll[sel], pitch[sel], cal, rl_k) - ref_k)
        rms[k] = float(np.sqrt(np.mean(res ** 2)))
        n_cand = max(n_cand, int(sel.size))
    if not np.any(np.isfinite(rms)):
        raise InputError(
            f"magnetometer calibration: fewer than 30 samples at speed > {min_speed_mps} m/s "
            f"with a steady course (drive longer, with more straight stretches)")
    kb = int(np.argmin(rms))
    best = float(delays[kb])
    if 0 < kb < delays.size - 1 and np.all(np.isfinite(rms[kb - 1:kb + 2])):
        y0, y1, y2 = rms[kb - 1:kb + 2]
        den = y0 - 2 * y1 + y2
        if den > 0:
            best += float(np.clip(0.5 * (y0 - y2) / den, -1, 1)) * delay_step_s
    ref, ok = _course_reference(t, gt, cu, good, best)
    psi_used = ref[ok]
    sectors = np.unique(np.floor((psi_used % (2 * np.pi)) / (np.pi / 4)).astype(int))
    if sectors.size < 4:
        raise InputError(
            f"magnetometer calibration: the used courses cover only {sectors.size} of 8 "
            f"45-degree sectors; drive with more variation in course")
    idx = np.flatnonzero(ok)
    n_cand = idx.size
    p, h = _fit_linear(m[idx], rl[idx], ref[idx], kappa, prior_weight)
    cal = _calibration_from_fit(p, h, best, np.nan)
    res = wrap_angle(mag_heading_rad(m[idx], roll[idx], pitch[idx], cal, rl[idx]) - ref[idx])
    r0 = float(np.sqrt(np.mean(res ** 2)))
    keep = np.abs(res) <= max(3.0 * r0, np.deg2rad(5.0))
    n_out = int((~keep).sum())
    if n_out:
        idx = idx[keep]
        p, h = _fit_linear(m[idx], rl[idx], ref[idx], kappa, prior_weight)
        cal = _calibration_from_fit(p, h, best, np.nan)
        res = wrap_angle(mag_heading_rad(m[idx], roll[idx], pitch[idx], cal, rl[idx]) - ref[idx])
    cal = _calibration_from_fit(p, h, best, float(np.sqrt(np.mean(res ** 2))))
    return MagFit(cal, int(idx.size), n_cand, n_out, delays, rms,
                  float(sectors.size * np.pi / 4))


def calibrate_magnetometer(t_s: np.ndarray, mag_tractor: np.ndarray, roll_rad: np.ndarray,
                           pitch_rad: np.ndarray, gps_t_s: np.ndarray, course_rad: np.ndarray,
                           speed_mps: np.ndarray, **options: float) -> MagCalibration:
    """:func:`fit_magnetometer` returning only the calibration (see it for arguments)."""
    return fit_magnetometer(t_s, mag_tractor, roll_rad, pitch_rad, gps_t_s, course_rad,
                            speed_mps, **options).calibration
