"""Tractor speeds (paper Section V.B): the radar's sign from the wheel-based speed and radar
outlier rejection. Eq. (6)-(7)'s rotation into global components needs the heading and is
:func:`agrinav.frames.forward_speed_to_enu`, applied by the back ends.

Everything here is causal (each output uses only samples at or before its time), so the
streaming preprocessor reproduces it exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from agrinav.preprocess.settings import PreprocessSettings
from agrinav.preprocess.tally import Tally
from agrinav.stream import SpeedBlock, SpeedSource

WHEEL = "wheel speed"
RADAR = "radar speed"


def hold_previous(t_src_s: np.ndarray, v_src: np.ndarray, t_query_s: np.ndarray,
                  strict: bool = False) -> np.ndarray:
    """The latest source sample at or before each query time (zero-order hold, causal;
    ``strict``: before it, for a source that comes after the query at equal times); before
    the first source sample the first value is used. ``v_src`` (K,) or (K, k)."""
    i = np.searchsorted(t_src_s, t_query_s, side="left" if strict else "right") - 1
    return v_src[np.clip(i, 0, None)]


def sticky_sign(v_mps: np.ndarray, deadband_mps: float) -> np.ndarray:
    """+1/-1 per sample from the sign of ``v_mps``; inside +-``deadband_mps`` (standstill)
    the last sign outside it is kept (+1 before any)."""
    s = np.where(v_mps > deadband_mps, 1.0, np.where(v_mps < -deadband_mps, -1.0, 0.0))
    idx = np.where(s != 0.0, np.arange(s.shape[0]), -1)
    last = np.maximum.accumulate(idx) if idx.size else idx
    return np.where(last >= 0, s[np.clip(last, 0, None)], 1.0)


def trailing_median(x: np.ndarray, window: int) -> np.ndarray:
    """Median of the last ``window`` samples for each sample; before a full window the first
    sample stands in for the missing ones."""
    n = x.shape[0]
    w = max(int(window), 1)
    if n == 0 or w == 1:
        return x.copy()
    padded = np.concatenate([np.full(w - 1, x[0]), x])
    return np.median(sliding_window_view(padded, w), axis=1)


def radar_outliers(radar_signed_mps: np.ndarray, reference_mps: np.ndarray,
                   s: PreprocessSettings) -> np.ndarray:
    """True where a radar sample is an outlier: its difference from the reference speed
    (the wheel speed; m/s) deviates from the trailing median of that difference by more
    than ``radar_threshold_mps + radar_threshold_rel |v|``. The median follows wheel slip,
    which changes slowly; spikes stand out of it."""
    d = radar_signed_mps - reference_mps
    med = trailing_median(d, s.radar_window)
    limit = s.radar_threshold_mps + s.radar_threshold_rel * np.abs(reference_mps)
    return np.abs(d - med) > limit


def wheel_block(t_s: np.ndarray, speed_mps: np.ndarray) -> SpeedBlock:
    """Wheel-based speed is already signed (+ forward); all samples valid."""
    return SpeedBlock(t_s=t_s, speed_mps=np.asarray(speed_mps, dtype=float),
                      valid=np.ones(t_s.shape[0], dtype=bool), source=SpeedSource.WHEEL)


def radar_block(t_s: np.ndarray, radar_mps: np.ndarray, wheel: SpeedBlock | None,
                s: PreprocessSettings, tally: Tally) -> SpeedBlock:
    """Radar speed (unsigned) signed from the wheel speed held at the radar times, outliers
    flagged ``valid=False``. Without a wheel speed the radar is taken as forward and its
    outliers are judged against the trailing median of the radar itself."""
    mag = np.abs(np.asarray(radar_mps, dtype=float))
    if wheel is not None and len(wheel):
        w = hold_previous(wheel.t_s, wheel.speed_mps, t_s)
        sign = sticky_sign(w, s.wheel_sign_deadband_mps)
        signed = mag * sign
        ref = w
    else:
        tally.note(RADAR, "no wheel speed: radar sign taken as forward")
        signed = mag
        ref = trailing_median(mag, s.radar_window)
    bad = radar_outliers(signed, ref, s)
    tally.add(RADAR, "flagged: outlier (valid=False)", int(np.sum(bad)))
    return SpeedBlock(t_s=t_s, speed_mps=signed, valid=~bad, source=SpeedSource.RADAR)
