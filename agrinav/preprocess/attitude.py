"""Tractor roll and pitch from gyro and accelerometer, for IMUs without their own attitude
output (paper Section II.C: the MT9 gave Euler angles; most units do not).

The accelerometer is a gravity reference only after the vehicle's own acceleration is taken
out: the specific force is first moved to the tractor origin (eq. 10's lever-arm terms),
then the origin's kinematic acceleration in tractor axes is removed. The origin is under the
rear axle, which does not slip sideways, so its velocity is ``[v, 0, 0]`` in tractor axes and

    a_t = d/dt [v, 0, 0] + omega x [v, 0, 0] = [dv/dt, omega_z v, -omega_y v],

with v the signed forward speed (wheel, else radar, else GPS) and dv/dt its smoothed
numerical derivative. What remains is gravity, ``R^T [0, 0, g]``, whose direction gives
roll and pitch. These are blended with the integrated Euler rates, eq. (8)-(9), by a
second-order complementary filter written as linear IIR filtering of whole arrays
(:func:`agrinav.preprocess.iir.complementary2`): the accelerometer wins below the crossover,
the gyro above it, and a constant gyro bias leaves no steady-state angle error.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from agrinav.preprocess.iir import Iir, complementary2, lowpass1
from agrinav.preprocess.imu import euler_rates
from agrinav.preprocess.settings import PreprocessSettings


def vehicle_acceleration_tractor(omega_radps: np.ndarray, speed_mps: np.ndarray,
                                 speed_rate_mps2: np.ndarray) -> np.ndarray:
    """Kinematic acceleration of the tractor origin in tractor axes, (N, 3) m/s^2:
    ``[dv/dt, omega_z v, -omega_y v]`` for forward speed v (m/s) and body rates (rad/s)."""
    v = np.asarray(speed_mps, dtype=float)
    return np.stack([np.asarray(speed_rate_mps2, dtype=float), omega_radps[:, 2] * v,
                     -omega_radps[:, 1] * v], -1)


def roll_pitch_from_gravity(g_tractor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) from the gravity reaction in tractor axes (N, 3), which is
    ``g [-sin(pitch), sin(roll) cos(pitch), cos(roll) cos(pitch)]``."""
    g = np.asarray(g_tractor, dtype=float)
    roll = np.arctan2(g[:, 1], g[:, 2])
    pitch = np.arctan2(-g[:, 0], np.hypot(g[:, 1], g[:, 2]))
    return roll, pitch


@dataclass(frozen=True)
class AttitudeFilterDesign:
    """The attitude filter's discrete filters at one IMU sample period.

    Attributes:
        prefilter: low-pass of the accelerometer roll/pitch, used only to evaluate eq. (9)'s
            matrix (the Euler-rate conversion needs an attitude before the filter has one).
        reference: complementary filter part applied to the accelerometer angles.
        rate: complementary filter part applied to the Euler rates.
        dt_s: the sample period the filters are designed for, s.
    """

    prefilter: Iir
    reference: Iir
    rate: Iir
    dt_s: float

    @staticmethod
    def of(dt_s: float, s: PreprocessSettings) -> AttitudeFilterDesign:
        return _design(float(dt_s), s.attitude_omega_radps, s.attitude_zeta,
                       s.attitude_prefilter_tau_s)


@lru_cache(maxsize=16)
def _design(dt_s: float, omega_radps: float, zeta: float, prefilter_tau_s: float
            ) -> AttitudeFilterDesign:
    """The filter design (cached: scipy's bilinear transform costs milliseconds per run)."""
    ref, rate = complementary2(omega_radps, zeta, dt_s)
    return AttitudeFilterDesign(lowpass1(prefilter_tau_s, dt_s), ref, rate, dt_s)


def estimate_roll_pitch(omega_radps: np.ndarray, g_tractor: np.ndarray,
                        design: AttitudeFilterDesign) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) over a whole run from body rates (N, 3) (rad/s) and the gravity
    reaction in tractor axes (N, 3) (m/s^2, vehicle acceleration already removed)."""
    acc = np.stack(roll_pitch_from_gravity(g_tractor), -1)  # (N, 2)
    pre = design.prefilter.run(acc)
    rates = euler_rates(omega_radps, pre[:, 0], pre[:, 1])[:, :2]
    ang = design.reference.run(acc) + design.rate.run(rates)
    return ang[:, 0], ang[:, 1]
