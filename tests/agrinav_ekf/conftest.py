"""Synthetic runs built directly from stream.py blocks, with known truth (independent of
the simulator and front end, so that the EKF's own behaviour is what is tested).

Planar driving at 100 Hz: a speed profile with stops and turns, the IMU's level-frame
acceleration and yaw rate with noise and a small gyro bias, the paper's colored GPS error
(receiver model, exact discretization) plus a per-run bias and white noise at 1 Hz, GPS
velocity and course delayed by the receiver's delay, wheel and radar speeds at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from agrinav.config import VehicleConfig, load_receiver
from agrinav.stream import (
    GpsPositionBlock,
    GpsVelocityBlock,
    HeadingBlock,
    ImuBlock,
    MeasurementStream,
    SpeedBlock,
    SpeedSource,
)


@dataclass(frozen=True)
class SynthTruth:
    t_s: np.ndarray  # (N,) 100 Hz
    pos_enu_m: np.ndarray  # (N, 3) tractor origin
    vel_enu_mps: np.ndarray
    heading_rad: np.ndarray
    gps_t_s: np.ndarray  # (M,) fix epochs (outages included: NaN-free, fixes removed)
    gps_colored_en_m: np.ndarray  # (M, 2) C delta at the fixes
    gps_bias_en_m: np.ndarray  # (2,)
    gps_pos_enu_m: np.ndarray  # (M, 3) antenna fixes as given to the filter


def synth_run(duration_s: float = 600.0, seed: int = 1, outage: tuple[float, float] | None = None,
              mag: bool = False, radar_spikes: int = 0, gps_jumps: int = 0,
              bias_sigma_m: float = 1.0, speeds: bool = True,
              accel_bias_mps2: tuple[float, float] = (0.01, -0.01), gps_step_m: float = 0.0,
              gps_step_t_s: float = 0.0, park: tuple[float, float] | None = None,
              course_delay_s: float | None = None
              ) -> tuple[MeasurementStream, SynthTruth]:
    """``speeds`` False: no wheel and radar (a car); ``accel_bias_mps2``: the level-frame
    acceleration's forward and left bias, m/s^2; ``gps_step_m`` East at ``gps_step_t_s`` on:
    the receiver's fixes jump and stay (a receiver re-converging); ``course_delay_s``: the
    receiver's true course delay, s (None: the model's; the stream names the model's)."""
    rng = np.random.default_rng(seed)
    rec = load_receiver("haicom-hi204e")
    veh = VehicleConfig()
    dt = 0.01
    t = np.arange(0.0, duration_s + 1e-9, dt)
    n = t.size
    # speed: ramps to 2.5 m/s, short stops now and then; yaw: gentle weave + U-turns
    speed = 2.5 * np.clip(t / 10.0, 0, 1)
    for t_stop in np.arange(150.0, duration_s, 240.0):
        speed *= np.clip(np.abs(t - t_stop) / 8.0, 0.0, 1.0)
    if park is not None:
        speed *= np.clip(np.maximum(park[0] - t, t - park[0] - park[1]) / 5.0, 0.0, 1.0)
    yaw_rate = 0.03 * np.sin(2 * np.pi * t / 45.0)
    for t_turn in np.arange(60.0, duration_s, 90.0):
        yaw_rate += np.where((t >= t_turn) & (t < t_turn + 15.0),
                             np.pi / 15.0 * np.sign(np.sin(t_turn)), 0.0)
    yaw_rate *= np.clip(speed / 1.0, 0, 1)
    psi = 0.7 + np.concatenate([[0.0], np.cumsum(yaw_rate[:-1] * dt)])
    vel = np.zeros((n, 3))
    vel[:, 0] = speed * np.cos(psi)
    vel[:, 1] = speed * np.sin(psi)
    pos = np.zeros((n, 3))
    pos[1:] = np.cumsum(vel[:-1] * dt, axis=0)
    pos += [500.0, 7000.0, 80.0]
    dspeed = np.gradient(speed, dt)
    acc_level = np.column_stack([dspeed, speed * yaw_rate, np.zeros(n)])
    imu = ImuBlock(
        t_s=t,
        accel_tractor_mps2=acc_level + [0, 0, 9.81],
        gyro_tractor_radps=np.column_stack([np.zeros(n), np.zeros(n), yaw_rate]),
        roll_rad=np.zeros(n),
        pitch_rad=np.zeros(n),
        accel_level_mps2=acc_level + rng.normal(0, 0.05, (n, 3)) + [*accel_bias_mps2, 0.0],
        yaw_rate_radps=yaw_rate + rng.normal(0, 0.005, n) + 0.001,
    )
    # GPS at 1 Hz: antenna + C delta + bias + white
    gt = np.arange(1.0, duration_s + 1e-9, 1.0)
    colored = np.zeros((gt.size, 2))
    for j, ax in enumerate((rec.x, rec.y)):
        phi, qd = ax.discretize(1.0)
        lq = np.linalg.cholesky(qd + 1e-18 * np.eye(ax.order))
        d = rng.multivariate_normal(np.zeros(ax.order), ax.stationary_covariance())
        for k in range(gt.size):
            colored[k, j] = ax.C @ d
            d = phi @ d + lq @ rng.normal(size=ax.order)
    bias = rng.normal(0, bias_sigma_m, 2)
    gi = np.rint(gt / dt).astype(int)
    lever = np.asarray(veh.gps_antenna_m)
    ant = pos[gi].copy()
    ant[:, 0] += np.cos(psi[gi]) * lever[0] - np.sin(psi[gi]) * lever[1]
    ant[:, 1] += np.sin(psi[gi]) * lever[0] + np.cos(psi[gi]) * lever[1]
    ant[:, 2] += lever[2]
    fix = ant.copy()
    fix[:, :2] += colored + bias + rng.normal(0, 0.3, (gt.size, 2))
    fix[:, 2] += rng.normal(0, 3.0, gt.size) + 4.0
    fix[gt >= gps_step_t_s, 0] += gps_step_m
    keep = np.ones(gt.size, dtype=bool)
    if outage is not None:
        keep &= ~((gt >= outage[0]) & (gt < outage[0] + outage[1]))
    jump_idx = np.array([], dtype=int)
    if gps_jumps:
        jump_idx = rng.choice(np.flatnonzero(keep & (gt > 60)), gps_jumps, replace=False)
        fix[jump_idx, :2] += rng.choice([-1, 1], (gps_jumps, 2)) * 25.0
    gps_pos = GpsPositionBlock(gt[keep], fix[keep], np.full(keep.sum(), 1.0),
                               np.full(keep.sum(), 1.5), np.ones(keep.sum(), dtype=np.int64),
                               np.zeros(keep.sum()), np.full((keep.sum(), 2), np.nan))
    delay = rec.course_delay_s
    true_delay = delay if course_delay_s is None else course_delay_s
    di = np.clip(np.rint((gt - true_delay) / dt).astype(int), 0, n - 1)
    vd = vel[di, :2] + rng.normal(0, 0.08, (gt.size, 2))
    sp = np.hypot(vd[:, 0], vd[:, 1])
    course = np.arctan2(vd[:, 1], vd[:, 0])
    gps_vel = GpsVelocityBlock(gt[keep], sp[keep], course[keep], vd[keep], delay)
    st = np.arange(0.05, duration_s, 0.1)
    si = np.rint(st / dt).astype(int)
    wheel = SpeedBlock(st, speed[si] * 1.03 + rng.normal(0, 0.05, st.size),
                       np.ones(st.size, dtype=bool), SpeedSource.WHEEL)
    radar_v = speed[si] + rng.normal(0, 0.1, st.size)
    spikes = np.array([], dtype=int)
    if radar_spikes:
        spikes = rng.choice(np.flatnonzero(st > 30), radar_spikes, replace=False)
        radar_v[spikes] += rng.uniform(4.0, 8.0, radar_spikes)
    radar = SpeedBlock(st, radar_v, np.ones(st.size, dtype=bool), SpeedSource.RADAR)
    mag_b = None
    if mag:
        mt = t[::10]
        mag_b = HeadingBlock(mt, psi[::10] + rng.normal(0, np.radians(3), mt.size)
                             + np.radians(2) * np.sin(psi[::10]), np.ones(mt.size, dtype=bool))
    if not speeds:
        wheel = radar = None
    stream = MeasurementStream(1_700_000_000 * 10**9, "EPSG:32635", veh, rec, imu=imu,
                               gps_pos=gps_pos, gps_vel=gps_vel, wheel=wheel, radar=radar,
                               mag_heading=mag_b)
    truth = SynthTruth(t, pos, vel, psi, gt[keep], colored[keep], bias, fix[keep])
    object.__setattr__(truth, "radar_spike_t_s", st[spikes])
    object.__setattr__(truth, "gps_jump_t_s", gt[jump_idx])
    return stream, truth


