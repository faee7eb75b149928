"""The GPS course delay fitted on the run (``fit_course_delay`` of the ``ekf-nhc`` tuning):
the lag found on synthetic turns, the model's delay kept where the run cannot tell, and a
receiver without the model's delay tracked better with the fit than without."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agrinav_ekf import EkfBackend, EkfConfig
from agrinav_ekf.course_delay import fit_course_delay
from agrinav_ekf.filter import forward_pass

NHC = EkfConfig.nhc_tuning()


def _turns(true_delay_s, speed_mps=5.0, seed=2, duration_s=300.0, lever=(0.0, 0.0)):
    """IMU yaw rate (100 Hz) and 1 Hz GPS velocities at the antenna describing the motion
    ``true_delay_s`` earlier, with 2 deg of course noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.01)
    rate = 0.2 * np.sin(2 * np.pi * t / 40.0) + 0.3 * np.sin(2 * np.pi * t / 13.0)
    psi = np.concatenate([[0.0], np.cumsum(rate[:-1] * 0.01)])
    tv = np.arange(2.0, duration_s, 1.0)
    i = np.rint((tv - true_delay_s) / 0.01).astype(int)
    c, s = np.cos(psi[i]), np.sin(psi[i])
    om = rate[i]
    # the antenna ahead of the origin moves sideways at omega * lever in a turn
    vx, vy = speed_mps - om * lever[1], om * lever[0]
    crs_noise = rng.normal(0.0, np.radians(2.0), tv.size)
    cn, sn = np.cos(crs_noise), np.sin(crs_noise)
    ve, vn = c * vx - s * vy, s * vx + c * vy
    vel = np.column_stack([cn * ve - sn * vn, sn * ve + cn * vn])
    return t, rate + rng.normal(0, 0.002, t.size), tv, vel


@pytest.mark.parametrize("true_delay", [0.0, 0.6, 2.0])
def test_the_fit_finds_the_receivers_delay(true_delay):
    t, rate, tv, vel = _turns(true_delay, lever=(1.5, 0.0))
    fit = fit_course_delay(t, rate, tv, vel, np.array([1.5, 0.0]), 2.0)
    print(fit.line())
    assert fit.fitted and fit.delay_s == pytest.approx(true_delay, abs=0.1)


def test_a_slow_run_keeps_the_model_delay():
    t, rate, tv, vel = _turns(0.0, speed_mps=0.4)
    fit = fit_course_delay(t, rate, tv, vel, np.zeros(2), 2.0)
    assert not fit.fitted and fit.delay_s == 2.0 and "course pairs" in fit.line()


def test_a_receiver_without_the_models_delay_is_followed(synth, synth_truth_at):
    # the stream names the HI-204E's 2 s, the receiver has none: the fit finds 0 s and
    # the tuning then holds the track; trusted, the 2 s turns every turn's velocity wrong
    stream, truth = synth(300.0, seed=31, speeds=False, course_delay_s=0.0)
    fp, _ = forward_pass(stream, NHC)
    note = next(n for n in fp.counts.notes if "course delay" in n)
    print(note)
    assert "fitted" in note and note.startswith("GPS course delay 0.0")

    def vel_err95(cfg):
        tr = EkfBackend(config=cfg).run(stream)
        i = np.clip(np.rint(tr.t_s / 0.01).astype(int), 0, truth.t_s.size - 1)
        e = np.hypot(*(tr.vel_enu_mps[:, :2] - truth.vel_enu_mps[i, :2]).T)
        return float(np.percentile(e[tr.t_s > 40.0], 95))

    on, off = vel_err95(NHC), vel_err95(replace(NHC, fit_course_delay=False))
    print(f"95 % velocity error: {on:.2f} m/s with the fitted delay, {off:.2f} m/s with "
          "the model's")
    assert on < 0.7 * off
