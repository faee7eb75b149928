"""The GPS velocity moved from the antenna to the tractor origin before its update, and the
magnetometer held off while the GPS course is in use."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agrinav.backend import StreamSetup
from agrinav_ekf import EkfBackend, EkfConfig, EkfStreaming
from agrinav_ekf.filter import antenna_lever_level_m, gps_velocity_at_origin


def test_turn_velocity_of_the_antenna_is_removed():
    """Turning left at 0.3 rad/s at 2 m/s, the antenna 1 m ahead of the rear axle and 0.2 m
    to the left moves at (2 - 0.3 * 0.2, 0.3 * 1.0) in the tractor's axes: 8.5 deg off
    the heading. Moved to the origin it is the heading and the forward speed again."""
    psi, omega, v = 0.8, 0.3, 2.0
    lever = np.array([1.0, 0.2])
    body = np.array([v - omega * lever[1], omega * lever[0]])
    c, s = math.cos(psi), math.sin(psi)
    antenna = np.array([c * body[0] - s * body[1], s * body[0] + c * body[1]])
    assert abs(math.atan2(antenna[1], antenna[0]) - psi) > math.radians(8.0)
    vel, speed, course = gps_velocity_at_origin(antenna, omega, psi, lever)
    np.testing.assert_allclose(vel, [v * c, v * s], atol=1e-12)
    assert abs(speed - v) < 1e-12
    assert abs(course - psi) < 1e-12
    # reversing: the origin's velocity points behind the heading, the course follows it
    back = gps_velocity_at_origin(np.array([-v * c, -v * s]), 0.0, psi, lever)
    assert abs(abs(back[2] - psi) - math.pi) < 1e-9


def test_lever_arm_in_the_level_frame_follows_roll_and_pitch():
    lever = np.array([1.0, 0.0, 3.0])
    flat = antenna_lever_level_m(lever, np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(flat, [[1.0, 0.0]])
    # rolled right-side-down by 0.1 rad (roll + = left side up): a roof antenna moves right
    rolled = antenna_lever_level_m(lever, np.array([0.1]), np.zeros(1))
    assert rolled[0, 1] < -0.25
    pitched = antenna_lever_level_m(lever, np.zeros(1), np.array([0.1]))
    assert pitched[0, 0] > 1.2


def test_simulated_course_in_turns_matches_the_heading_once_moved_to_the_origin(sim):
    """The simulator's receiver reports the antenna's course; in the random drive's turns
    that is several degrees off the tractor's heading, and the correction (with the IMU's
    yaw rate and the true heading at ``t - delay``) brings it back to the receiver's own
    2 deg course noise."""
    case = sim("random", 300.0, 3)
    st = case.stream
    v = st.gps_vel
    tb = v.t_s - v.delay_s
    _, psi = case.truth_at(tb)
    omega = np.interp(tb, st.imu.t_s, st.imu.yaw_rate_radps)
    lever = antenna_lever_level_m(np.asarray(st.vehicle.gps_antenna_m), np.zeros(1),
                                  np.zeros(1))[0]
    turning = (np.abs(omega) > 0.1) & (v.speed_mps > 1.0)
    assert turning.sum() > 30

    def err(c):
        return (c - psi + np.pi) % (2 * np.pi) - np.pi

    raw = err(v.course_rad)[turning]
    fixed = err(np.array([gps_velocity_at_origin(v.vel_en_mps[i], omega[i], psi[i], lever)[2]
                          for i in range(v.t_s.size)]))[turning]
    raw_sd, fixed_sd = np.rad2deg(np.std(raw)), np.rad2deg(np.std(fixed))
    print(f"course error in turns: {raw_sd:.2f} deg raw, {fixed_sd:.2f} deg at the origin")
    assert raw_sd > 3.5
    assert fixed_sd < 2.6


@pytest.mark.slow
def test_magnetometer_is_held_off_while_the_course_is_used(synth):
    """With a holdoff the magnetometer is used only standing or creeping (start, stops),
    and every heading it did not give is counted; batch and streaming agree on it."""
    stream, _ = synth(300.0, seed=5, mag=True)
    every = EkfBackend()
    every.run(stream)
    cfg = replace(EkfConfig(), mag_course_holdoff_s=5.0)
    held = EkfBackend(config=cfg)
    held.run(stream)
    used_all = every.last_counts.accepted.get("magnetometer", 0)
    used = held.last_counts.accepted.get("magnetometer", 0)
    skipped = held.last_counts.skipped["magnetometer while the GPS course is used"]
    assert used_all > 250
    assert 0 < used < 0.2 * used_all
    assert skipped > 0.7 * used_all
    st = EkfStreaming(StreamSetup.of(stream), cfg)
    for rec in stream.records():
        st.push(rec)
    assert st.counts.skipped["magnetometer while the GPS course is used"] == skipped
