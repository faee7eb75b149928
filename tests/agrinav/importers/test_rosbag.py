"""ROS bags in: ROS 1 and ROS 2 (sqlite3, MCAP) bags written with rosbags' own writers, read
back through ``agrinav import --bag`` within the run format's resolution; a simulated drive
through a bag and ``agrinav compare``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from support.bags import STORAGES, BagBuilder, bag_from_run, write_bag

from agrinav.cli import main
from agrinav.errors import ConfigError, InputError
from agrinav.importers.nmea import parse_nmea_lines
from agrinav.importers.rosbag import (
    IMU,
    NAVSATFIX,
    ODOMETRY,
    SENTENCE,
    TWIST,
    TWIST_COV,
    BagRole,
    parse_topic_map,
    read_bag,
)
from agrinav.online.nmea_out import GgaQuality, OutputFix, nmea_block
from agrinav.runformat import read_run

T0 = 1_747_296_000 * 10**9  # 2025-05-15 08:00:00 UTC


def _bag_name(tmp_path, storage, stem="b"):
    return tmp_path / (f"{stem}.bag" if storage == "ros1" else stem)


def _every_type(b: BagBuilder, n: int = 20) -> dict:
    t = [T0 + k * 100_000_000 for k in range(n)]
    rot = (0.0, 0.0, math.sin(0.25), math.cos(0.25))  # yaw 0.5 rad
    fixes = [OutputFix(tk, 60.1 + k * 1e-6, 24.9, 20.0, 2.0, 45.0, GgaQuality.GPS, 9, 0.9)
             for k, tk in enumerate(t)]
    return {
        "/fix": (NAVSATFIX, [(tk, b.navsatfix(tk, 60.1 + k * 1e-6, 24.9, 20.0 + k,
                                              sigma_enu_m=(1.5, 2.5, 4.0)))
                             for k, tk in enumerate(t)]),
        "/rtk/fix": (NAVSATFIX, [(tk, b.navsatfix(tk, 60.1, 24.9, 21.0, status=2))
                                 for tk in t]),
        "/imu/data": (IMU, [(tk, b.imu(tk, (0.1 * k, -0.2, 9.81), (0.01, 0.02, -0.03 * k), rot))
                            for k, tk in enumerate(t)]),
        "/odom": (ODOMETRY, [(tk, b.odometry(tk, 1.0 + 0.01 * k)) for k, tk in enumerate(t)]),
        "/radar": (TWIST, [(tk, b.twist(tk, (-(1.2 + 0.01 * k), 0, 0))) for k, tk in
                           enumerate(t)]),
        "/fix_velocity": (TWIST_COV, [(tk, b.twist_cov(tk, (1.0, 1.0, 0.0))) for tk in t]),
        "/nmea": (SENTENCE, [(f.t_ns, b.sentence(f.t_ns, line)) for f in fixes
                             for line in nmea_block(f).decode().splitlines()]),
    }


@pytest.mark.parametrize("storage", STORAGES)
def test_every_type_round_trips_through_import(storage, tmp_path):
    b = BagBuilder()
    bag = write_bag(_bag_name(tmp_path, storage), storage, _every_type(b))
    out = tmp_path / "r.mcap"
    rc = main(["import", "--bag", str(bag), "-o", str(out), "--topic", "gps=/fix",
               "--topic", "reference=/rtk/fix", "--topic", "radar=/radar",
               "--topic", "gps-velocity=/fix_velocity", "-q"])
    assert rc == 0
    run = read_run(out)
    t = T0 + np.arange(20) * 100_000_000
    fix = run["/gps/fix"]
    np.testing.assert_array_equal(fix.t_ns, t)  # header stamps, not the receive times
    np.testing.assert_allclose(fix["latitude_deg"], 60.1 + np.arange(20) * 1e-6, atol=1e-9)
    np.testing.assert_allclose(fix["altitude_m"], 20.0 + np.arange(20), atol=1e-3)
    np.testing.assert_allclose(fix["sigma_east_m"], 1.5, atol=1e-3)
    np.testing.assert_allclose(fix["sigma_north_m"], 2.5, atol=1e-3)
    assert set(fix["fix_quality"].tolist()) == {1}
    assert set(run["/reference/fix"]["fix_quality"].tolist()) == {4}  # GBAS: RTK-class
    imu = run["/imu"]
    np.testing.assert_allclose(imu["accel_mps2"][:, 0], 0.1 * np.arange(20), atol=1e-5)
    np.testing.assert_allclose(imu["gyro_radps"][:, 2], -0.03 * np.arange(20), atol=1e-6)
    np.testing.assert_allclose(imu["euler_rad"][:, 2], 0.5, atol=1e-6)
    np.testing.assert_allclose(run["/vehicle/wheel_speed"]["speed_mps"],
                               1.0 + 0.01 * np.arange(20), atol=1e-4)
    np.testing.assert_allclose(run["/vehicle/radar_speed"]["speed_mps"],
                               1.2 + 0.01 * np.arange(20), atol=1e-4)  # unsigned
    vel = run["/gps/velocity"]
    np.testing.assert_allclose(vel["speed_mps"], math.sqrt(2.0), atol=1e-4)
    np.testing.assert_allclose(vel["course_deg"], 45.0, atol=1e-3)
    doc = json.loads(run.metadata["agrinav.import"]["json"])
    assert doc["sources"]["bag gps"].endswith(":/fix")
    assert any("/nmea" in n["note"] and "not used" in n["note"] for n in doc["notes"])


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_nmea_sentences_become_the_gps(storage, tmp_path):
    b = BagBuilder()
    msgs = {k: v for k, v in _every_type(b).items() if k in ("/nmea", "/imu/data")}
    bag = write_bag(_bag_name(tmp_path, storage), storage, msgs)
    got = read_bag(bag)
    assert got.roles == {BagRole.GPS: "/nmea", BagRole.IMU: "/imu/data"}
    fix = next(c for c in got.columns if c.topic == "/gps/fix")
    vel = next(c for c in got.columns if c.topic == "/gps/velocity")
    assert len(fix) == len(vel) == 20
    np.testing.assert_allclose(fix["latitude_deg"], 60.1 + np.arange(20) * 1e-6, atol=2e-9)
    np.testing.assert_allclose(vel["speed_mps"], 2.0, atol=1e-3)


def test_roles_by_type_ambiguity_and_fallback_times(tmp_path):
    b = BagBuilder()
    t = [T0 + k * 200_000_000 for k in range(10)]
    msgs = {
        "/fix": (NAVSATFIX, [(tk, b.navsatfix(tk, 60.0, 25.0, 10.0, status=-1 if k < 3 else 0))
                             for k, tk in enumerate(t)]),
        "/fix2": (NAVSATFIX, [(tk, b.navsatfix(tk, 60.0, 25.0, 10.0)) for tk in t]),
        "/imu": (IMU, [(tk, b.imu(0 if k % 2 else tk, (0, 0, 9.8), (0, 0, 0)))
                       for k, tk in enumerate(t)]),
        "/odom": (ODOMETRY, [(tk, b.odometry(tk, 1.0)) for tk in t]),
        "/cmd_vel": (TWIST, [(tk, b.twist(tk, (1, 0, 0))) for tk in t]),
    }
    bag = write_bag(tmp_path / "a.bag", "ros1", msgs, recv_delay_ns=7_000_000)
    got = read_bag(bag)
    assert got.roles == {BagRole.IMU: "/imu", BagRole.WHEEL: "/odom"}  # two fixes: no gps
    notes = got.report.notes
    assert any("gps not chosen" in n and "/fix, /fix2" in n for n in notes)
    assert any("/cmd_vel" in n and "not used" in n for n in notes)
    # zero header stamps: the bag's receive time, counted
    assert notes["/imu: header stamp zero: the bag's receive time used"] == 5
    imu = next(c for c in got.columns if c.topic == "/imu")
    assert imu.t_ns[1] == T0 + 200_000_000 + 7_000_000 and "euler_rad" not in imu
    got = read_bag(bag, {BagRole.GPS: "/fix"})
    assert got.report.skipped["/fix: no fix (NavSatFix status -1)"] == 3
    assert len(next(c for c in got.columns if c.topic == "/gps/fix")) == 7


def test_bad_topic_options_are_clear(tmp_path, capsys):
    b = BagBuilder()
    bag = write_bag(tmp_path / "s", "sqlite3",
                    {"/odom": (ODOMETRY, [(T0, b.odometry(T0, 1.0))])})
    with pytest.raises(ConfigError, match="no such topic"):
        read_bag(bag, {BagRole.GPS: "/nope"})
    with pytest.raises(ConfigError, match="cannot be the imu input"):
        read_bag(bag, {BagRole.IMU: "/odom"})
    with pytest.raises(InputError, match="unknown role 'lidar'"):
        parse_topic_map(["lidar=/points"])
    assert main(["import", "--bag", str(tmp_path / "missing"), "-o", str(tmp_path / "r.mcap")]
                ) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\nnot really")
    assert main(["import", "--bag", str(junk), "-o", str(tmp_path / "r.mcap")]) == 2
    assert "not a readable ROS bag" in capsys.readouterr().err
    assert not (tmp_path / "r.mcap").exists()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from agrinav.sim import simulate, write_simulation

    d = tmp_path_factory.mktemp("bagsim")
    return write_simulation(d / "parallel-ii.mcap", simulate("parallel-ii", 120.0, seed=2))


def test_a_simulated_drive_through_a_bag_and_compare(sim, tmp_path, capsys):
    run = read_run(sim)
    bag = bag_from_run(tmp_path / "drive", "mcap", run.topics)
    out = tmp_path / "drive.mcap"
    assert main(["import", "--bag", str(bag), "-o", str(out), "--topic", "gps=/fix",
                 "--topic", "reference=/rtk/fix", "--topic", "gps-velocity=/fix_velocity",
                 "--topic", "radar=/radar", "-q"]) == 0
    back = read_run(out)
    for topic in ("/gps/fix", "/reference/fix", "/imu", "/vehicle/wheel_speed"):
        np.testing.assert_array_equal(back[topic].t_ns, run[topic].t_ns)
    np.testing.assert_allclose(back["/imu"]["accel_mps2"], run["/imu"]["accel_mps2"], atol=1e-5)
    assert main(["compare", str(out), "-o", str(tmp_path / "cmp"), "--backends", "gps", "ekf",
                 "--no-figures", "--quiet"]) == 0
    doc = json.loads((tmp_path / "cmp" / "metrics.json").read_text())
    ekf, gps = doc["estimators"]["ekf"], doc["estimators"]["gps"]
    assert ekf["status"] == "ok" and doc["has_reference"]
    assert 0 < ekf["abs_cep95_m"] < gps["abs_cep95_m"]  # fusion helps, as on the run itself


def test_parse_nmea_of_our_sentences_is_the_reference_decoder():
    # the bag's Sentence path uses the NMEA importer itself: one decoder for both
    f = OutputFix(T0, 60.0, 25.0, 5.0, 1.0, 10.0, GgaQuality.GPS, 8, 1.0)
    fix, _, _ = parse_nmea_lines(nmea_block(f).decode().splitlines(), date=None)
    assert len(fix) == 1


def test_implausible_values_are_counted_and_an_emptied_topic_reads(tmp_path):
    # found by the fuzz corpus: bag values take the same plausibility checks as the other
    # importers (issue 14.2), and a topic whose every row is skipped is an empty topic
    b = BagBuilder()
    t = [T0 + k * 100_000_000 for k in range(6)]
    msgs = {
        "/fix": (NAVSATFIX, [(tk, b.navsatfix(tk, 95.0 if k == 1 else 60.1, 24.9, 20.0))
                             for k, tk in enumerate(t)]),
        "/imu": (IMU, [(tk, b.imu(tk, (0.0, 0.0, 1e6 if k == 2 else 9.8), (0, 0, 0)))
                       for k, tk in enumerate(t)]),
        "/odom": (ODOMETRY, [(tk, b.odometry(tk, 1e300)) for tk in t]),
    }
    msgs["/fix"][1].append((5 * 10**9, b.navsatfix(5 * 10**9, 60.1, 24.9, 20.0)))  # 1970
    got = read_bag(write_bag(tmp_path / "p.bag", "ros1", msgs))
    sk = got.report.skipped
    assert sk["latitude beyond +-90 deg"] == 1 and sk["time before 1980 or after 2100"] == 1
    assert sk["acceleration beyond +-16 g"] == 1 and sk["speed beyond 100 m/s"] == 6
    by = {c.topic: c for c in got.columns}
    assert len(by["/gps/fix"]) == 5 and len(by["/imu"]) == 5
    assert len(by["/vehicle/wheel_speed"]) == 0
