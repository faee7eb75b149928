"""Magnetometer heading for the stream (paper Section III.A). The heading model and its
calibration fit live in :mod:`agrinav.calibration.magnetometer`; this module only decides
whether a heading can be given: without a magnetometer calibration it is not (an
uncalibrated heading would mislead a filter), and the report says so. A calibrated field
has a constant magnitude (the Earth's); samples whose corrected magnitude leaves a slow
running mean of it by more than ``mag_norm_tolerance`` are disturbed and flagged
``valid=False`` (causal, the same in the streaming path)."""

from __future__ import annotations

import numpy as np

from agrinav.config import Calibration
from agrinav.preprocess.iir import lowpass1
from agrinav.preprocess.settings import PreprocessSettings
from agrinav.preprocess.tally import Tally
from agrinav.stream import HeadingBlock

MAG = "magnetometer"


def field_undisturbed(norm: np.ndarray, dt_s: float, s: PreprocessSettings) -> np.ndarray:
    """True where the corrected field magnitude (any unit) is within ``mag_norm_tolerance``
    of its running mean (first-order low-pass, ``mag_norm_tau_s``; samples ``dt_s`` s)."""
    ref = lowpass1(s.mag_norm_tau_s, dt_s).run(norm)
    return np.abs(norm - ref) <= s.mag_norm_tolerance * np.abs(ref)


def heading_block(t_s: np.ndarray, mag_tractor: np.ndarray, roll_rad: np.ndarray,
                  pitch_rad: np.ndarray, calibration: Calibration | None, tally: Tally,
                  dt_s: float = 0.01, settings: PreprocessSettings | None = None
                  ) -> HeadingBlock | None:
    """Calibrated magnetometer heading (ENU, rad) at the IMU times (s) from the field in
    tractor axes (N, 3; NaN rows where the sample had none) and the tractor roll/pitch
    (rad); None, with a report note, when the run has no magnetometer calibration.
    ``dt_s``: the IMU's design period (s) for the magnitude check."""
    if calibration is None or calibration.magnetometer is None:
        tally.note(MAG, "magnetometer not calibrated: no magnetometer heading")
        return None
    from agrinav.calibration.magnetometer import corrected_field, mag_heading_rad

    s = settings or PreprocessSettings()
    have = np.all(np.isfinite(mag_tractor), axis=1)
    tally.add(MAG, "samples without a field vector", int(np.sum(~have)))
    if not np.any(have):
        return None
    cal = calibration.magnetometer
    psi = np.asarray(mag_heading_rad(mag_tractor[have], roll_rad[have], pitch_rad[have],
                                     cal), dtype=float)
    finite = np.isfinite(psi)
    tally.add(MAG, "flagged: heading not finite (valid=False)", int(np.sum(~finite)))
    norm = np.linalg.norm(corrected_field(mag_tractor[have], cal), axis=1)
    calm = field_undisturbed(norm, dt_s, s)
    tally.add(MAG, "flagged: field magnitude disturbed (valid=False)",
              int(np.sum(finite & ~calm)))
    valid = finite & calm
    return HeadingBlock(t_s=t_s[have], heading_rad=np.where(finite, psi, 0.0), valid=valid)
