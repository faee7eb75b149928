"""IMU installation roll and pitch (paper Section III.B); the yaw is not calibrated.

Principle: turned by 180 degrees about its own vertical on the same spot, the tractor sees
the terrain's slope with the opposite sign, so the gravity direction in tractor axes,
``u_t = [-sin(pitch), sin(roll) cos(pitch), cos(roll) cos(pitch)]``, keeps its z component
and flips x and y. The mean of the two gravity directions measured in the IMU case is then
``R_mount^T e_z`` exactly, and its roll/pitch are the installation angles (the yaw of the
mounting drops out, ``Rz`` leaves ``e_z`` alone). Averaging gravity vectors rather than
angles keeps this exact for large slopes.

Two procedures:

- static: stand still for a while, turn to the opposite heading, stand again. Stationary
  segments are found from speed and gyro; their headings from the integrated, bias-free yaw
  rate; segments about 180 degrees apart are paired.
- path: drive opposite-direction passes over the same ground; pairs of GPS points within a
  radius with courses about 180 degrees apart are found from GPS alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.config import MountingCalibration
from agrinav.errors import InputError
from agrinav.frames import wrap_angle


def gravity_direction(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """Unit gravity reaction (up) in the axes whose roll/pitch are given (rad), (N, 3)."""
    r = np.asarray(roll_rad, dtype=float)
    p = np.asarray(pitch_rad, dtype=float)
    return np.stack([-np.sin(p), np.sin(r) * np.cos(p), np.cos(r) * np.cos(p)], -1)


def roll_pitch_of(up: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) of the axes in which the up direction reads ``up`` (3,)."""
    u = np.asarray(up, dtype=float)
    return float(np.arctan2(u[1], u[2])), float(np.arctan2(-u[0], np.hypot(u[1], u[2])))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass(frozen=True)
class MountingFit:
    """A mounting calibration and what went into it.

    Attributes:
        calibration: the case's installation roll and pitch, rad.
        n_pairs: opposite-heading pairs used.
        spread_rad: standard deviation of the per-pair roll and pitch estimates (rad,
            (roll, pitch)); NaN for a single pair.
        terrain_rad: the mean terrain roll and pitch seen in the first pair's first
            heading, rad (what the pairing cancelled).
    """

    calibration: MountingCalibration
    n_pairs: int
    spread_rad: tuple[float, float]
    terrain_rad: tuple[float, float]


def _fit_from_pairs(first: np.ndarray, second: np.ndarray, procedure: str) -> MountingFit:
    """Mounting from pairs of unit gravity directions (P, 3) in case axes."""
    means = _unit(0.5 * (first + second))
    total = _unit(np.mean(means, axis=0))
    roll, pitch = roll_pitch_of(total)
    per = np.array([roll_pitch_of(m) for m in means])
    spread = (float(np.std(per[:, 0], ddof=1)), float(np.std(per[:, 1], ddof=1))) \
        if len(per) > 1 else (float("nan"), float("nan"))
    r1, p1 = roll_pitch_of(first[0])
    return MountingFit(MountingCalibration(roll, pitch, procedure), int(len(per)), spread,
                       (r1 - roll, p1 - pitch))


