"""Gyro bias from standstill (the paper found the MT9's gyros biased and prefiltered them).

While the tractor stands still its true angular rate is zero, so the gyro's mean is its
bias. Standstill is judged from the wheel-based speed (it reads zero at rest), else the
radar (which reads its noise at rest: a higher threshold), else GPS: below the threshold,
starting ``standstill_trim_s`` after the last moving sample (the vehicle settles) and
ending ``standstill_confirm_s`` before the next one (a held speed reports the start of
motion late; those samples would carry the start's acceleration into the means). The bias
at each sample is the mean gyro over all standstill samples so far (a constant bias per
run), used once ``standstill_min_s`` of them are in; before that it is zero.

GPS speed over ground never reads zero and describes the motion ``delay_s`` earlier: with
it as the only speed, the threshold is three times the receiver's speed noise, a sample is
still only when the reports on both sides of it (on the delay-corrected time axis) are
below it, and a sample joins the bias only ``delay_s + gps_standstill_margin_s`` after its
time, when those reports are in. Causal, so the streaming path computes the same numbers.

Where the unit's own roll/pitch are used (:class:`.settings.RollPitchSource`), the
accelerometer is treated the same way, in the level heading frame: standing still, the
level kinematic acceleration (gravity removed, eq. 10) is zero, so its mean over the
standstill samples is the accelerometer bias (with the gravity leak of any roll/pitch
offset) and is subtracted from ``accel_level_mps2``: unremoved, a few hundredths of m/s^2
sideways turn the speed sensors' lateral constraint into a heading offset of degrees. (The
front end's attitude filter levels on the accelerometer itself: a constant bias is absorbed
in its tilt.)
"""

from __future__ import annotations

import numpy as np

from agrinav.preprocess.settings import PreprocessSettings


def standstill_mask(t_s: np.ndarray, moving: np.ndarray, s: PreprocessSettings,
                    confirm_s: float = 0.0) -> np.ndarray:
    """True at samples (times s) judged still: not ``moving``, at least
    ``standstill_trim_s`` after the last moving sample and more than ``confirm_s`` (s)
    before the next one (the verdict on a sample is known ``confirm_s`` after it)."""
    last_moving = np.maximum.accumulate(np.where(moving, t_s, -np.inf))
    still = ~moving & (t_s - last_moving >= s.standstill_trim_s)
    if confirm_s > 0.0:
        next_moving = np.minimum.accumulate(np.where(moving, t_s, np.inf)[::-1])[::-1]
        still &= next_moving - t_s > confirm_s
    return still


def lagged_still_counts(t_s: np.ndarray, still: np.ndarray, lag_s: float = 0.0
                        ) -> tuple[np.ndarray, np.ndarray]:
    """For each sample (times s): the index of the latest sample at least ``lag_s`` (s)
    older (-1 when none) and the number of still samples up to it: what
    :func:`gyro_bias_causal` needs, computed once for several signals."""
    n_still = np.cumsum(still)
    j = np.searchsorted(t_s, t_s - lag_s, side="right") - 1
    return j, np.where(j >= 0, n_still[np.clip(j, 0, None)], 0)


def gyro_bias_causal(t_s: np.ndarray, gyro_radps: np.ndarray, still: np.ndarray,
                     min_samples: int, lag_s: float = 0.0,
                     counts: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(N, 3) bias estimate (rad/s) per sample: the mean of ``gyro_radps`` over the still
    samples at least ``lag_s`` (s) older than it (a speed source that reports late can
    only vouch for samples that old), zero until ``min_samples`` are in. ``counts``:
    :func:`lagged_still_counts` for these times, still mask and lag, when already known.
    Works on any (N, k) signal (the accelerometer's too)."""
    j, n = lagged_still_counts(t_s, still, lag_s) if counts is None else counts
    total = np.cumsum(np.where(still[:, None], gyro_radps, 0.0), axis=0)
    ready = (j >= 0) & (n >= max(int(min_samples), 1))
    return np.where(ready[:, None], total[np.clip(j, 0, None)] / np.maximum(n, 1)[:, None],
                    0.0)
