"""Benchmark: ``agrinav run`` end to end (start-up, read, preprocess, back end, write) on
one simulated hour, today's code and a baseline commit side by side in one run, and the
scale table (wall time and peak memory against run length for every back end).

Run by hand (the machine is shared: ``nice``; the load average is printed):

    nice -n 10 .venv/bin/python benchmarks/bench_end_to_end.py [--baseline REF]
        [--backends ekf,fg] [--scale 600,3600,14400[,43200]] [--scale-backends ...]

The baseline is ``git archive REF`` unpacked in a temporary folder and run with the same
interpreter (``PYTHONPATH``), so both trees see the same installed packages. Each
measurement is one child process running the ``run`` command's handler (what ``agrinav
run`` does after parsing); its stages are timed inside (wall and CPU), with its peak
memory (``ru_maxrss``) and the back end's own growth (RSS sampled every 50 ms while it
runs, above where it started), the process's total wall time outside. The trajectories of
both trees are compared byte for byte (they must be identical). Runs are ``agrinav simulate
parallel-ii`` (1 Hz GPS, 100 Hz IMU, seed 0), simulated once into ``--cache``.
"""

from __future__ import annotations

import argparse
import filecmp
import io
import json
import os
import resource
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from agrinav.sim.run import MAX_DURATION_S

REPO = Path(__file__).resolve().parents[1]
BACKENDS_ALL = ("gps", "ekf", "ekf-tracked", "ekf-nhc", "ekf-smooth", "fg", "fg-batch")
BASELINE = "b62fefd"
"""main just before issue 15's work landed (the reader, preprocessing and writers as they
were, the back ends as they are)."""

DRIVER = r"""
import json, os, resource, sys, threading, time
t_start = time.perf_counter(); c_start = time.process_time()
PAGE = os.sysconf("SC_PAGE_SIZE")
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20
import argparse
from agrinav.commands import run as cmd
import agrinav.pipeline, agrinav.runformat, agrinav.trajectory_io
import agrinav.pipeline.registry as registry
stages = {}
def timed(mod, name, label):
    f = getattr(mod, name)
    def wrapper(*a, **k):
        w, c = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            s = stages.setdefault(label, [0.0, 0.0])
            s[0] += time.perf_counter() - w; s[1] += time.process_time() - c
    setattr(mod, name, wrapper)
timed(agrinav.runformat, "read_run", "read")
timed(agrinav.pipeline, "prepare_stream", "preprocess")
timed(agrinav.trajectory_io, "write_trajectory", "write")
est = registry.batch_backend
def batch_backend(name, lag_s=None):
    b = est(name, lag_s)
    run = b.run
    def timed_run(stream):
        w, c = time.perf_counter(), time.process_time()
        start, peak, stop = rss_mb(), [0.0], threading.Event()
        def sample():  # the back end's own memory: its peak RSS above where it started
            while not stop.wait(0.05):
                peak[0] = max(peak[0], rss_mb())
        th = threading.Thread(target=sample, daemon=True)
        th.start()
        try:
            return run(stream)
        finally:
            stop.set(); th.join()
            stages["backend"] = [time.perf_counter() - w, time.process_time() - c]
            stages["backend_growth_mb"] = max(0.0, max(peak[0], rss_mb()) - start)
    b.run = timed_run
    return b
registry.batch_backend = batch_backend
p = argparse.ArgumentParser(); sub = p.add_subparsers(dest="command"); cmd.register(sub)
args = p.parse_args(["run", sys.argv[1], "-o", sys.argv[2], "--backend", sys.argv[3],
                     "--quiet"])
stages["startup"] = [time.perf_counter() - t_start, time.process_time() - c_start]
cmd.handle(args)
stages["in process"] = [time.perf_counter() - t_start, time.process_time() - c_start]
print(json.dumps({"stages": stages, "file": agrinav.__file__,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""
STAGES = ("startup", "read", "preprocess", "backend", "write")


def simulated(cache: Path, duration_s: float) -> Path:
    """``agrinav simulate parallel-ii --duration D`` into the cache (once)."""
    path = cache / f"parallel-ii-{int(duration_s)}s.mcap"
    if not path.exists():
        subprocess.run([sys.executable, "-m", "agrinav.cli", "simulate", "parallel-ii",
                        "--duration", f"{duration_s:g}", "-o", str(path), "--quiet"],
                       check=True, cwd=REPO)
    return path


def baseline_tree(ref: str, where: Path) -> Path:
    """``git archive ref`` unpacked under ``where``."""
    data = subprocess.run(["git", "archive", ref], cwd=REPO, check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(where, filter="data")
    return where


def measure(tree: Path, run: Path, out: Path, backend: str) -> dict:
    """One child process: its stages (wall, CPU s), its total wall and CPU s."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # a fresh interpreter per measurement: peak memory is this run's alone
    proc = subprocess.run([sys.executable, "-c", DRIVER, str(run), str(out), backend],
                          env=env, capture_output=True, text=True, cwd=tree)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: {backend} failed:\n{proc.stderr}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    if not doc["file"].startswith(str(tree)):
        raise SystemExit(f"the child imported {doc['file']}, not the tree {tree}")
    doc["wall_s"] = wall
    doc["cpu_s"] = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return doc


def _x(duration_s: float, s: float) -> str:
    return f"{duration_s / s:7.0f}x" if s > 0 else "      -"


