"""build_stream on small synthetic runs: blocks, skips and counts, missing sensors, bad input.

The synthetic run is exact kinematics: a tractor origin moving along its own x axis with
speed v(t) and attitude (roll, pitch, yaw)(t), the IMU at a lever arm with a mounting
rotation, specific force and rates computed from the same functions the truth uses.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from agrinav.config import (
    AxisNoiseModel,
    Calibration,
    HitchGeometry,
    MountingCalibration,
    ReceiverModel,
    VehicleConfig,
)
from agrinav.errors import ConfigError, InputError
from agrinav.frames import enu_to_geodetic, geodetic_to_enu, rot_rpy
from agrinav.preprocess import build_stream
from agrinav.runformat import Columns, ReadReport, Run, read_run, write_run
from agrinav.stream import SpeedSource

G = 9.81
T0_NS = 1_700_000_000_000_000_000
CRS = "EPSG:32635"
ORIGIN_EN = np.array([385000.0, 6672000.0, 30.0])


def receiver() -> ReceiverModel:
    ax = AxisNoiseModel(A=np.array([[-0.1]]), B=np.array([0.5]), C=np.array([1.0]))
    return ReceiverModel(name="test", x=ax, y=ax, course_delay_s=1.5)


VEHICLE = VehicleConfig(imu_lever_arm_m=(0.6, 0.3, 2.5), imu_mounting_rpy_rad=(0.03, -0.02, 0.0),
                        gps_antenna_m=(1.0, 0.0, 3.0),
                        hitch=HitchGeometry(pivot_m=(-1.2, 0.0, 0.5), working_distance_m=4.0))


def truth_attitude(t):
    roll = 0.05 * np.sin(0.7 * t) + 0.02 * np.sin(3.1 * t)
    pitch = 0.04 * np.sin(0.45 * t + 0.3) + 0.015 * np.sin(2.3 * t)
    yaw = 0.3 + 0.12 * t + 0.5 * np.sin(0.05 * t)
    return roll, pitch, yaw


def truth_speed(t):
    return 2.5 + 1.2 * np.sin(0.1 * t), 0.12 * np.cos(0.1 * t)


def body_rates(t, h=1e-5):
    """Body rates from the Euler rates (inverse of eq. 9) and their time derivative."""
    def w(tt):
        r, p, _ = truth_attitude(tt)
        dr, dp, dy = [(a - b) / (2 * h) for a, b in zip(truth_attitude(tt + h),
                                                        truth_attitude(tt - h), strict=True)]
        return np.stack([dr - np.sin(p) * dy,
                         np.cos(r) * dp + np.sin(r) * np.cos(p) * dy,
                         -np.sin(r) * dp + np.cos(r) * np.cos(p) * dy], -1)
    return w(t), (w(t + h) - w(t - h)) / (2 * h)


def synthetic(duration_s=120.0, imu_hz=100.0, with_euler=False, vehicle=VEHICLE):
    """Truth and sensor arrays of an exact-kinematics drive."""
    t = np.arange(0.0, duration_s, 1.0 / imu_hz)
    roll, pitch, yaw = truth_attitude(t)
    R = rot_rpy(roll, pitch, yaw)
    v, vdot = truth_speed(t)
    w, wdot = body_rates(t)
    a_body = np.stack([vdot, v * w[:, 2], -v * w[:, 1]], -1)  # origin accel, tractor axes
    r = np.asarray(vehicle.imu_lever_arm_m)
    lever = np.cross(wdot, r) + np.cross(w, np.cross(w, r))
    g_body = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, G]))
    f_body = a_body + lever + g_body
    m = rot_rpy(*vehicle.imu_mounting_rpy_rad)
    f_case = f_body @ m  # v_case = M^T v_t
    w_case = w @ m
    vel = v[:, None] * R[:, :, 0]
    pos = ORIGIN_EN + np.concatenate([[np.zeros(3)], np.cumsum(
        0.5 * (vel[1:] + vel[:-1]) / imu_hz, axis=0)])
    acc_enu = np.einsum("nij,nj->ni", R, a_body)
    r_case = R @ m  # case attitude vs global
    euler_case = np.stack([np.arctan2(r_case[:, 2, 1], r_case[:, 2, 2]),
                           -np.arcsin(r_case[:, 2, 0]),
                           np.arctan2(r_case[:, 1, 0], r_case[:, 0, 0])], -1)
    return dict(t=t, roll=roll, pitch=pitch, yaw=yaw, v=v, w=w, pos=pos, vel=vel,
                acc_enu=acc_enu, f_case=f_case, w_case=w_case,
                euler_case=euler_case if with_euler else None)


def make_run(tr, gps=True, speeds=True, imu=True, hitch=True, metadata=None,
             vehicle=VEHICLE) -> Run:
    t_ns = T0_NS + np.round(tr["t"] * 1e9).astype(np.int64)
    topics = {}
    if imu:
        topics["/imu"] = Columns.from_arrays("/imu", t_ns, accel_mps2=tr["f_case"],
                                             gyro_radps=tr["w_case"], euler_rad=tr["euler_case"])
    if gps:
        k = slice(0, None, 20)  # 5 Hz
        ant = tr["pos"][k] + np.einsum("nij,j->ni", rot_rpy(tr["roll"][k], tr["pitch"][k],
                                                              tr["yaw"][k]),
                                       np.asarray(vehicle.gps_antenna_m))
        geo = enu_to_geodetic(ant, CRS)
        n = geo.shape[0]
        topics["/gps/fix"] = Columns.from_arrays(
            "/gps/fix", t_ns[k], latitude_deg=geo[:, 0], longitude_deg=geo[:, 1],
            altitude_m=geo[:, 2], hdop=np.full(n, 1.1), vdop=np.full(n, 1.6),
            fix_quality=np.ones(n, dtype=np.int64), satellites=np.full(n, 8))
        spd = np.hypot(tr["vel"][k, 0], tr["vel"][k, 1])
        course = (90.0 - np.rad2deg(np.arctan2(tr["vel"][k, 1], tr["vel"][k, 0]))) % 360
        topics["/gps/velocity"] = Columns.from_arrays("/gps/velocity", t_ns[k],
                                                      speed_mps=spd, course_deg=course)
    if speeds:
        k = slice(0, None, 10)  # 10 Hz
        topics["/vehicle/wheel_speed"] = Columns.from_arrays(
            "/vehicle/wheel_speed", t_ns[k], speed_mps=tr["v"][k] * 1.03)
        topics["/vehicle/radar_speed"] = Columns.from_arrays(
            "/vehicle/radar_speed", t_ns[k], speed_mps=np.abs(tr["v"][k]))
    if hitch:
        k = slice(0, None, 10)
        topics["/vehicle/hitch_angle"] = Columns.from_arrays(
            "/vehicle/hitch_angle", t_ns[k], angle_rad=0.1 * np.sin(0.05 * tr["t"][k]))
    return Run("synthetic.mcap", vehicle, topics, metadata or {}, ReadReport())


@pytest.fixture(scope="module")
def drive():
    return synthetic()


def test_blocks_present_and_in_frame(drive):
    s = build_stream(make_run(drive), crs=CRS, receiver=receiver())
    assert s.crs == CRS and s.t0_ns == T0_NS
    assert len(s.imu) == drive["t"].size and len(s.gps_pos) == drive["t"][::20].size
    ant = drive["pos"][::20] + np.einsum(
        "nij,j->ni", rot_rpy(drive["roll"][::20], drive["pitch"][::20], drive["yaw"][::20]),
        np.asarray(VEHICLE.gps_antenna_m))
    np.testing.assert_allclose(s.gps_pos.pos_enu_m, ant, atol=1e-6)
    np.testing.assert_allclose(s.gps_pos.age_s, 0.0)
    np.testing.assert_allclose(s.gps_vel.t_s, drive["t"][::20], atol=1e-9)
    assert s.gps_vel.delay_s == 1.5  # the receiver's, no calibration
    np.testing.assert_allclose(s.gps_vel.vel_en_mps, drive["vel"][::20, :2], atol=1e-9)
    assert s.wheel.source is SpeedSource.WHEEL and s.radar.source is SpeedSource.RADAR
    assert s.hitch is not None and len(s.hitch) == drive["t"][::10].size
    assert s.mag_heading is None


def test_default_crs_is_utm_of_first_fix(drive):
    s = build_stream(make_run(drive), receiver=receiver())
    assert s.crs == "EPSG:32635"
    y = build_stream(make_run(drive), crs="EPSG:2393", receiver=receiver())
    geo = enu_to_geodetic(s.gps_pos.pos_enu_m[:3], "EPSG:32635")
    np.testing.assert_allclose(y.gps_pos.pos_enu_m[:3],
                               geodetic_to_enu(geo[:, 0], geo[:, 1], geo[:, 2], "EPSG:2393"),
                               atol=1e-6)
    with pytest.raises(InputError, match="unknown CRS"):
        build_stream(make_run(drive), crs="EPSG:999999", receiver=receiver())


def test_gps_only_run_builds(drive):
    s = build_stream(make_run(drive, speeds=False, imu=False, hitch=False), receiver=receiver())
    assert s.imu is None and s.wheel is None and s.radar is None and s.hitch is None
    assert len(s.gps_pos) > 0 and len(s.gps_vel) > 0
    assert s.report.counts[("imu", "sensor absent: block is None")] == 1
    assert len(list(s.records())) == len(s.gps_pos) + len(s.gps_vel)


def test_imu_gps_without_speeds_builds(drive):
    s = build_stream(make_run(drive, speeds=False), receiver=receiver())
    assert s.imu is not None and s.wheel is None and s.radar is None
    # the attitude filter then leans on the GPS speed for its acceleration compensation
    err = np.abs(s.imu.roll_rad - drive["roll"])[2000:]
    assert np.percentile(err, 95) < np.deg2rad(1.5)


def test_no_gps_is_an_input_error(drive):
    with pytest.raises(InputError, match="no GPS fixes"):
        build_stream(make_run(drive, gps=False), receiver=receiver())


def test_all_fixes_invalid_is_an_input_error(drive):
    run = make_run(drive)
    fix = run.topics["/gps/fix"]
    data = dict(fix.data, fix_quality=np.zeros(len(fix), dtype=np.int64))
    topics = dict(run.topics, **{"/gps/fix": Columns("/gps/fix", fix.t_ns, data)})
    with pytest.raises(InputError, match="none of the"):
        build_stream(Run(run.path, run.vehicle, topics, {}, ReadReport()), receiver=receiver())


def test_bad_rows_skipped_and_counted(drive):
    run = make_run(drive)
    fix = run.topics["/gps/fix"]
    q = fix.data["fix_quality"].copy()
    q[[3, 4]] = 0
    q[5] = -1
    lat = fix.data["latitude_deg"].copy()
    lat[7] = np.nan
    t_fix = fix.t_ns.copy()
    t_fix[9] = t_fix[8]  # duplicated time
    imu = run.topics["/imu"]
    acc = imu.data["accel_mps2"].copy()
    acc[[10, 11, 12]] = np.inf
    wheel = run.topics["/vehicle/wheel_speed"]
    t_w = wheel.t_ns.copy()
    t_w[20] = t_w[18]  # going backwards
    topics = dict(run.topics)
    topics["/gps/fix"] = Columns("/gps/fix", t_fix, dict(fix.data, fix_quality=q,
                                                         latitude_deg=lat))
    topics["/imu"] = Columns("/imu", imu.t_ns, dict(imu.data, accel_mps2=acc))
    topics["/vehicle/wheel_speed"] = Columns("/vehicle/wheel_speed", t_w, dict(wheel.data))
    rep = ReadReport(skipped={("/imu", "'gyro_radps' missing or not finite"): 4})
    s = build_stream(Run(run.path, run.vehicle, topics, {}, rep), receiver=receiver())
    c = s.report.counts
    assert c[("gps fix", "skipped: fix quality 0 (no fix)")] == 2
    assert c[("gps fix", "fix quality unknown, taken as 1 (GPS)")] == 1
    assert c[("/gps/fix", "skipped: 'latitude_deg' not finite")] == 1
    assert c[("/gps/fix", "skipped: time going backwards or duplicated")] == 1
    assert c[("/imu", "skipped: 'accel_mps2' not finite")] == 3
    assert c[("/vehicle/wheel_speed", "skipped: time going backwards or duplicated")] == 1
    assert c[("/imu", "skipped when read: 'gyro_radps' missing or not finite")] == 4
    assert len(s.gps_pos) == len(fix) - 4 and len(s.imu) == len(imu) - 3
    assert np.all(np.diff(s.gps_pos.t_s) > 0) and np.all(np.isfinite(s.imu.accel_level_mps2))
    assert 1 in s.gps_pos.fix_quality and 0 not in s.gps_pos.fix_quality
    assert any("gps fix" in line for line in s.report.lines())


def test_repeated_position_ages():
    from agrinav.preprocess.gps import fix_age_s

    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    p = np.array([[1, 1], [2, 2], [2, 2], [2, 2], [3, 2], [3, 2]], dtype=float)
    np.testing.assert_allclose(fix_age_s(t, p), [0, 0, 1, 2, 0, 1])


def test_calibration_from_metadata_and_mounting(drive):
    cal = Calibration(mounting=MountingCalibration(roll_rad=0.03, pitch_rad=-0.02))
    veh = VehicleConfig(imu_lever_arm_m=VEHICLE.imu_lever_arm_m,
                        imu_mounting_rpy_rad=(0.0, 0.0, 0.0), hitch=VEHICLE.hitch)
    # the sensors are mounted as VEHICLE says; the run's vehicle file does not know it
    meta = {"agrinav.calibration": {"json": json.dumps(cal.to_dict())}}
    good = build_stream(make_run(drive, metadata=meta, vehicle=veh), receiver=receiver())
    bad = build_stream(make_run(drive, vehicle=veh), receiver=receiver())
    e_good = np.abs(good.imu.pitch_rad - drive["pitch"])[3000:]
    e_bad = np.abs(bad.imu.pitch_rad - drive["pitch"])[3000:]
    assert np.median(e_good) < 0.004 < np.median(e_bad)
    broken = {"agrinav.calibration": {"json": "{not json"}}
    with pytest.raises(ConfigError, match="agrinav.calibration"):
        build_stream(make_run(drive, metadata=broken), receiver=receiver())


def test_magnetometer_without_calibration_is_noted(drive):
    run = make_run(drive)
    imu = run.topics["/imu"]
    mag = np.tile([0.2, 0.0, -0.45], (len(imu), 1))
    topics = dict(run.topics, **{"/imu": Columns("/imu", imu.t_ns, dict(imu.data, mag=mag))})
    s = build_stream(Run(run.path, run.vehicle, topics, {}, ReadReport()), receiver=receiver())
    assert s.mag_heading is None
    assert s.report.counts[("magnetometer",
                            "magnetometer not calibrated: no magnetometer heading")] == 1


def test_round_trip_through_a_run_file(drive, tmp_path):
    run = make_run(drive, hitch=False)
    path = tmp_path / "r.mcap"
    write_run(path, list(run.topics.values()), VEHICLE, {})
    s = build_stream(read_run(path), receiver=receiver())
    mem = build_stream(run, receiver=receiver())
    np.testing.assert_allclose(s.gps_pos.pos_enu_m, mem.gps_pos.pos_enu_m, atol=2e-3)
    np.testing.assert_allclose(s.imu.roll_rad, mem.imu.roll_rad, atol=1e-4)


def test_calibrated_magnetometer_heading_and_disturbance(drive):
    from agrinav.config import MagCalibration

    run = make_run(drive)
    imu = run.topics["/imu"]
    earth_enu = np.array([0.0, 15.0, -50.0])  # uT: North and down
    r = rot_rpy(drive["roll"], drive["pitch"], drive["yaw"])
    m_t = np.einsum("nji,j->ni", r, earth_enu)
    mag = m_t @ rot_rpy(*VEHICLE.imu_mounting_rpy_rad)  # case axes
    bad = slice(6000, 6200)  # two seconds next to a power line: 40 % stronger field
    mag[bad] *= 1.4
    topics = dict(run.topics, **{"/imu": Columns("/imu", imu.t_ns, dict(imu.data, mag=mag))})
    cal = Calibration(magnetometer=MagCalibration(course_delay_s=0.7))
    s = build_stream(Run(run.path, run.vehicle, topics, {}, ReadReport()), calibration=cal,
                     receiver=receiver())
    h = s.mag_heading
    assert h is not None and len(h) == len(imu)
    assert s.gps_vel.delay_s == 0.7  # the calibration's delay wins over the receiver's
    assert not h.valid[bad].any() and h.valid[:6000].all() and h.valid[6300:].all()
    assert s.report.counts[("magnetometer", "flagged: field magnitude disturbed (valid=False)")
                           ] == 200
    err = np.rad2deg(np.angle(np.exp(1j * (h.heading_rad - drive["yaw"]))))[h.valid][2000:]
    assert np.percentile(np.abs(err), 95) < 1.5  # tilt compensation with the filter's attitude


def test_eq4_5_gps_velocity_components_by_hand():
    from agrinav.preprocess.gps import velocity_components

    psi, v = velocity_components(np.array([2.0, 2.0, 2.0, 0.0]),
                                 np.array([90.0, 0.0, 225.0, 10.0]))
    np.testing.assert_allclose(psi, [0.0, np.pi / 2, np.deg2rad(-135.0), np.deg2rad(80.0)],
                               atol=1e-12)
    np.testing.assert_allclose(v, [[2.0, 0.0], [0.0, 2.0], [-np.sqrt(2), -np.sqrt(2)],
                                   [0.0, 0.0]], atol=1e-12)


def test_negative_gps_speed_skipped():
    from agrinav.preprocess.gps import gps_velocity_block
    from agrinav.preprocess.tally import Tally

    tally = Tally()
    b = gps_velocity_block(np.array([0, 10**9, 2 * 10**9]),
                           {"speed_mps": np.array([1.0, -0.5, np.nan]),
                            "course_deg": np.array([0.0, 0.0, 0.0])}, 0, 2.0, tally)
    assert len(b) == 1 and b.delay_s == 2.0
    assert tally.counts[("gps velocity", "skipped: negative speed over ground")] == 1
    assert tally.counts[("gps velocity", "skipped: non-finite speed or course")] == 1


def test_a_memo_reuses_the_imu_block_only_for_equal_inputs(drive):
    """A second build sharing a BuildMemo takes the first build's IMU block (the same
    object, its tally entries replayed) when the block's inputs are equal, as with another
    GPS course delay while the wheels give the speed; the stream is the one a fresh build
    gives. Changed inputs (the mounting; the delay when GPS gives the speed) recompute it."""
    from support.identical import assert_identical

    from agrinav.config import MagCalibration
    from agrinav.preprocess.build import BuildMemo

    delayed = Calibration(magnetometer=MagCalibration(course_delay_s=0.7))
    tilted = Calibration(mounting=MountingCalibration(roll_rad=0.01, pitch_rad=0.0))
    for speeds in (True, False):
        run = make_run(drive, speeds=speeds)
        memo = BuildMemo()
        first = build_stream(run, receiver=receiver(), memo=memo)
        again = build_stream(run, receiver=receiver(), memo=memo, calibration=delayed)
        assert again.gps_vel.delay_s == 0.7 != first.gps_vel.delay_s
        assert (again.imu is first.imu) is speeds
        assert_identical(again, build_stream(run, receiver=receiver(), calibration=delayed),
                         "memo build")
        other = build_stream(run, receiver=receiver(), memo=memo, calibration=tilted)
        assert other.imu is not first.imu and other.imu is not again.imu
        assert_identical(other, build_stream(run, receiver=receiver(), calibration=tilted),
                         "recomputed")
