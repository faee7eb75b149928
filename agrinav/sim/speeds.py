"""The tractor's own sensors (paper Section II.A): wheel-based speed (ISOBUS, from the
transmission), radar ground speed, front-wheel steering angle, drawbar hitch angle.

- Wheel speed: signed forward speed times ``1 + slip``; in the field the slip wanders
  slowly within ``wheel_slip_range`` (so the wheel speed reads high), on the road it is
  ``wheel_slip_road``; exactly 0 at standstill.
- Radar: unsigned ``|v| (1 + scale error)`` with white noise and a fraction of outlier
  spikes (the paper: "good dynamic response, but ... outlier type noise").
- Steering angle: the kinematic bicycle's front wheel angle plus a constant offset and
  noise. Hitch angle: drawbar vs tractor x axis plus noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.sim.gps_error import gauss_markov
from agrinav.sim.motion import Motion
from agrinav.sim.sensor_params import SensorParams


@dataclass(frozen=True)
class SpeedSamples:
    """Speed and angle sensor samples (each with its own times, s since the start).

    Attributes:
        wheel_t_s, wheel_mps: wheel-based speed, signed, m/s.
        radar_t_s, radar_mps: radar ground speed, unsigned, m/s.
        radar_outlier: bool mask of the radar samples that are outliers.
        steer_t_s, steering_rad: steering angle, rad (+ left).
        hitch_t_s, hitch_rad: hitch angle, rad (+ left).
        slip: wheel slip at the wheel samples (fraction).
    """

    wheel_t_s: np.ndarray
    wheel_mps: np.ndarray
    radar_t_s: np.ndarray
    radar_mps: np.ndarray
    radar_outlier: np.ndarray
    steer_t_s: np.ndarray
    steering_rad: np.ndarray
    hitch_t_s: np.ndarray
    hitch_rad: np.ndarray
    slip: np.ndarray


def sample_times(duration_s: float, rate_hz: float, offset_s: float = 0.0) -> np.ndarray:
    """Times ``offset + k / rate`` within [0, duration], s."""
    n = int(np.floor((duration_s - offset_s) * rate_hz + 1e-9)) + 1
    return offset_s + np.arange(max(n, 0)) / rate_hz


def simulate_speeds(motion: Motion, duration_s: float, params: SensorParams, on_road: bool,
                    rng: np.random.Generator) -> SpeedSamples:
    """Wheel, radar, steering and hitch sensors for ``motion``.

    Args:
        motion: the true motion.
        duration_s: run length, s.
        params: sensor parameters.
        on_road: road driving (little slip) rather than field work.
        rng: random generator.
    """
    t = motion.t_s
    # the bus messages are not in phase with the IMU
    tw = sample_times(duration_s, params.wheel_rate_hz, 0.004)
    v_w = np.interp(tw, t, motion.forward_mps)
    if on_road:
        slip = np.full(tw.size, params.wheel_slip_road)
    else:
        lo, hi = params.wheel_slip_range
        g = gauss_markov(tw, 1.0, 90.0, rng)
        slip = lo + (hi - lo) * 0.5 * (1.0 + np.tanh(1.2 * g))
    moving_w = np.abs(v_w) > 1e-3
    wheel = np.where(moving_w, v_w * (1.0 + slip)
                     + params.wheel_noise_mps * rng.standard_normal(tw.size), 0.0)
    tr = sample_times(duration_s, params.radar_rate_hz, 0.007)
    v_r = np.interp(tr, t, motion.forward_mps)
    scale = 1.0 + params.radar_scale_error
    radar = np.abs(v_r * scale + params.radar_noise_mps * rng.standard_normal(tr.size))
    outlier = rng.random(tr.size) < params.radar_outlier_fraction
    spikes = np.abs(v_r * scale + params.radar_outlier_sigma_mps * rng.standard_normal(tr.size)
                    * np.where(rng.random(tr.size) < 0.5, 1.0, 2.5))
    radar = np.where(outlier, spikes, radar)
    ts = sample_times(duration_s, params.wheel_rate_hz, 0.002)
    steer = (np.interp(ts, t, motion.steering_rad) + params.steering_offset_rad
             + params.steering_noise_rad * rng.standard_normal(ts.size))
    th = sample_times(duration_s, params.wheel_rate_hz, 0.006)
    # unwrap before interpolating: the hitch angle stays well inside +-pi anyway
    hitch = (np.interp(th, t, np.unwrap(motion.hitch_angle_rad))
             + params.hitch_noise_rad * rng.standard_normal(th.size))
    return SpeedSamples(wheel_t_s=tw, wheel_mps=wheel, radar_t_s=tr, radar_mps=radar,
                        radar_outlier=outlier, steer_t_s=ts, steering_rad=steer,
                        hitch_t_s=th, hitch_rad=hitch, slip=slip)
