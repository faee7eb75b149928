"""Benchmark: import one hour of logs (1 Hz NMEA + 100 Hz imu.csv + 10 Hz speed.csv) into a
run MCAP, then read it back and preprocess it (issue 3's budget: import + preprocess of one
hour at 100 Hz within 5 s). Run by hand: ``.venv/bin/python benchmarks/bench_import.py``.

The input is synthetic and seeded: a tractor driving a 40 m radius circle at 2 m/s near
60.2 N 24.9 E, with noisy IMU samples and speeds.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from agrinav.importers.csv_bundle import read_imu_csv, read_speed_csv
from agrinav.importers.nmea import KNOT_MPS, nmea_checksum, read_nmea
from agrinav.importers.run_import import import_run
from agrinav.runformat import read_run, write_run

T0_S = 1_715_680_800  # 2024-05-14T10:00:00Z
DURATION_S = 3600
LAT0, LON0 = 60.2, 24.9
RADIUS_M, SPEED_MPS = 40.0, 2.0


def _nmea_lines(rng: np.random.Generator) -> list[str]:
    def s(body: str) -> str:
        return f"${body}*{nmea_checksum(body):02X}"

    def dm(deg: float, width: int) -> str:
        d = int(abs(deg))
        return f"{d:0{width}d}{(abs(deg) - d) * 60:08.5f}"

    out = []
    m_per_deg_lat = 111_320.0
    m_per_deg_lon = m_per_deg_lat * math.cos(math.radians(LAT0))
    for k in range(DURATION_S):
        ang = SPEED_MPS * k / RADIUS_M
        lat = LAT0 + (RADIUS_M * math.sin(ang) + rng.normal(0, 2)) / m_per_deg_lat
        lon = LON0 + (RADIUS_M * (1 - math.cos(ang)) + rng.normal(0, 2)) / m_per_deg_lon
        course = math.degrees(math.atan2(math.sin(ang), math.cos(ang))) % 360
        tod = (T0_S + k) % 86_400
        hh = f"{tod // 3600:02d}{tod // 60 % 60:02d}{tod % 60:02d}.00"
        kn = SPEED_MPS / KNOT_MPS
        out += [
            s(f"GPGGA,{hh},{dm(lat, 2)},N,{dm(lon, 3)},E,1,08,1.1,27.6,M,17.7,M,,"),
            s("GPGSA,A,3,02,05,12,15,18,24,25,29,,,,,2.1,1.1,1.8"),
            s(f"GPRMC,{hh},A,{dm(lat, 2)},N,{dm(lon, 3)},E,{kn:.3f},{course:.2f},140524,,,A"),
            s(f"GPVTG,{course:.2f},T,,M,{kn:.3f},N,{SPEED_MPS * 3.6:.3f},K,A"),
        ]
    return out


def _imu_csv(rng: np.random.Generator) -> str:
    n = DURATION_S * 100
    t = T0_S + np.arange(n) * 0.01
    acc = rng.normal(0, 0.05, (n, 3)) + [0.0, SPEED_MPS**2 / RADIUS_M, 9.81]
    gyr = rng.normal(0, 0.003, (n, 3)) + [0.0, 0.0, SPEED_MPS / RADIUS_M]
    table = np.column_stack([t, acc, gyr])
    header = "t_s,ax_mps2,ay_mps2,az_mps2,gx_radps,gy_radps,gz_radps\n"
    lines = ["%.3f,%.5f,%.5f,%.5f,%.6f,%.6f,%.6f" % tuple(r) for r in table.tolist()]
    return header + "\n".join(lines) + "\n"


def _speed_csv(rng: np.random.Generator) -> str:
    n = DURATION_S * 10
    t = T0_S + np.arange(n) * 0.1
    wheel = SPEED_MPS * 1.05 + rng.normal(0, 0.02, n)
    radar = SPEED_MPS + rng.normal(0, 0.03, n)
    rows = ["%.1f,%.4f,%.4f" % r for r in zip(t.tolist(), wheel.tolist(), radar.tolist(),
                                               strict=True)]
    return "t_s,wheel_mps,radar_mps\n" + "\n".join(rows) + "\n"


def main() -> None:
    rng = np.random.default_rng(20240514)
    with tempfile.TemporaryDirectory(prefix="bench_import.") as tmp:
        d = Path(tmp)
        (d / "gps.nmea").write_text("\n".join(_nmea_lines(rng)) + "\n")
        (d / "imu.csv").write_text(_imu_csv(rng))
        (d / "speed.csv").write_text(_speed_csv(rng))
        sizes = {p.name: p.stat().st_size / 1e6 for p in d.iterdir()}
        # where the import time goes: decoding the text vs writing the MCAP
        t0 = time.perf_counter()
        fix, vel, _ = read_nmea(d / "gps.nmea")
        t_nmea = time.perf_counter() - t0
        t0 = time.perf_counter()
        imu, _ = read_imu_csv(d / "imu.csv")
        t_imu = time.perf_counter() - t0
        t0 = time.perf_counter()
        speeds, _ = read_speed_csv(d / "speed.csv")
        t_speed = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_run(d / "parts.mcap", [fix, vel, imu, *speeds])
        t_write = time.perf_counter() - t0
        out = d / "run.mcap"
        t0 = time.perf_counter()
        summary = import_run(out, gps=d / "gps.nmea", imu=d / "imu.csv",
                             speed=d / "speed.csv")
        t_import = time.perf_counter() - t0
        t0 = time.perf_counter()
        run = read_run(out)
        t_read = time.perf_counter() - t0
        t_pre = math.nan
        try:
            from agrinav.preprocess.build import build_stream
        except ImportError:
            build_stream = None
        if build_stream is not None:
            t0 = time.perf_counter()
            stream = build_stream(run)
            t_pre = time.perf_counter() - t0
            n_imu = len(stream.imu) if getattr(stream, "imu", None) is not None else -1
        print(f"inputs: {', '.join(f'{k} {v:.1f} MB' for k, v in sorted(sizes.items()))}")
        print(f"written: {summary.summary_line()}")
        print(f"run file: {out.stat().st_size / 1e6:.1f} MB")
        print(f"import (decode + write MCAP), 1 h:  {t_import:6.2f} s "
              f"({DURATION_S / t_import:,.0f}x real time)")
        print(f"  of which decode NMEA {t_nmea:.2f} s, imu.csv {t_imu:.2f} s, "
              f"speed.csv {t_speed:.2f} s; write_run {t_write:.2f} s "
              f"({(t_write / (len(imu) + len(fix) + len(vel) + sum(map(len, speeds)))) * 1e6:.1f}"
              " us per message)")
        print(f"read_run of the imported run:       {t_read:6.2f} s")
        if build_stream is not None:
            print(f"build_stream (preprocess, {n_imu} IMU): {t_pre:6.2f} s")
            total = t_import + t_read + t_pre
            print(f"import + read + preprocess:         {total:6.2f} s "
                  f"(budget 5 s: {'within' if total <= 5 else 'OVER'})")


if __name__ == "__main__":
    main()
