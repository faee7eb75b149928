"""Magnetometer heading and its least-squares calibration against GPS course (Section III.A).

Model. The tractor-axis field ``m_t`` (the case reading rotated by the IMU mounting,
``R_mount @ m_case``) is corrected for hard and soft iron, ``m_c = S (m_t - h)``
(:class:`agrinav.config.MagCalibration`), then levelled with the tractor's roll and pitch,
``l = Ry(pitch) Rx(roll) m_c``. In the level heading frame the Earth's horizontal field
points North, so ``l = Bh [sin psi, cos psi, .]`` and the heading is
``psi = atan2(l_x, l_y) + heading_offset`` (ENU, counter-clockwise from East).
"""

from __future__ import annotations

import numpy as np

from agrinav.config import MagCalibration
from agrinav.frames import rot_x, rot_y, wrap_angle


def level_field(mag_tractor: np.ndarray, roll_rad: np.ndarray | float,
                pitch_rad: np.ndarray | float) -> np.ndarray:
    """Tractor-axis vectors (N, 3) expressed in the level heading frame (x horizontal
    along the heading, z up): ``Ry(pitch) Rx(roll) v``; roll, pitch in rad."""
    m = np.asarray(mag_tractor, dtype=float)
    r = rot_y(np.asarray(pitch_rad, dtype=float)) @ rot_x(np.asarray(roll_rad, dtype=float))
    return np.einsum("...ij,...j->...i", r, m)


def corrected_field(mag_tractor: np.ndarray, cal: MagCalibration) -> np.ndarray:
    """Hard- and soft-iron corrected field ``S (m - h)``, (N, 3), in the input's units."""
    m = np.asarray(mag_tractor, dtype=float)
    s = np.asarray(cal.soft_iron, dtype=float)
    h = np.asarray(cal.hard_iron, dtype=float)
    return (m - h) @ s.T


def mag_heading_rad(mag_tractor: np.ndarray, roll_rad: np.ndarray | float,
                    pitch_rad: np.ndarray | float, cal: MagCalibration) -> np.ndarray:
    """Tilt-compensated magnetometer heading, rad ENU (counter-clockwise from East).

    Args:
        mag_tractor: (N, 3) magnetic field in tractor axes (x forward, y left, z up), any
            unit (the one the calibration was fitted in).
        roll_rad, pitch_rad: (N,) or scalar tractor roll and pitch, rad.
        cal: hard/soft iron and heading offset.

    Returns:
        (N,) heading in [-pi, pi), rad. Samples with a non-finite input give NaN.
    """
    lv = level_field(corrected_field(mag_tractor, cal), roll_rad, pitch_rad)
    psi = np.arctan2(lv[..., 0], lv[..., 1]) + cal.heading_offset_rad
    return np.asarray(wrap_angle(psi))