def stationary_segments(t_s: np.ndarray, still: np.ndarray,
                        min_duration_s: float) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) where ``still`` holds for at least ``min_duration_s`` (s)."""
    s = np.asarray(still, dtype=bool)
    if s.size == 0:
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], s.astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if t_s[b - 1] - t_s[a] >= min_duration_s:
            out.append((int(a), int(b)))
    return out


def stationary_mask(t_s: np.ndarray, gyro_radps: np.ndarray, speed_t_s: np.ndarray | None,
                    speed_mps: np.ndarray | None, *, max_rate_radps: float = 0.01,
                    max_speed_mps: float = 0.05, window_s: float = 1.0) -> np.ndarray:
    """Samples (at the IMU times, s) where the vehicle stands still: the speed (m/s, its
    own times), when given, is small, and the gyro rate (rad/s) less its turn-on bias,
    smoothed over ``window_s``, is small. The bias (MEMS: up to 1 deg/s per axis) is the
    median rate over the slow samples (all samples without a speed)."""
    t = np.asarray(t_s, dtype=float)
    g = np.asarray(gyro_radps, dtype=float)
    slow = np.ones(t.size, dtype=bool)
    if speed_t_s is not None and speed_mps is not None and len(speed_t_s) > 0:
        v = np.interp(t, np.asarray(speed_t_s, dtype=float),
                      np.abs(np.asarray(speed_mps, dtype=float)))
        slow = v < max_speed_mps
    if not np.any(slow):
        return slow
    w = g - np.median(g[slow], axis=0)
    if t.size > 1:  # smooth the vector (noise averages out), then take its length
        k = max(1, int(round(window_s / np.median(np.diff(t)))))
        c = np.vstack([np.zeros((1, 3)), np.cumsum(w, axis=0)])
        lo = np.clip(np.arange(t.size) - k // 2, 0, t.size)
        hi = np.clip(np.arange(t.size) + k // 2 + 1, 0, t.size)
        w = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return slow & (np.linalg.norm(w, axis=1) < max_rate_radps)


def mounting_static(t_s: np.ndarray, up_case: np.ndarray, yaw_rate_radps: np.ndarray,
                    still: np.ndarray, *, min_segment_s: float = 10.0,
                    heading_tolerance_rad: float = float(np.deg2rad(20.0))) -> MountingFit:
    """Static procedure: standing still in two opposite headings.

    Args:
        t_s: (N,) IMU times, s.
        up_case: (N, 3) gravity reaction in case axes (accelerometer at rest, or
            :func:`gravity_direction` of the unit's own roll/pitch); any scale.
        yaw_rate_radps: (N,) rate about the vertical, rad/s (its mean over the stationary
            samples is taken as the gyro bias before integrating the heading).
        still: (N,) True where the vehicle stands still.
        min_segment_s: shortest usable stationary segment, s.
        heading_tolerance_rad: how far from 180 degrees a pair may be, rad.

    Raises:
        InputError: no stationary segment, or no two segments about 180 degrees apart.
    """
    t = np.asarray(t_s, dtype=float)
    segs = stationary_segments(t, still, min_segment_s)
    if not segs:
        raise InputError(f"mounting (static): no stationary segment of at least "
                         f"{min_segment_s:g} s (stand still, turn 180 degrees, stand again)")
    rate = np.asarray(yaw_rate_radps, dtype=float)
    bias = float(np.mean(np.concatenate([rate[a:b] for a, b in segs])))
    dt = np.diff(t, prepend=t[0])
    yaw = np.cumsum((rate - bias) * dt)  # the heading only needs to be good to ~10 deg
    u = _unit(np.asarray(up_case, dtype=float))
    seg_up = np.array([_unit(np.mean(u[a:b], axis=0)) for a, b in segs])
    seg_yaw = np.array([np.mean(yaw[a:b]) for a, b in segs])
    first, second = [], []
    used: set[int] = set()
    for i in range(len(segs)):
        if i in used:
            continue
        for j in range(i + 1, len(segs)):
            if j in used:
                continue
            if abs(abs(float(wrap_angle(seg_yaw[j] - seg_yaw[i]))) - np.pi) < \
                    heading_tolerance_rad:
                first.append(seg_up[i])
                second.append(seg_up[j])
                used.update((i, j))
                break
    if not first:
        turns = ", ".join(f"{np.rad2deg(float(wrap_angle(y - seg_yaw[0]))):.0f}"
                          for y in seg_yaw)
        raise InputError(f"mounting (static): {len(segs)} stationary segments but no two "
                         f"about 180 degrees apart (headings {turns} deg relative to the "
                         f"first)")
    return _fit_from_pairs(np.array(first), np.array(second), "static")


def window_mean(t_s: np.ndarray, values: np.ndarray, t_query_s: np.ndarray,
                half_window_s: float) -> np.ndarray:
    """Mean of ``values`` (N, k) over ``t_query +- half_window_s`` (s), (M, k); NaN where
    the window holds no sample."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    c = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(v, axis=0)])
    lo = np.searchsorted(t, t_query_s - half_window_s, side="left")
    hi = np.searchsorted(t, t_query_s + half_window_s, side="right")
    n = (hi - lo)[:, None].astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (c[hi] - c[lo]) / n, np.nan)


def mounting_path(t_s: np.ndarray, up_case: np.ndarray, gps_t_s: np.ndarray,
                  pos_en_m: np.ndarray, course_rad: np.ndarray, speed_mps: np.ndarray, *,
                  radius_m: float = 1.0, course_tolerance_rad: float = float(np.deg2rad(10)),
                  min_speed_mps: float = 1.0, max_turn_rate_radps: float = 0.05,
                  half_window_s: float = 0.5, min_separation_s: float = 10.0) -> MountingFit:
    """Path procedure: matched opposite-direction passes found from GPS alone.

    Args:
        t_s: (N,) IMU times, s.
        up_case: (N, 3) gravity direction in case axes (the unit's own roll/pitch or the
            front end's attitude estimate, through :func:`gravity_direction`).
        gps_t_s: (M,) GPS times, s (same clock).
        pos_en_m: (M, 2) East/North of a tractor point (best the footprint centre), m.
        course_rad: (M,) course as an ENU heading, rad; speed_mps: (M,) speed, m/s.
        radius_m: two points match within this distance, m.
        course_tolerance_rad: how far from opposite their courses may be, rad.
        min_speed_mps, max_turn_rate_radps: only steady driving is used.
        half_window_s: the attitude is averaged over +- this around each GPS time, s.
        min_separation_s: matched points are at least this far apart in time, s.

    Raises:
        InputError: no matching opposite-direction pair was found.
    """
    from scipy.spatial import cKDTree

    gt = np.asarray(gps_t_s, dtype=float)
    pos = np.asarray(pos_en_m, dtype=float)
    crs = np.asarray(course_rad, dtype=float)
    spd = np.asarray(speed_mps, dtype=float)
    if gt.size < 2:
        raise InputError("mounting (path): fewer than 2 GPS fixes")
    rate = np.abs(np.gradient(np.unwrap(crs), gt))
    up = window_mean(t_s, _unit(np.asarray(up_case, dtype=float)), gt, half_window_s)
    ok = (spd > min_speed_mps) & (rate < max_turn_rate_radps) & np.all(np.isfinite(up), 1) \
        & np.all(np.isfinite(pos), 1)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        raise InputError(f"mounting (path): no steady driving above {min_speed_mps} m/s")
    tree = cKDTree(pos[idx])
    pairs = tree.query_pairs(radius_m, output_type="ndarray")
    if pairs.size:
        a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
        opposite = np.abs(np.abs(wrap_angle(crs[b] - crs[a])) - np.pi) < course_tolerance_rad
        apart = np.abs(gt[b] - gt[a]) >= min_separation_s
        keep = opposite & apart
        a, b = a[keep], b[keep]
    else:
        a = b = np.zeros(0, dtype=int)
    if a.size == 0:
        raise InputError(f"mounting (path): no two GPS points within {radius_m:g} m with "
                         f"opposite courses (drive the same line in both directions)")
    return _fit_from_pairs(_unit(up[a]), _unit(up[b]), "path")