def best_of(repeat: int, tree: Path, run: Path, out: Path, backend: str) -> dict:
    """:func:`measure` ``repeat`` times; each figure the smallest (the machine is shared)."""
    docs = [measure(tree, run, out, backend) for _ in range(max(1, repeat))]

    def low(k: str, v: object) -> object:
        if isinstance(v, list):
            return [min(d["stages"][k][i] for d in docs) for i in range(len(v))]
        return min(d["stages"][k] for d in docs)

    best = dict(docs[0])
    best["stages"] = {k: low(k, v) for k, v in docs[0]["stages"].items()}
    best["wall_s"] = min(d["wall_s"] for d in docs)
    best["cpu_s"] = min(d["cpu_s"] for d in docs)
    return best


def side_by_side(runs: dict[str, Path], run: Path, duration_s: float, backends: list[str],
                 tmp: Path, repeat: int) -> None:
    print(f"\n== agrinav run, {duration_s / 3600:g} h parallel-ii (1 Hz GPS, 100 Hz IMU); "
          f"wall / CPU seconds per stage (best of {repeat}), x real time of the whole process")
    for backend in backends:
        docs = {}
        for label, tree in runs.items():
            docs[label] = best_of(repeat, tree, run, tmp / f"{label}-{backend}.csv", backend)
        same = filecmp.cmp(tmp / f"base-{backend}.csv", tmp / f"new-{backend}.csv",
                           shallow=False)
        print(f"\n{backend}: trajectories {'IDENTICAL' if same else 'DIFFER'} (byte for "
              "byte)")
        print(f"  {'stage':<22}{'baseline wall/CPU':>20}{'now wall/CPU':>18}"
              f"{'CPU ratio':>11}")
        for st in STAGES:
            b, n = docs["base"]["stages"].get(st), docs["new"]["stages"].get(st)
            if b is None or n is None:
                continue
            ratio = b[1] / n[1] if n[1] > 0 else float("nan")
            print(f"  {st:<22}{b[0]:9.2f} /{b[1]:6.2f} s{n[0]:9.2f} /{n[1]:6.2f} s"
                  f"{ratio:10.2f}x")
        io_b = sum(docs["base"]["stages"][s][1] for s in ("read", "preprocess", "write"))
        io_n = sum(docs["new"]["stages"][s][1] for s in ("read", "preprocess", "write"))
        be_b, be_n = docs["base"]["stages"]["backend"][1], docs["new"]["stages"]["backend"][1]
        print(f"  read+preprocess+write over the back end (CPU): {io_b / be_b:.2f} -> "
              f"{io_n / be_n:.2f}")
        for label in ("base", "new"):
            d = docs[label]
            print(f"  {'baseline' if label == 'base' else 'now':<9} end to end "
                  f"{_x(duration_s, d['wall_s'])} wall ({d['wall_s']:.2f} s), "
                  f"{_x(duration_s, d['cpu_s'])} CPU ({d['cpu_s']:.2f} s); back end alone "
                  f"{_x(duration_s, d['stages']['backend'][0])} wall")


def scale_table(tree: Path, cache: Path, lengths: list[float], backends: list[str],
                tmp: Path) -> None:
    print("\n== scale: agrinav run against run length: wall s of the whole process, of the "
          "back end, peak memory MB of the process, the back end's own growth MB above "
          "where it started (the run in memory is the process's)")
    runs = {d: simulated(cache, d) for d in lengths}
    head = f"  {'backend':<12}" + "".join(f"{f'{d / 3600:.3g} h':>30}" for d in lengths)
    print(head)
    for backend in backends:
        cells = []
        for d in lengths:
            doc = measure(tree, runs[d], tmp / f"scale-{backend}.csv", backend)
            st = doc["stages"]
            cells.append(f"{doc['wall_s']:6.1f} /{st['backend'][0]:6.1f} s "
                         f"{doc['peak_mb']:5.0f} +{st['backend_growth_mb']:4.0f} MB")
            (tmp / f"scale-{backend}.csv").unlink(missing_ok=True)
        print(f"  {backend:<12}" + "".join(f"{c:>30}" for c in cells), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref (default {BASELINE})")
    ap.add_argument("--hours", type=float, default=1.0, help="side-by-side run length, h")
    ap.add_argument("--backends", default="ekf,fg", help="side by side (default ekf,fg)")
    ap.add_argument("--repeat", type=int, default=2, help="side by side: best of N (2)")
    ap.add_argument("--scale", default="600,3600,14400",
                    help="scale-table run lengths, s (default 600,3600,14400; at most "
                    f"{MAX_DURATION_S:g}, the simulator's limit)")
    ap.add_argument("--scale-backends", default=",".join(BACKENDS_ALL),
                    help="default: every back end")
    ap.add_argument("--no-scale", action="store_true", help="skip the scale table")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "agrinav-bench"),
                    help="where the simulated runs are kept")
    args = ap.parse_args()
    lengths = [float(x) for x in args.scale.split(",")]
    if not args.no_scale and max(lengths) > MAX_DURATION_S:
        ap.error(f"--scale: {max(lengths):g} s is beyond the simulator's {MAX_DURATION_S:g} s")
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        base = baseline_tree(args.baseline, tmp / "baseline")
        duration = args.hours * 3600.0
        run = simulated(cache, duration)
        side_by_side({"base": base, "new": REPO}, run, duration,
                     [b for b in args.backends.split(",") if b], tmp, args.repeat)
        if not args.no_scale:
            scale_table(REPO, cache, lengths,
                        [b for b in args.scale_backends.split(",") if b], tmp)
    print(f"\nload average (1 min) {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
