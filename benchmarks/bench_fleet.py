"""Benchmark: a fleet of simulated one-hour runs (mixed drives, seeds, outages) through
``agrinav batch`` with 2 workers: total wall time, CPU time per hour of log, and a resumed
run after a SIGKILL half way. By default the batch itself is killed with SIGKILL (the batch
and its workers, as a lost machine) once half of the runs are finished, and the same command
is run again: what it redid, the wall time before the kill and of the resume (together the
fleet's wall time: the work lost is only the runs in flight), CPU per hour of log from the
tasks. ``--whole`` first runs the batch uninterrupted into its own folder (twice the cost).

Run by hand (heavy: the machine is shared):

    nice -n 10 .venv/bin/python benchmarks/bench_fleet.py [--runs 50] [--hours 1]
        [--workers 2] [--backends ...] [--no-figures] [--whole | --no-kill]

The runs are simulated once into ``--cache`` (``agrinav simulate``; parallel-i,
parallel-ii, around-field, random, road in turn, seed = index, a 60 s outage in the middle
of every third run).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DRIVES = ("parallel-i", "parallel-ii", "around-field", "random", "road")


def fleet(cache: Path, n: int, duration_s: float) -> Path:
    """``n`` simulated runs in ``cache/fleet-N-Ds`` (made once)."""
    folder = cache / f"fleet-{n}-{int(duration_s)}s"
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        drive = DRIVES[k % len(DRIVES)]
        path = folder / f"{k:03d}-{drive}.mcap"
        if path.exists():
            continue
        cmd = [sys.executable, "-m", "agrinav.cli", "simulate", drive, "--duration",
               f"{duration_s:g}", "--seed", str(k), "-o", str(path), "--quiet"]
        if k % 3 == 2:
            cmd += ["--outage", f"{duration_s / 2:g}:60"]
        subprocess.run(cmd, check=True, cwd=REPO)
    return folder


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def batch(cmd: list[str]) -> tuple[float, float, dict]:
    """Run a batch to its end: (wall s, CPU s of it and its workers, fleet.json)."""
    c0, t0 = _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    out = Path(cmd[cmd.index("-o") + 1])
    if not (out / "fleet.json").is_file():
        raise SystemExit(f"the batch wrote no report:\n{proc.stderr}")
    return wall, cpu, json.loads((out / "fleet.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--hours", type=float, default=1.0, help="length of each run, h")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backends", default=None, help="comma-separated (default: all)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-kill", action="store_true", help="only the whole batch, no SIGKILL")
    ap.add_argument("--whole", action="store_true",
                    help="also the whole batch uninterrupted first (twice the cost)")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "agrinav-bench"))
    args = ap.parse_args()
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    runs = fleet(Path(args.cache), args.runs, args.hours * 3600.0)
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)

        def cmd(out: Path) -> list[str]:
            c = [sys.executable, "-m", "agrinav.cli", "batch", str(runs), "-o", str(out),
                 "--workers", str(args.workers), "--quiet"]
            if args.backends:
                c += ["--backends", args.backends]
            return c + (["--no-figures"] if args.no_figures else [])

        def totals(doc: dict, wall: float, cpu: float, what: str) -> None:
            t = doc["totals"]
            print(f"\n== {what}: {t['runs']} runs ({t['hours_processed']:.1f} h of log), "
                  f"{args.workers} workers, back ends {', '.join(doc['options']['backends'])}")
            print(f"wall time {wall:.0f} s ({t['hours_processed'] * 3600 / wall:.0f}x real "
                  f"time); CPU {cpu:.0f} s of processes, {t['cpu_s']:.0f} s in the tasks: "
                  f"{t['cpu_s_per_hour_of_log']:.1f} s CPU per hour of log; {t['failed']} "
                  "failed", flush=True)

        whole = None
        if args.whole or args.no_kill:
            wall, cpu, whole = batch(cmd(tmp / "whole"))
            totals(whole, wall, cpu, "the whole batch, uninterrupted")
        if args.no_kill:
            return
        out = tmp / "killed"
        proc = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True, cwd=REPO)
        half = args.runs // 2
        t0 = time.perf_counter()
        while len(list(out.glob("*/result.json"))) < half and proc.poll() is None:
            time.sleep(0.5)  # a benchmark polls; the tests wait on conditions
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        killed_after = time.perf_counter() - t0
        done = sorted(p.parent.name for p in out.glob("*/result.json"))
        wall2, cpu2, doc2 = batch(cmd(out))
        redone = sorted(r["name"] for r in doc2["runs"] if not r["cached"])
        overlap = set(redone) & set(done)
        print(f"\n== SIGKILL after {killed_after:.0f} s with {len(done)} of {args.runs} runs "
              f"finished; the same command again: {len(redone)} runs redone "
              f"({doc2['totals']['reused']} reused, {len(overlap)} finished ones redone) in "
              f"{wall2:.0f} s")
        totals(doc2, killed_after + wall2, cpu2,
               "killed half way and resumed (wall of both parts; process CPU of the resume "
               "alone, the killed workers' is not counted; the tasks' CPU is every run's)")
        if whole is not None:
            same = [r["name"] for r in doc2["runs"]] == [r["name"] for r in whole["runs"]]
            print(f"the resumed report ranks the runs as the whole batch did: {same}")
    print(f"\nload average (1 min) {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
