"""The online service with a test-double estimator: time order, output rate, GGA quality 6
through a GPS outage, implement point, TCP clients, dropouts and recovery, status line."""

from __future__ import annotations

import datetime
import io
import json
import math
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from support import online_helpers as helpers
from support.waiting import wait_until

from agrinav.errors import InputError
from agrinav.frames import enu_to_geodetic
from agrinav.importers.nmea import parse_nmea_lines
from agrinav.online.config import OnlineConfig, OutputPoint, online_config
from agrinav.online.outputs import parse_output
from agrinav.online.reorder import Reorderer
from agrinav.online.service import OnlineService, run_online
from agrinav.online.sources import InputMessage, parse_source
from agrinav.trajectory import BackendEvent, EventKind


def _msg(t_ns: int, topic: str = "/imu") -> InputMessage:
    return InputMessage(topic, t_ns, {}, 0, "test")


def test_reorderer_restores_time_order_and_flags_late_messages():
    r = Reorderer(hold_s=0.1)
    out = []
    for t_ms, now in [(0, 0.0), (50, 0.0), (20, 0.0), (120, 0.0), (260, 0.0)]:
        ready, late = r.push(_msg(t_ms * 10**6), now)
        assert not late
        out += ready
    assert [m.t_ns // 10**6 for m in out] == [0, 20, 50, 120]
    ready, late = r.push(_msg(100 * 10**6), 0.0)  # older than what was released
    assert late and ready == []
    assert r.poll(0.05) == [] and [m.t_ns // 10**6 for m in r.poll(0.2)] == [260]


def test_reorderer_without_hold_passes_through():
    r = Reorderer(0.0)
    assert r.push(_msg(5), 0.0) == ([_msg(5)], False)
    assert r.push(_msg(5, "/gps/fix"), 0.0)[1] is False  # same time, other topic: fine
    assert r.push(_msg(4), 0.0) == ([], True)


def _config(run: Path, udp_port: int, **kw) -> OnlineConfig:
    return OnlineConfig(sources=(parse_source(f"replay:{run}"),),
                        outputs=(parse_output(f"udp://127.0.0.1:{udp_port}"),),
                        replay_rate=kw.pop("replay_rate", 0.0), quiet=True,
                        crs=helpers.CRS, **kw)


def _gga_rows(lines: list[str]) -> list[list[str]]:
    return [ln.split("*")[0].split(",") for ln in lines if ln.startswith("$GPGGA")]


def test_replay_to_udp_quality_six_through_a_gps_outage(tmp_path: Path):
    run = helpers.make_run(tmp_path / "r.mcap", duration_s=12.0, outage=(4.0, 8.0))
    sock, port = helpers.udp_listener()
    sent = []
    try:
        svc = OnlineService(_config(run, port), helpers.follower_factory,
                            on_output=lambda f, e: sent.append((f, e))).start()
        lines = helpers.collect_udp(sock, svc.done.is_set)
        summary = svc.close()
    finally:
        sock.close()
    h = summary.health
    assert h.processed == h.received == 1200 + 8 + 8 + 120 and h.dropped == 0 and h.late == 0
    # 10 Hz of estimate time from the first fix to the end: ~12 s * 10
    assert 115 <= len(sent) <= 121 and h.outputs == len(sent)
    gga = _gga_rows(lines)
    assert len(gga) == len(sent)
    t_s = np.array([(f.t_ns - helpers.T0_NS) * 1e-9 for f, _ in sent])
    np.testing.assert_allclose(np.diff(t_s), 0.1, atol=0.011)
    quality = np.array([int(r[6]) for r in gga])
    gap = (t_s > 5.6) & (t_s < 8.0)  # last fix at 3 s; the double says DR after 1.5 s
    assert np.all(quality[gap] == 6) and np.all(quality[t_s < 4.5] == 1)
    assert np.all(quality[t_s > 8.1] == 1)
    # RMC/VTG mode letter agrees: E while estimating
    rmc = [ln for ln in lines if ln.startswith("$GPRMC")]
    assert all(r.split("*")[0].endswith(",E") == (q == 6) for r, q in zip(rmc, quality,
                                                                          strict=True))
    # what went out is what the estimator said, and it decodes to the same positions
    fix, vel, report = parse_nmea_lines(lines)
    assert report.total_skipped == 0 and len(fix) == len(sent)
    est = np.array([e.pos_enu_m for _, e in sent])
    geo = enu_to_geodetic(est, helpers.CRS)
    np.testing.assert_allclose(fix["latitude_deg"], geo[:, 0], atol=1e-8)
    np.testing.assert_allclose(fix["longitude_deg"], geo[:, 1], atol=1e-8)
    np.testing.assert_allclose(vel["course_deg"], 90.0, atol=0.01)
    np.testing.assert_allclose(vel["speed_mps"], 2.0, atol=1e-3)


def test_implement_point_is_the_working_point(tmp_path: Path):
    from agrinav.implement import working_point_enu

    run = helpers.make_run(tmp_path / "r.mcap", duration_s=3.0, hitch=True)
    sent = []
    cfg = _config(run, helpers.free_port(socket.SOCK_DGRAM), point=OutputPoint.IMPLEMENT)
    run_online(cfg, helpers.follower_factory, on_output=lambda f, e: sent.append((f, e)))
    assert len(sent) > 20
    f, e = sent[-1]
    want = working_point_enu(e.pos_enu_m[None], np.array([e.heading_rad]), np.array([0.1]),
                             cfg.vehicle.hitch)[0]
    geo = enu_to_geodetic(want, helpers.CRS)
    assert math.isclose(f.lat_deg, geo[0], abs_tol=1e-9)
    assert math.isclose(f.lon_deg, geo[1], abs_tol=1e-9)
    # the implement trails the tractor (driving East): West of the origin by > 4 m
    dx = (want - e.pos_enu_m)[0]
    assert dx < -4.0


def test_live_json_to_tcp_clients_with_dropout_and_recovery():
    port_in = helpers.free_port(socket.SOCK_DGRAM)
    cfg = OnlineConfig(sources=(parse_source(f"json+udp://127.0.0.1:{port_in}"),),
                       outputs=(parse_output("tcp://127.0.0.1:0"),), reorder_s=0.02,
                       quiet=True, crs=helpers.CRS, stale_after_s=0.4)
    status = io.StringIO()
    svc = OnlineService(cfg, helpers.follower_factory, status_stream=status).start()
    assert svc.outputs.tcp_addresses[0][0] == "127.0.0.1"
    client = socket.create_connection(svc.outputs.tcp_addresses[0], timeout=5)
    client.setblocking(False)
    got = b""
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t_ns = time.time_ns()

    def send(topic, **fields):
        nonlocal t_ns
        t_ns += 10_000_000
        tx.sendto(json.dumps({"topic": topic, "t_ns": t_ns, **fields}).encode(),
                  ("127.0.0.1", port_in))

    def pump(until, imu=True, what="the condition"):
        """Feed a 200 Hz IMU (1 Hz GPS) or nothing, reading the client, until ``until()``."""
        nonlocal got
        deadline = time.monotonic() + 20
        k = 0
        while not until():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            if imu:
                send("/imu", accel_mps2=[0, 0, 9.81], gyro_radps=[0, 0, 0])
                if k % 50 == 0:
                    send("/gps/fix", latitude_deg=helpers.LAT0, longitude_deg=helpers.LON0,
                         altitude_m=20.0, fix_quality=2, satellites=10, hdop=0.8)
                k += 1
            try:
                got += client.recv(65536)
            except BlockingIOError:
                pass
            time.sleep(0.005)

    snap = svc.health.snapshot
    try:
        pump(lambda: snap().output_clients == 1 and got.count(b"GGA") >= 10,
             what="10 GGA at the client")
        assert not snap().sensor("/imu").stale
        # the IMU goes silent: a dropout once it has been for stale_after_s
        pump(lambda: snap().sensor("/imu").stale and snap().gps_outage, imu=False,
             what="the dropout")
        line = svc.health.status_line()
        assert "imu DROPOUT" in line and "GPS OUTAGE" in line
        n_mid = snap().outputs
        # and comes back: no restart needed
        pump(lambda: not snap().sensor("/imu").stale and snap().outputs > n_mid + 3,
             what="the recovery")
        tx.sendto(b"not json\n", ("127.0.0.1", port_in))
        pump(lambda: svc.health.malformed_counts(), imu=False, what="the malformed count")
    finally:
        client.close()
        tx.close()
        summary = svc.close()
    assert summary.health.malformed == {f"json+udp://127.0.0.1:{port_in}: not a JSON object": 1}
    text = got.decode("ascii")
    gga = _gga_rows(text.splitlines())
    assert len(gga) >= 10
    assert {r[6] for r in gga} == {"2"}  # the receiver's DGPS carried through
    fix, _, rep = parse_nmea_lines(text.splitlines(),
                                   date=datetime.datetime.now(datetime.UTC).date())
    np.testing.assert_allclose(fix["latitude_deg"], helpers.LAT0, atol=1e-8)


def test_no_frame_until_the_first_fix_without_crs(tmp_path: Path):
    run = helpers.make_run(tmp_path / "r.mcap", duration_s=3.0)
    made = []

    def factory(setup, config):
        made.append(setup)
        return helpers.FollowerPipeline(setup)

    cfg = OnlineConfig(sources=(parse_source(f"replay:{run}"),), replay_rate=0.0, quiet=True)
    summary = run_online(cfg, factory)
    assert len(made) == 1 and made[0].crs == "EPSG:32634"
    assert made[0].t0_ns == helpers.T0_NS
    assert summary.health.processed == summary.health.received


def test_online_config_rejects_bad_arguments(tmp_path: Path):
    with pytest.raises(InputError, match="unknown scheme"):
        online_config(["foo:bar"])
    with pytest.raises(InputError, match="--nmea-out"):
        online_config([f"replay:{tmp_path}/x.mcap"], ["tcp:/nope"])
    with pytest.raises(InputError, match="backend"):
        online_config(["json+udp://:5600"], backend="kalman")
    with pytest.raises(InputError, match="CRS"):
        online_config(["json+udp://:5600"], crs="EPSG:4326")
    with pytest.raises(InputError, match="rate"):
        OnlineService(OnlineConfig(sources=(parse_source("json+udp://:0"),), rate_hz=0.0))


def test_a_port_in_use_is_an_input_error():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        cfg = OnlineConfig(sources=(parse_source("json+udp://127.0.0.1:0"),),
                           outputs=(parse_output(f"tcp://127.0.0.1:{port}"),), quiet=True)
        with pytest.raises(InputError, match="cannot listen"):
            OnlineService(cfg, helpers.follower_factory).start()


class _Keyframes:
    """Double that estimates at 2 Hz only, and not at all after 2.2 s."""

    name = "keyframes"

    def __init__(self, setup, config=None):
        self.inner = helpers.FollowerPipeline(setup)

    def push(self, topic, t_ns, fields):
        out = self.inner.push(topic, t_ns, fields)
        t_s = (t_ns - self.inner.setup.t0_ns) * 1e-9
        return [e for e in out if round(t_s * 100) % 50 == 0 and t_s < 2.2]

    def new_events(self):
        return self.inner.new_events()


class _ResetsOnce(helpers.FollowerPipeline):
    """Double whose back end reports one reset at its first fix after 2 s."""

    def push(self, topic, t_ns, fields):
        t_s = (t_ns - self.setup.t0_ns) * 1e-9
        if topic == "/gps/fix" and t_s > 2.0 and not self.events:
            self.events.append(BackendEvent(t_s, EventKind.RESET, "left every fix's gate"))
        return super().push(topic, t_ns, fields)


def test_a_back_end_reset_is_told_at_once_and_counted(tmp_path):
    run = helpers.make_run(tmp_path / "r.mcap", duration_s=5.0)
    cfg = _config(run, helpers.free_port(socket.SOCK_DGRAM))
    status = io.StringIO()
    svc = OnlineService(cfg, _ResetsOnce, status_stream=status).start()
    wait_until(svc.done.is_set, timeout_s=60, what="the replay to end")
    summary = svc.close()
    lines = [ln for ln in status.getvalue().splitlines() if "reset" in ln]
    assert lines == ["agrinav online: double: t=3.0 s reset: left every fix's gate"]
    assert summary.health.notes["double: reset events"] == 1


def test_sparse_estimates_are_bridged_at_the_output_rate_for_at_most_a_second(tmp_path):
    run = helpers.make_run(tmp_path / "r.mcap", duration_s=5.0)
    sent = []
    cfg = _config(run, helpers.free_port(socket.SOCK_DGRAM))
    summary = run_online(cfg, _Keyframes, on_output=lambda f, e: sent.append((f, e)))
    t_s = np.round([(f.t_ns - helpers.T0_NS) * 1e-9 for f, _ in sent], 3)
    # 10 Hz from the first estimate (0.5 s: the IMU sample at 0 s precedes the first fix)
    # until 1 s after the last one (2.0 s)
    np.testing.assert_allclose(t_s, np.round(np.arange(0.5, 3.0001, 0.1), 3))
    assert summary.health.extrapolated == len(sent) - 4  # 0.5, 1, 1.5, 2 are estimates
    # a bridged output is the last estimate advanced by its velocity (2 m/s East)
    by_t = dict(zip(t_s, sent, strict=True))
    e10, e13 = by_t[1.0][1], by_t[1.3][1]
    np.testing.assert_allclose(e13.pos_enu_m - e10.pos_enu_m, [0.6, 0.0, 0.0], atol=1e-9)


N_BLOCKS = 3_000


def test_a_client_that_stops_reading_is_dropped_and_never_blocks_the_sender():
    from agrinav.online.health import Health
    from agrinav.online.outputs import NmeaOutputs

    h = Health()
    out = NmeaOutputs([parse_output("tcp://127.0.0.1:0")], h)
    out.start()
    try:
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connecting
        stuck.connect(out.tcp_addresses[0])
        reader = socket.create_connection(out.tcp_addresses[0], timeout=5)
        wait_until(lambda: h.snapshot().output_clients == 2, what="two clients")
        block = b"$GPGGA," + b"1" * 200 + b"*00\r\n"
        got = 0
        reader.setblocking(False)
        for _ in range(N_BLOCKS):  # 640 kB: the stuck client's buffers fill, the sender goes on
            out.send(block, time.perf_counter_ns())
            try:
                got += len(reader.recv(1 << 20))
            except BlockingIOError:
                pass
        # the stuck one is dropped
        wait_until(lambda: h.snapshot().output_clients == 1, what="the stuck client dropped")
        reader.setblocking(True)
        reader.settimeout(2)
        while got < N_BLOCKS * len(block):
            got += len(reader.recv(1 << 20))
        assert got == N_BLOCKS * len(block)  # the reading client got everything
        assert h.snapshot().outputs == N_BLOCKS
    finally:
        out.stop()
        stuck.close()
        reader.close()
