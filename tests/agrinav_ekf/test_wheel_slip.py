"""Wheel slip: a wheel speed that over-reads by the slip must not drag the EKF's velocity
when a radar sees the ground; without a radar the slip widens the wheel's sigma."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agrinav_ekf import EkfBackend
from agrinav_ekf.config import EkfConfig
from agrinav_ekf.core import EkfCore


def _speed_err(traj, truth):
    i = np.clip(np.rint(traj.t_s / 0.01).astype(int), 0, truth.t_s.size - 1)  # 100 Hz truth
    v_true = np.hypot(*truth.vel_enu_mps[i, :2].T)
    moving = v_true > 1.0
    return np.hypot(*traj.vel_enu_mps[moving, :2].T) - v_true[moving]


def test_slipping_wheel_is_scaled_by_the_radar(synth):
    stream, truth = synth(300.0, seed=7)
    slipping = replace(stream, wheel=replace(stream.wheel, speed_mps=stream.wheel.speed_mps
                                             * 1.08))
    b = EkfBackend()
    err = _speed_err(b.run(slipping), truth)
    # trusted as white noise (0.25 m/s against the radar's 0.5 m/s), 8 % slip would bias
    # the speed by about 5 %: at 2-3 m/s over 0.1 m/s
    print(f"mean speed error with 8 % slip: {err.mean():+.3f} m/s")
    assert abs(err.mean()) < 0.05


def test_wheel_scale_follows_radar_ratio():
    from agrinav.config import VehicleConfig
    from agrinav_ekf.core import InitialState
    from agrinav_ekf.model import StateLayout

    cfg = EkfConfig(colored_noise=False, wheel_slip_tau_s=1.0)
    lay = StateLayout(None)
    x = np.zeros(lay.n)
    x[3] = 3.0
    core = EkfCore(cfg, lay, VehicleConfig(), InitialState(0.0, x, np.eye(lay.n), "test"))
    assert core._wheel_corrected(3.0)[1] > cfg.r_wheel_mps ** 2  # slip term before a radar
    for k in range(200):
        core.t_s = 0.1 * k
        core.speeds(3.3, 3.0, 0.0, 0.0)
    assert abs(core.wheel_scale - 3.0 / 3.3) < 1e-3
    assert core._wheel_corrected(3.3) == (3.3 * core.wheel_scale, cfg.r_wheel_mps ** 2)


def test_radar_scale_error_is_learned_from_gps_speed(synth):
    stream, truth = synth(600.0, seed=8)
    off = replace(stream, radar=replace(stream.radar, speed_mps=stream.radar.speed_mps * 1.04))
    b = EkfBackend()
    traj = b.run(off)
    late = traj.t_s > 300.0  # after a few scale time constants
    i = np.clip(np.rint(traj.t_s[late] / 0.01).astype(int), 0, truth.t_s.size - 1)
    v_true = np.hypot(*truth.vel_enu_mps[i, :2].T)
    err = (np.hypot(*traj.vel_enu_mps[late, :2].T) - v_true)[v_true > 1.0]
    fixed = EkfBackend(config=EkfConfig(speed_scale_tau_s=0.0)).run(off)
    err0 = (np.hypot(*fixed.vel_enu_mps[late, :2].T) - v_true)[v_true > 1.0]
    print(f"4 % radar scale error: mean speed error {err.mean():+.3f} m/s learned, "
          f"{err0.mean():+.3f} m/s without")
    assert abs(err.mean()) < 0.03 < abs(err0.mean())
