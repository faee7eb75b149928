"""The towed implement's working point (paper Section II.A: "the position of the functional
part of the implement is interesting, not only the position of the tractor").

Geometry (``VehicleConfig.hitch``, tractor frame): the drawbar pivots at ``pivot_m``; the
implement lies along the drawbar, which makes the hitch angle gamma with the tractor's x
axis (+ left), so the implement's heading is ``heading + gamma``; its working point (the
drill's coulters) is ``working_distance_m`` back along that heading from the pivot and
``working_lateral_m`` to its left. The computation is planar (roll and pitch tilt the pivot
by centimetres on field slopes); the working point is on the ground, so its height is the
tractor origin's (which is on the ground too).
"""

from __future__ import annotations

import numpy as np

from agrinav.config import HitchGeometry
from agrinav.errors import InputError
from agrinav.frames import wrap_angle
from agrinav.stream import MeasurementStream
from agrinav.trajectory import Trajectory


def working_point_enu(pos_enu_m: np.ndarray, heading_rad: np.ndarray,
                      hitch_angle_rad: np.ndarray, hitch: HitchGeometry) -> np.ndarray:
    """The implement's working point in the global frame.

    Args:
        pos_enu_m: (K, 3) tractor origin, m.
        heading_rad: (K,) tractor heading, rad CCW from East.
        hitch_angle_rad: (K,) drawbar angle vs the tractor x axis, rad (+ left).
        hitch: pivot (m, tractor frame), working distance and lateral offset (m).

    Returns:
        (K, 3) working point, m (height: the tractor origin's).
    """
    p = np.asarray(pos_enu_m, dtype=float)
    psi = np.asarray(heading_rad, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    px, py = hitch.pivot_m[0], hitch.pivot_m[1]
    pivot_e = p[..., 0] + px * c - py * s
    pivot_n = p[..., 1] + px * s + py * c
    psi_i = psi + np.asarray(hitch_angle_rad, dtype=float)
    ci, si = np.cos(psi_i), np.sin(psi_i)
    d, lat = hitch.working_distance_m, hitch.working_lateral_m
    return np.stack([pivot_e - d * ci - lat * si, pivot_n - d * si + lat * ci, p[..., 2]], -1)


def hitch_angle_at(t_s: np.ndarray, stream: MeasurementStream) -> np.ndarray:
    """The measured hitch angle (rad) interpolated at times ``t_s`` (s since the stream's
    t0), through the wrap at +-pi; held at the first/last value outside the measured span."""
    h = stream.hitch
    if h is None or len(h) == 0:
        raise InputError("the run has no hitch angle (/vehicle/hitch_angle): cannot place "
                         "the implement")
    return np.asarray(wrap_angle(np.interp(t_s, h.t_s, np.unwrap(h.angle_rad))))


def implement_track(traj: Trajectory, stream: MeasurementStream) -> np.ndarray:
    """The working point (K, 3) along an estimated trajectory, m: the trajectory's pose with
    the hitch angle interpolated at its times and the stream's hitch geometry."""
    gamma = hitch_angle_at(np.asarray(traj.t_s, dtype=float), stream)
    return working_point_enu(traj.pos_enu_m, traj.heading_rad, gamma, stream.vehicle.hitch)
