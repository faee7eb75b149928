"""Magnetometer heading for the stream (paper Section III.A). The heading model and its
calibration fit live in :mod:`agrinav.calibration.magnetometer`; this module only decides
whether a heading can be given: without a magnetometer calibration it is not (an
uncalibrated heading would mislead a filter), and the report says so."""

from __future__ import annotations

import numpy as np

from agrinav.config import Calibration
from agrinav.preprocess.tally import Tally
from agrinav.stream import HeadingBlock

MAG = "magnetometer"


def heading_block(t_s: np.ndarray, mag_tractor: np.ndarray, roll_rad: np.ndarray,
                  pitch_rad: np.ndarray, calibration: Calibration | None, tally: Tally
                  ) -> HeadingBlock | None:
    """Calibrated magnetometer heading (ENU, rad) at the IMU times (s) from the field in
    tractor axes (N, 3; NaN rows where the sample had none) and the tractor roll/pitch
    (rad); None, with a report note, when the run has no magnetometer calibration."""
    if calibration is None or calibration.magnetometer is None:
        tally.note(MAG, "magnetometer not calibrated: no magnetometer heading")
        return None
    from agrinav.calibration.magnetometer import mag_heading_rad

    have = np.all(np.isfinite(mag_tractor), axis=1)
    tally.add(MAG, "samples without a field vector", int(np.sum(~have)))
    if not np.any(have):
        return None
    psi = np.asarray(mag_heading_rad(mag_tractor[have], roll_rad[have], pitch_rad[have],
                                     calibration.magnetometer), dtype=float)
    valid = np.isfinite(psi)
    tally.add(MAG, "flagged: heading not finite (valid=False)", int(np.sum(~valid)))
    return HeadingBlock(t_s=t_s[have], heading_rad=np.where(valid, psi, 0.0), valid=valid)