def truth_at(truth: SynthTruth, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Truth position (K, 3) and heading (K,) at times on the 100 Hz grid."""
    i = np.clip(np.rint(np.asarray(t_s) / 0.01).astype(int), 0, truth.t_s.size - 1)
    return truth.pos_enu_m[i], truth.heading_rad[i]


@pytest.fixture(scope="session")
def synth():
    """The generator, for tests that need variants."""
    return synth_run


@pytest.fixture(scope="session")
def run10min():
    return synth_run(600.0, seed=11)


__all__ = ["SynthTruth", "replace", "synth_run", "truth_at"]


# ------------------------------------------------------------------ simulator runs


@dataclass(frozen=True)
class SimCase:
    stream: MeasurementStream
    truth_t_s: np.ndarray  # stream time, s
    truth_pos_enu_m: np.ndarray
    truth_heading_rad: np.ndarray
    gps_bias_en_m: np.ndarray

    def truth_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = np.column_stack([np.interp(t_s, self.truth_t_s, self.truth_pos_enu_m[:, i])
                               for i in range(3)])
        psi = np.interp(t_s, self.truth_t_s, np.unwrap(self.truth_heading_rad))
        return pos, psi


_SIM_CACHE: dict[tuple, SimCase] = {}


def sim_case(scenario: str = "parallel-ii", duration_s: float = 600.0, seed: int = 1,
             outages: tuple[tuple[float, float], ...] = ()) -> SimCase:
    """A simulated run (agrinav.sim) through the real front end (no magnetometer
    calibration, so no magnetometer heading), cached per arguments."""
    key = (scenario, duration_s, seed, outages)
    if key not in _SIM_CACHE:
        from agrinav.preprocess import build_stream
        from agrinav.runformat import ReadReport, Run
        from agrinav.sim import simulate

        sim = simulate(scenario, duration_s, seed=seed, outages=list(outages))
        run = Run("sim", sim.vehicle, sim.topics, sim.metadata, ReadReport())
        stream = build_stream(run, crs=sim.crs)
        tr = sim.topics["/sim/truth"]
        bias = np.asarray(sim.truth.gps_bias_enu_m[:2], dtype=float)
        _SIM_CACHE[key] = SimCase(stream, (tr.t_ns - stream.t0_ns) * 1e-9,
                                  np.asarray(tr["pos_enu_m"]), np.asarray(tr["euler_rad"])[:, 2],
                                  bias)
    return _SIM_CACHE[key]


@pytest.fixture(scope="session")
def sim():
    return sim_case


@pytest.fixture(scope="session")
def synth_truth_at():
    return truth_at


def _streaming_vs_batch(batch, ests) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal position differences (m) between a batch trajectory and streaming estimates
    at their common times, and the matching batch/streaming indices; asserts that the
    streaming run gave at least 95 % of the batch epochs."""
    t = np.array([e.t_s for e in ests])
    pos = np.array([e.pos_enu_m for e in ests])
    common, ib, is_ = np.intersect1d(np.round(batch.t_s, 6), np.round(t, 6),
                                     return_indices=True)
    assert common.size > 0.95 * batch.t_s.size
    return np.hypot(*(batch.pos_enu_m[ib, :2] - pos[is_, :2]).T), ib, is_


@pytest.fixture(scope="session")
def streaming_vs_batch():
    """:func:`_streaming_vs_batch`, for the tests that compare the two modes."""
    return _streaming_vs_batch
