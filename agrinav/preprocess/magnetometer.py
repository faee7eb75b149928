"""Magnetometer heading for the stream (paper Section III.A): the heading model
(:func:`mag_heading_rad`; its calibration fit is :mod:`agrinav.calibration.magnetometer`)
and whether a heading can be given: without a magnetometer calibration it is not (an
uncalibrated heading would mislead a filter), and the report says so. A calibrated field
has a constant magnitude (the Earth's); samples whose corrected magnitude leaves a slow
running mean of it by more than ``mag_norm_tolerance`` are disturbed and flagged
``valid=False`` (causal, the same in the streaming path)."""

from __future__ import annotations

import numpy as np

from agrinav.config import Calibration, MagCalibration
from agrinav.frames import level_from_tractor, wrap_angle
from agrinav.preprocess.iir import lowpass1
from agrinav.preprocess.settings import PreprocessSettings
from agrinav.preprocess.tally import Tally
from agrinav.stream import HeadingBlock

MAG = "magnetometer"


def level_field(mag_tractor: np.ndarray, roll_rad: np.ndarray | float,
                pitch_rad: np.ndarray | float, rotation: np.ndarray | None = None
                ) -> np.ndarray:
    """Tractor-axis vectors (N, 3) expressed in the level heading frame (x horizontal
    along the heading, z up): ``Ry(pitch) Rx(roll) v``; roll, pitch in rad. ``rotation``:
    :func:`agrinav.frames.level_from_tractor` of the same roll and pitch when the caller
    already has it (a fit that levels the same samples many times), else computed here."""
    m = np.asarray(mag_tractor, dtype=float)
    r = level_from_tractor(np.asarray(roll_rad, dtype=float),
                           np.asarray(pitch_rad, dtype=float)) if rotation is None else rotation
    return rotate(r, m)


def rotate(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``r @ v`` for rotations (..., 3, 3) and vectors (..., 3), each row a sum of three
    products, added as ``np.einsum("...ij,...j->...i")`` adds them (first, third, second:
    the numbers the heading and its fit always had, a test holds them); column by column
    instead of einsum's general loop, several times faster on a run's samples."""
    out = np.empty(np.broadcast_shapes(r.shape[:-1], v.shape))
    for i in range(3):
        out[..., i] = (r[..., i, 0] * v[..., 0] + r[..., i, 2] * v[..., 2]) + \
            r[..., i, 1] * v[..., 1]
    return out


def rotate_transposed(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``r^T @ v`` for rotations (..., 3, 3) and vectors (..., 3), summed in order as
    ``np.einsum("nji,nj->ni")`` sums (a test holds them equal)."""
    out = np.empty(np.broadcast_shapes(r.shape[:-1], v.shape))
    for i in range(3):
        out[..., i] = (r[..., 0, i] * v[..., 0] + r[..., 1, i] * v[..., 1]) + \
            r[..., 2, i] * v[..., 2]
    return out


def corrected_field(mag_tractor: np.ndarray, cal: MagCalibration) -> np.ndarray:
    """Hard- and soft-iron corrected field ``S (m - h)``, (N, 3), in the input's units."""
    m = np.asarray(mag_tractor, dtype=float)
    s = np.asarray(cal.soft_iron, dtype=float)
    h = np.asarray(cal.hard_iron, dtype=float)
    return (m - h) @ s.T


def mag_heading_rad(mag_tractor: np.ndarray, roll_rad: np.ndarray | float,
                    pitch_rad: np.ndarray | float, cal: MagCalibration,
                    rotation: np.ndarray | None = None) -> np.ndarray:
    """Tilt-compensated magnetometer heading, rad ENU (counter-clockwise from East).

    Args:
        mag_tractor: (N, 3) magnetic field in tractor axes (x forward, y left, z up), any
            unit (the one the calibration was fitted in).
        roll_rad, pitch_rad: (N,) or scalar tractor roll and pitch, rad.
        cal: hard/soft iron and heading offset.
        rotation: (N, 3, 3) :func:`agrinav.frames.level_from_tractor` of ``roll_rad,
            pitch_rad`` when known.

    Returns:
        (N,) heading in [-pi, pi), rad. Samples with a non-finite input give NaN.
    """
    return heading_of_corrected(corrected_field(mag_tractor, cal), roll_rad, pitch_rad,
                                cal.heading_offset_rad, rotation)


def heading_of_corrected(field: np.ndarray, roll_rad: np.ndarray | float,
                         pitch_rad: np.ndarray | float, heading_offset_rad: float,
                         rotation: np.ndarray | None = None) -> np.ndarray:
    """:func:`mag_heading_rad` of a field already corrected (:func:`corrected_field`, any
    unit; roll, pitch, the calibration's heading offset in rad), rad ENU in [-pi, pi)."""
    lv = level_field(field, roll_rad, pitch_rad, rotation)
    psi = np.arctan2(lv[..., 0], lv[..., 1]) + heading_offset_rad
    return np.asarray(wrap_angle(psi))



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
    s = settings or PreprocessSettings()
    have = np.all(np.isfinite(mag_tractor), axis=1)
    tally.add(MAG, "samples without a field vector", int(np.sum(~have)))
    if not np.any(have):
        return None
    cal = calibration.magnetometer
    field = corrected_field(mag_tractor[have], cal)  # once, for the heading and its norm
    psi = np.asarray(heading_of_corrected(field, roll_rad[have], pitch_rad[have],
                                          cal.heading_offset_rad), dtype=float)
    finite = np.isfinite(psi)
    tally.add(MAG, "flagged: heading not finite (valid=False)", int(np.sum(~finite)))
    norm = np.linalg.norm(field, axis=1)
    calm = field_undisturbed(norm, dt_s, s)
    tally.add(MAG, "flagged: field magnitude disturbed (valid=False)",
              int(np.sum(finite & ~calm)))
    valid = finite & calm
    return HeadingBlock(t_s=t_s[have], heading_rad=np.where(finite, psi, 0.0), valid=valid)
