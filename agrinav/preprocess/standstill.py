"""Gyro bias from standstill (the paper found the MT9's gyros biased and prefiltered them).

While the tractor stands still its true angular rate is zero, so the gyro's mean is its
bias. Standstill is judged from the held forward speed: below ``standstill_speed_mps``,
starting ``standstill_trim_s`` after the last moving sample (the vehicle settles). The bias
at each sample is the mean gyro over all standstill samples so far (a constant bias per
run), used once ``standstill_min_s`` of them are in; before that it is zero. Causal, so the
streaming path computes the same numbers.
"""

from __future__ import annotations

import numpy as np

from agrinav.preprocess.settings import PreprocessSettings


def standstill_mask(t_s: np.ndarray, speed_mps: np.ndarray, s: PreprocessSettings
                    ) -> np.ndarray:
    """True at samples (times s, held speed m/s) where the tractor is judged still."""
    moving = np.abs(speed_mps) >= s.standstill_speed_mps
    last_moving = np.maximum.accumulate(np.where(moving, t_s, -np.inf))
    return ~moving & (t_s - last_moving >= s.standstill_trim_s)


def gyro_bias_causal(gyro_radps: np.ndarray, still: np.ndarray, min_samples: int
                     ) -> np.ndarray:
    """(N, 3) bias estimate (rad/s) per sample: the mean of ``gyro_radps`` over the still
    samples up to and including it, zero until ``min_samples`` are in."""
    n_still = np.cumsum(still)
    total = np.cumsum(np.where(still[:, None], gyro_radps, 0.0), axis=0)
    ready = n_still >= max(int(min_samples), 1)
    return np.where(ready[:, None], total / np.maximum(n_still, 1)[:, None], 0.0)
