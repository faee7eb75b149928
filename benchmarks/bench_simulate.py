"""Benchmark: simulate one hour of parallel-ii (100 Hz IMU), write it, load it back.

Targets (issue 2): simulating the hour <= 20 s, the file <= 40 MB, loading it <= 3 s.
Prints the figures and the ratio measured / target (<= 1 meets the target). Run by hand:
``.venv/bin/python benchmarks/bench_simulate.py [--duration S]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from agrinav.runformat import read_run
from agrinav.sim import simulate, write_simulation

SENSOR_TOPICS = ("/imu", "/gps/fix", "/gps/velocity", "/vehicle/wheel_speed",
                 "/vehicle/radar_speed", "/vehicle/steering_angle", "/vehicle/hitch_angle",
                 "/reference/fix")


def _row(name: str, value: float, unit: str, target: float | None = None) -> None:
    ratio = f"  ratio {value / target:5.2f} (target <= {target:g} {unit})" if target else ""
    print(f"{name:38s} {value:8.2f} {unit}{ratio}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated s (default 3600)")
    args = ap.parse_args()
    scale = args.duration / 3600.0
    print(f"parallel-ii, {args.duration:g} s simulated, 100 Hz IMU; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hour.mcap"
        t0 = time.perf_counter()
        sim = simulate("parallel-ii", args.duration, seed=1)
        t1 = time.perf_counter()
        write_simulation(path, sim)
        t2 = time.perf_counter()
        size_mb = path.stat().st_size / 1e6
        n_msgs = sum(sim.message_counts().values())
        del sim
        # Best of three reads (the machine is shared; each figure is also printed).
        reads_all, reads_sensors = [], []
        for _ in range(3):
            t3 = time.perf_counter()
            run = read_run(path)
            reads_all.append(time.perf_counter() - t3)
            assert len(run["/imu"]) == int(args.duration * 100) + 1
            del run
            t5 = time.perf_counter()
            read_run(path, SENSOR_TOPICS)
            reads_sensors.append(time.perf_counter() - t5)
        print("read_run all topics, each:   " + ", ".join(f"{x:.2f} s" for x in reads_all))
        print("read_run sensor topics, each: " + ", ".join(f"{x:.2f} s" for x in reads_sensors))
    _row("simulate (in memory)", t1 - t0, "s")
    _row("write MCAP", t2 - t1, "s")
    _row("simulate + write", t2 - t0, "s", 20.0 * scale)
    _row("file size", size_mb, "MB", 40.0 * scale)
    _row("messages", n_msgs / 1e6, "M")
    _row("read_run, all topics (best of 3)", min(reads_all), "s", 3.0 * scale)
    _row("read_run, sensor topics only (best of 3)", min(reads_sensors), "s", 3.0 * scale)


if __name__ == "__main__":
    main()
