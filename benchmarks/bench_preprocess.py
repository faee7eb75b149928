"""Benchmark: read one simulated hour (100 Hz IMU) and preprocess it with ``build_stream``
(issue 3's budget: at most 5 s for import and preprocessing of one hour), plus the
record-by-record cost of the online mode's ``StreamingPreprocessor``.

Run by hand: ``.venv/bin/python benchmarks/bench_preprocess.py [--minutes 60]``. The run is
simulated (seeded) and written to a temporary file first; only reading and preprocessing are
timed (best of ``--repeat``). The file holds what a tractor logs (the sensor topics, the
steering angle and the RTK reference); the simulator's ``/sim/truth`` (100 Hz) is left out,
as a field log has none (``--with-truth`` keeps it, to see what it costs the reader).
The machine is shared: the load average is printed beside the figures.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from agrinav.preprocess import StreamingPreprocessor, build_stream
from agrinav.runformat import iter_columns, read_run, write_run
from agrinav.sim.run import simulate

BUDGET_S = 5.0
SENSOR_TOPICS = ("/imu", "/gps/fix", "/gps/velocity", "/vehicle/wheel_speed",
                 "/vehicle/radar_speed", "/vehicle/hitch_angle")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="run length, min (60)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (3)")
    ap.add_argument("--stream-s", type=float, default=60.0,
                    help="seconds of the run fed to StreamingPreprocessor (60)")
    ap.add_argument("--with-truth", action="store_true", help="keep /sim/truth in the file")
    args = ap.parse_args()
    dur = args.minutes * 60.0
    sim = simulate("parallel-ii", dur, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hour.mcap"
        keep = [c for k, c in sim.topics.items() if args.with_truth or k != "/sim/truth"]
        write_run(path, keep, sim.vehicle, sim.metadata)
        size_mb = path.stat().st_size / 1e6
        del sim
        best_read = best_build = best_all = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            run = read_run(path, SENSOR_TOPICS)
            t1 = time.perf_counter()
            stream = build_stream(run)
            t2 = time.perf_counter()
            best_read = min(best_read, t1 - t0)
            best_build = min(best_build, t2 - t1)
            best_all = min(best_all, t2 - t0)
        n_imu = len(stream.imu)
        n_msgs = sum(len(c) for c in run.topics.values())
        print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print(f"run: {args.minutes:g} min simulated, {n_imu} IMU samples, {n_msgs} sensor "
              f"messages, {size_mb:.1f} MB MCAP")
        print(f"read_run (sensor topics):  {best_read:6.2f} s")
        print(f"build_stream:              {best_build:6.2f} s "
              f"({best_build / n_imu * 1e6:.2f} us per IMU sample)")
        scale = 60.0 / args.minutes
        print(f"read + preprocess:         {best_all:6.2f} s "
              f"-> {best_all * scale:.2f} s per hour, budget {BUDGET_S:g} s "
              f"({best_all * scale / BUDGET_S:.2f} of budget, "
              f"{dur / best_all:.0f}x real time)")
        # the online path, record by record
        cut = stream.t0_ns + int(args.stream_s * 1e9)
        short = {k: c.select(c.t_ns < cut) for k, c in run.topics.items()}
        msgs = list(iter_columns(short))
        sp = StreamingPreprocessor(run.vehicle, stream.receiver, stream.crs, stream.t0_ns,
                                   imu_rate_hz=100.0)
        t0 = time.perf_counter()
        n_out = 0
        for m in msgs:
            n_out += len(sp.push(m.topic, m.t_ns, m.fields))
        el = time.perf_counter() - t0
        print(f"StreamingPreprocessor:     {el / len(msgs) * 1e6:6.1f} us per message "
              f"({len(msgs)} messages, {n_out} records; {args.stream_s / el:.0f}x real time)")


if __name__ == "__main__":
    main()
