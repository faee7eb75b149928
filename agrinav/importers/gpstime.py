"""GPS time <-> UTC (DESIGN.md "Time": GPST = UTC + leap seconds) and GPS week/TOW.

The leap-second table lists every UTC date from which GPS time led UTC by one more second
(18 s since 2017-01-01; none announced since). Conversions are vectorized over arrays of
integer nanoseconds.
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

NS = 1_000_000_000
GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00 UTC
WEEK_S = 7 * 86_400

# (UTC date the offset starts, GPS - UTC in seconds)
LEAP_SECONDS: tuple[tuple[_dt.date, int], ...] = (
    (_dt.date(1981, 7, 1), 1), (_dt.date(1982, 7, 1), 2), (_dt.date(1983, 7, 1), 3),
    (_dt.date(1985, 7, 1), 4), (_dt.date(1988, 1, 1), 5), (_dt.date(1990, 1, 1), 6),
    (_dt.date(1991, 1, 1), 7), (_dt.date(1992, 7, 1), 8), (_dt.date(1993, 7, 1), 9),
    (_dt.date(1994, 7, 1), 10), (_dt.date(1996, 1, 1), 11), (_dt.date(1997, 7, 1), 12),
    (_dt.date(1999, 1, 1), 13), (_dt.date(2006, 1, 1), 14), (_dt.date(2009, 1, 1), 15),
    (_dt.date(2012, 7, 1), 16), (_dt.date(2015, 7, 1), 17), (_dt.date(2017, 1, 1), 18),
)

_STARTS_UTC_NS = np.array(
    [(d.toordinal() - _dt.date(1970, 1, 1).toordinal()) * 86_400 * NS for d, _ in LEAP_SECONDS],
    dtype=np.int64,
)
_OFFSETS_S = np.array([0] + [n for _, n in LEAP_SECONDS], dtype=np.int64)


def leap_seconds_at_utc(t_utc_ns: np.ndarray) -> np.ndarray:
    """GPS - UTC in whole seconds at the given UTC times (UNIX ns)."""
    idx = np.searchsorted(_STARTS_UTC_NS, np.asarray(t_utc_ns, dtype=np.int64), side="right")
    return _OFFSETS_S[idx]


def gps_to_utc_ns(t_gps_ns: np.ndarray) -> np.ndarray:
    """GPS time written as UNIX-style ns (as RTKLIB and many loggers do) -> UTC UNIX ns.

    A leap second starts at a UTC instant, i.e. at GPS time ``start + new offset``; the
    offset in force at a GPS time is found on that shifted grid.
    """
    t = np.asarray(t_gps_ns, dtype=np.int64)
    starts_gps = _STARTS_UTC_NS + _OFFSETS_S[1:] * NS
    idx = np.searchsorted(starts_gps, t, side="right")
    return t - _OFFSETS_S[idx] * NS


def utc_to_gps_ns(t_utc_ns: np.ndarray) -> np.ndarray:
    """UTC UNIX ns -> GPS time as UNIX-style ns (inverse of :func:`gps_to_utc_ns`)."""
    t = np.asarray(t_utc_ns, dtype=np.int64)
    return t + leap_seconds_at_utc(t) * NS


def week_tow_to_gps_ns(week: np.ndarray, tow_s: np.ndarray) -> np.ndarray:
    """GPS week number (continuous, not modulo 1024) and time of week (s) -> GPS time as
    UNIX-style ns."""
    w = np.asarray(week, dtype=np.int64)
    tow_ns = np.round(np.asarray(tow_s, dtype=np.float64) * NS).astype(np.int64)
    return (GPS_EPOCH_UNIX_S + w * WEEK_S) * NS + tow_ns
