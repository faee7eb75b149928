"""Helpers for the online-mode tests (no tests here): a synthetic run, a test-double
estimator pipeline, loopback helpers. Run as a script it is ``agrinav`` with the double in
place of the fusion pipeline, for tests that signal a child process."""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agrinav.backend import StreamSetup
from agrinav.frames import enu_to_geodetic, geodetic_to_enu
from agrinav.runformat import Columns, write_run
from agrinav.trajectory import BackendEvent, Estimate

T0_NS = 1_765_620_000_000_000_000  # 2025-12-13 10:00:00 UTC
LAT0, LON0 = 60.45, 22.30
CRS = "EPSG:32634"


def truth_enu(t_s: np.ndarray) -> np.ndarray:
    """The synthetic tractor: 2 m/s due East from the origin point, m."""
    p0 = geodetic_to_enu(LAT0, LON0, 20.0, CRS)
    t = np.asarray(t_s, dtype=float)
    return np.stack([p0[0] + 2.0 * t, np.full_like(t, p0[1]), np.full_like(t, 20.0)], -1)


def make_run(path: Path, duration_s: float = 10.0, outage: tuple[float, float] | None = None,
             imu_hz: float = 100.0, hitch: bool = False) -> Path:
    """A small run: 100 Hz IMU, 1 Hz GPS fix/velocity (none inside ``outage``, s), 10 Hz
    wheel speed, optional hitch angle; the tractor drives East at 2 m/s."""
    t_imu = np.arange(0.0, duration_s, 1.0 / imu_hz)
    n = t_imu.size
    rng = np.random.default_rng(7)
    accel = np.tile([0.0, 0.0, 9.81], (n, 1)) + 0.01 * rng.standard_normal((n, 3))
    gyro = 0.001 * rng.standard_normal((n, 3))
    t_gps = np.arange(0.0, duration_s, 1.0)
    if outage is not None:
        t_gps = t_gps[(t_gps < outage[0]) | (t_gps >= outage[1])]
    geo = enu_to_geodetic(truth_enu(t_gps), CRS)
    m = t_gps.size
    t_wheel = np.arange(0.0, duration_s, 0.1)
    ns = lambda t: T0_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731
    topics = [
        Columns.from_arrays("/imu", ns(t_imu), accel_mps2=accel, gyro_radps=gyro),
        Columns.from_arrays("/gps/fix", ns(t_gps), latitude_deg=geo[:, 0],
                            longitude_deg=geo[:, 1], altitude_m=geo[:, 2],
                            hdop=np.full(m, 0.9), vdop=np.full(m, 1.4),
                            fix_quality=np.ones(m, dtype=np.int64),
                            satellites=np.full(m, 9, dtype=np.int64)),
        Columns.from_arrays("/gps/velocity", ns(t_gps), speed_mps=np.full(m, 2.0),
                            course_deg=np.full(m, 90.0)),
        Columns.from_arrays("/vehicle/wheel_speed", ns(t_wheel),
                            speed_mps=np.full(t_wheel.size, 2.0)),
    ]
    if hitch:
        topics.append(Columns.from_arrays("/vehicle/hitch_angle", ns(t_wheel),
                                          angle_rad=np.full(t_wheel.size, 0.1)))
    return write_run(path, topics)


class FollowerPipeline:
    """Test double for the fusion pipeline: an estimate per IMU sample at the last GPS
    position advanced by the last GPS velocity; dead reckoning when the last fix is more
    than 1.5 s old."""

    name = "double"

    def __init__(self, setup: StreamSetup, config: object = None) -> None:
        self.setup = setup
        self.pos: np.ndarray | None = None
        self.t_fix = -math.inf
        self.vel = np.zeros(3)
        self.pushed: list[tuple[str, int]] = []
        self.events: list[BackendEvent] = []  # a subclass appends what it wants reported
        self._events_seen = 0

    def push(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> list[Estimate]:
        self.pushed.append((topic, t_ns))
        t_s = (t_ns - self.setup.t0_ns) * 1e-9
        if topic == "/gps/fix":
            self.pos = geodetic_to_enu(fields["latitude_deg"], fields["longitude_deg"],
                                       fields["altitude_m"], self.setup.crs)
            self.t_fix = t_s
        elif topic == "/gps/velocity":
            c = math.radians(fields["course_deg"])
            self.vel = np.array([math.sin(c), math.cos(c), 0.0]) * fields["speed_mps"]
        elif topic == "/imu" and self.pos is not None:
            pos = self.pos + self.vel * (t_s - self.t_fix)
            heading = math.atan2(self.vel[1], self.vel[0])
            return [Estimate(t_s, pos, self.vel.copy(), heading, np.array([0.5, 0.5]),
                             dead_reckoning=t_s - self.t_fix > 1.5)]
        return []


    def new_events(self) -> list[BackendEvent]:
        fresh = self.events[self._events_seen:]
        self._events_seen = len(self.events)
        return fresh


def follower_factory(setup: StreamSetup, config: object) -> FollowerPipeline:
    return FollowerPipeline(setup, config)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def udp_listener() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    return s, int(s.getsockname()[1])


def collect_udp(sock: socket.socket, until: Any, timeout_s: float = 10.0) -> list[str]:
    """NMEA lines received on ``sock`` until ``until()`` is true (then 0.3 s more)."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    done_at = None
    while time.monotonic() < deadline:
        try:
            lines += sock.recv(65535).decode("ascii").splitlines()
        except TimeoutError:
            pass
        if done_at is None and until():
            done_at = time.monotonic()
        if done_at is not None and time.monotonic() - done_at > 0.3:
            break
    return lines


if __name__ == "__main__":
    # ``python online_helpers.py online ...``: the real CLI with the double pipeline.
    from agrinav import cli
    from agrinav.online import service

    service.fusion_pipeline = follower_factory
    sys.exit(cli.main(sys.argv[1:]))
