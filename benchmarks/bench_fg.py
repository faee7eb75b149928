"""Benchmark of the GTSAM smoother back end (agrinav_fg) over one simulated hour, today's
code and a baseline commit side by side in one run.

Run by hand (the machine is shared: ``nice``; the load average is printed):

    nice -n 10 .venv/bin/python benchmarks/bench_fg.py [--minutes 60] [--baseline REF]
        [--no-baseline] [--batch-fls-minutes 5] [--kitti]

Each measurement is one child process (a fresh interpreter: its memory is its own) on the
same simulated stream (``random``, seed 1: 1 Hz GPS keyframes, 100 Hz IMU, wheel, radar,
magnetometer): the online fixed-lag smoother pushed record by record (the front end's cost
is not the back end's), then ``FgBackend(batch=True)`` on the same stream. The baseline is
``git archive REF`` unpacked in a temporary folder and run with the same interpreter
(``PYTHONPATH``, as ``bench_end_to_end.py``). Printed per tree: real-time factor on wall and
on CPU time (``time.process_time``: less affected by the other engineers' load), the
per-keyframe update (median, p99, max; wall and CPU), resident memory growth after the
window filled (psutil RSS), the batch pass, and the largest horizontal difference between
the two trees' online and batch tracks (their accuracy must not move).

``--batch-fls-minutes``: GTSAM's ``BatchFixedLagSmoother`` (Levenberg-Marquardt over the
whole window at every keyframe) in place of the ``IncrementalFixedLagSmoother`` over that
many minutes, in the current tree, both without marginal sigmas (the batch one has none).
``--kitti``: GTSAM's own ``IMUKittiExampleGPS`` flow on its bundled KITTI data as a peer.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_end_to_end import REPO, baseline_tree  # noqa: E402

BASELINE = "6c138ff"
"""main before issue 15's back-end speed work (the smoother as it was)."""

TARGET_RTF, TARGET_P99_MS, TARGET_BATCH_RTF = 800.0, 3.0, 600.0


# ---------------------------------------------------------------- child (one tree)

def _stream(scenario: str, minutes: float, seed: int):
    from agrinav.pipeline import prepare_stream
    from agrinav.runformat import ReadReport, Run
    from agrinav.sim import simulate

    sim = simulate(scenario, minutes * 60.0, seed=seed)
    run = Run(f"{scenario}.mcap", sim.vehicle, dict(sim.topics), sim.metadata, ReadReport())
    return prepare_stream(run).stream


def _timed_solver(cpu_ms: list[float]) -> None:
    """Per-keyframe CPU time of the solver, kept in ``cpu_ms`` (wall time is the solver's
    own ``update_wall_s``); the method exists in the baseline too."""
    from agrinav_fg import solver

    solve = solver.WindowSolver.solve

    def timed(self, op, with_bias, whole_window=False):
        c = time.process_time()
        st = solve(self, op, with_bias, whole_window)
        if not whole_window:
            cpu_ms.append((time.process_time() - c) * 1e3)
        return st

    solver.WindowSolver.solve = timed


def _batch_fls() -> None:
    """GTSAM's BatchFixedLagSmoother in place of the incremental one (comparison only)."""
    import gtsam

    from agrinav_fg import solver

    def restart(self):
        self._smoother = gtsam.BatchFixedLagSmoother(self.cfg.lag_s,
                                                     gtsam.LevenbergMarquardtParams())
        self._sigma_t_s = -math.inf
        self._heading_sigma = float("nan")

    read = solver.WindowSolver._read_state

    def read_state(self, est, prior, with_bias):
        return read(self, self._smoother.calculateEstimate() if est is None else est, prior,
                    with_bias)

    solver.WindowSolver.restart = restart
    solver.WindowSolver._read_state = read_state


def child(args: argparse.Namespace) -> None:
    """Measure the tree on PYTHONPATH; print one JSON line, tracks into ``args.tracks``."""
    from dataclasses import replace

    import psutil

    import agrinav
    from agrinav.backend import StreamSetup
    from agrinav_fg import FgBackend, FgConfig, FgStreaming

    cfg = FgConfig()
    if args.batch_fls:
        _batch_fls()
    if args.no_sigma:
        cfg = replace(cfg, marginal_sigma=False)
    cpu_ms: list[float] = []
    _timed_solver(cpu_ms)
    stream = _stream(args.scenario, args.minutes, args.seed)
    proc = psutil.Process(os.getpid())
    eng = FgStreaming(StreamSetup.of(stream), config=cfg)
    records = list(stream.records())
    span = stream.end_s - stream.start_s
    rss, next_mark = [], 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for rec in records:
        eng.push(rec)
        if rec.t_s >= next_mark:
            rss.append((rec.t_s, proc.memory_info().rss / 2**20))
            next_mark += 60.0
    eng.finish()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    u = np.asarray(eng.update_wall_s) * 1e3
    uc = np.asarray(cpu_ms)
    rss_a = np.asarray(rss)
    warm = rss_a[rss_a[:, 0] >= min(300.0, span / 4)]  # after the window has filled
    doc = {"file": agrinav.__file__, "span_s": span, "wall_s": wall, "cpu_s": cpu,
           "keyframes": len(eng.estimates), "resets": eng.resets,
           "upd_wall_ms": [float(np.median(u)), float(np.percentile(u, 99)), float(u.max())],
           "upd_cpu_ms": [float(np.median(uc)), float(np.percentile(uc, 99)), float(uc.max())],
           "rss_mb": [float(warm[0, 1]), float(warm[-1, 1])]}
    tracks = {"online_t": np.array([e.t_s for e in eng.estimates]),
              "online_p": np.array([e.pos_enu_m for e in eng.estimates])}
    if args.batch:
        be = FgBackend(batch=True, config=cfg)
        t0, c0 = time.perf_counter(), time.process_time()
        traj = be.run(stream)
        doc["batch_wall_s"] = time.perf_counter() - t0
        doc["batch_cpu_s"] = time.process_time() - c0
        tracks["batch_t"], tracks["batch_p"] = traj.t_s, traj.pos_enu_m
    np.savez(args.tracks, **tracks)
    print(json.dumps(doc))


# ---------------------------------------------------------------- parent

def measure(tree: Path, args: argparse.Namespace, tracks: Path, batch: bool,
            batch_fls: bool = False, minutes: float | None = None) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child",
           "--minutes", f"{minutes or args.minutes:g}", "--scenario", args.scenario,
           "--seed", str(args.seed), "--tracks", str(tracks)]
    cmd += ["--batch"] * batch + ["--batch-fls", "--no-sigma"] * batch_fls
    if minutes is not None and not batch_fls:
        cmd.append("--no-sigma")  # the incremental side of the comparison: like for like
    proc = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=str(tree)),
                          capture_output=True, text=True, cwd=tree)
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: the child failed:\n{proc.stderr[-3000:]}")
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    if not doc["file"].startswith(str(tree)):
        raise SystemExit(f"the child imported {doc['file']}, not the tree {tree}")
    return doc


def _max_diff_m(a: Path, b: Path, which: str) -> float:
    """Largest horizontal distance between two trees' tracks at the same times, m."""
    ta, tb = np.load(a), np.load(b)
    if f"{which}_t" not in ta or f"{which}_t" not in tb:
        return math.nan
    t1, p1, t2, p2 = ta[f"{which}_t"], ta[f"{which}_p"], tb[f"{which}_t"], tb[f"{which}_p"]
    if t1.shape != t2.shape or not np.allclose(t1, t2):
        return math.inf
    return float(np.max(np.hypot(*(p1 - p2)[:, :2].T))) if t1.size else 0.0


def _row(label: str, base: float | None, now: float, fmt: str, better_low: bool) -> str:
    if base is None:
        return f"  {label:<34}{'':>12}{now:{fmt}}"
    ratio = (base / now if better_low else now / base) if now and base else math.nan
    return f"  {label:<34}{base:{fmt}}{now:{fmt}}{ratio:10.2f}x"


def report(docs: dict[str, dict], minutes: float) -> None:
    b, n = docs.get("base"), docs["new"]
    span = n["span_s"]
    print(f"\n== online fg, {minutes:g} min: {n['keyframes']} keyframes "
          f"(resets: baseline {b['resets'] if b else '-'}, now {n['resets']})")
    print(f"  {'':<34}{'baseline':>12}{'now':>12}{'now/base':>11}")

    def g(d, k, i=None):
        if d is None:
            return None
        return d[k] if i is None else d[k][i]

    print(_row("real-time factor (wall)", span / b["wall_s"] if b else None,
               span / n["wall_s"], "12.0f", False))
    print(_row("real-time factor (CPU)", span / b["cpu_s"] if b else None,
               span / n["cpu_s"], "12.0f", False))
    for i, name in enumerate(("median", "p99", "max")):
        print(_row(f"update {name}, ms wall", g(b, "upd_wall_ms", i), n["upd_wall_ms"][i],
                   "12.2f", True))
    for i, name in enumerate(("median", "p99", "max")):
        print(_row(f"update {name}, ms CPU", g(b, "upd_cpu_ms", i), n["upd_cpu_ms"][i],
                   "12.2f", True))
    for d, label in ((b, "baseline"), (n, "now")):
        if d is not None:
            r0, r1 = d["rss_mb"]
            print(f"  RSS {label}: {r0:.0f} -> {r1:.0f} MB after the window filled "
                  f"({r1 - r0:+.1f} MB)")
    if "batch_wall_s" in n:
        print(f"\n== fg-batch (fixed-lag pass + Gauss-Newton over the whole run), "
              f"{minutes:g} min")
        print(_row("real-time factor (wall)", span / b["batch_wall_s"] if b else None,
                   span / n["batch_wall_s"], "12.0f", False))
        print(_row("real-time factor (CPU)", span / b["batch_cpu_s"] if b else None,
                   span / n["batch_cpu_s"], "12.0f", False))
    rtf_w, rtf_c = span / n["wall_s"], span / n["cpu_s"]
    p99_w, p99_c = n["upd_wall_ms"][1], n["upd_cpu_ms"][1]
    print(f"\ntargets (issue 15.4, at low load): online >= {TARGET_RTF:g}x: now "
          f"{rtf_w:.0f}x wall / {rtf_c:.0f}x CPU; p99 <= {TARGET_P99_MS:g} ms: now "
          f"{p99_w:.2f} ms wall / {p99_c:.2f} ms CPU", end="")
    if "batch_wall_s" in n:
        print(f"; fg-batch >= {TARGET_BATCH_RTF:g}x: now {span / n['batch_wall_s']:.0f}x "
              f"wall / {span / n['batch_cpu_s']:.0f}x CPU")
    else:
        print()


def bench_kitti() -> list[str]:
    """GTSAM's IMUKittiExampleGPS flow: first with the example's own settings (it stops with
    an indeterminate linear system near x21), then with the one change that makes it run: a
    weak (sigma 10 rad) instead of a zero-precision prior on the rotations of the initial and
    GPS pose priors (1e-4 is still too weak: it stops at x21 as well)."""
    from gtsam import noiseModel
    from gtsam.examples import IMUKittiExampleGPS as kx

    out = []
    with contextlib.redirect_stdout(io.StringIO()):
        calib, imu, gps = kx.loadKittiData()
    sigma_init_v = noiseModel.Diagonal.Sigmas(np.ones(3) * 1000.0)
    sigma_init_b = noiseModel.Diagonal.Sigmas(np.asarray([0.1] * 3 + [5.00e-05] * 3))
    span = gps[-1].time - gps[0].time
    for label, rot_precision in (("example's own settings", 0.0),
                                 ("changed: rotation precision 1e-2 (sigma 10 rad) in the "
                                  "initial and GPS pose priors instead of 0", 1e-2)):
        noise_gps = noiseModel.Diagonal.Precisions(
            np.asarray([rot_precision] * 3 + [1.0 / 0.07] * 3))
        sigma_init_x = noiseModel.Diagonal.Precisions(
            np.asarray([max(rot_precision, 0.0)] * 3 + [1.0] * 3))
        t0 = time.perf_counter()
        sink = io.StringIO()
        try:
            with contextlib.redirect_stdout(sink):
                isam = kx.optimize(gps, imu, sigma_init_x, sigma_init_v, sigma_init_b,
                                   noise_gps, calib, 1, 10)
            wall = time.perf_counter() - t0
            n = isam.calculateEstimate().size() // 3
            out.append(f"KITTI IMUKittiExampleGPS ({label}): ran, {len(gps)} GPS epochs "
                       f"({n} poses), {len(imu)} IMU samples, {span:.0f} s of data in "
                       f"{wall:.2f} s = {span / wall:.0f}x real time")
        except RuntimeError as exc:
            wall = time.perf_counter() - t0
            text = str(exc)
            i = text.find("Symbol:")
            key = text[i + 7:].split(")")[0].strip() if i >= 0 else "?"
            first = next((ln for ln in text.splitlines() if ln.strip()), type(exc).__name__)
            out.append(f"KITTI IMUKittiExampleGPS ({label}): stopped after {wall:.2f} s with "
                       f"{type(exc).__name__} near {key}: {first.strip()[:80]}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="run length, min (60)")
    ap.add_argument("--scenario", default="random", help="simulated scenario (random)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref (default {BASELINE})")
    ap.add_argument("--no-baseline", action="store_true", help="only today's code")
    ap.add_argument("--no-batch", action="store_true", help="skip fg-batch")
    ap.add_argument("--batch-fls-minutes", type=float, default=0.0,
                    help="also GTSAM's BatchFixedLagSmoother over this many minutes (0: no)")
    ap.add_argument("--kitti", action="store_true", help="GTSAM's KITTI example as a peer")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--batch", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--batch-fls", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-sigma", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tracks", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        trees = {"new": REPO}
        if not args.no_baseline:
            trees = {"base": baseline_tree(args.baseline, tmp / "baseline"), "new": REPO}
        docs = {label: measure(tree, args, tmp / f"{label}.npz", not args.no_batch)
                for label, tree in trees.items()}
        report(docs, args.minutes)
        if "base" in docs:
            for which in ("online", "batch"):
                d = _max_diff_m(tmp / "base.npz", tmp / "new.npz", which)
                if not math.isnan(d):
                    print(f"{which} track, baseline vs now: largest horizontal difference "
                          f"{d:.4f} m")
        if args.batch_fls_minutes > 0:
            m = args.batch_fls_minutes
            inc = measure(REPO, args, tmp / "inc.npz", False, minutes=m)
            fls = measure(REPO, args, tmp / "fls.npz", False, batch_fls=True, minutes=m)
            print(f"\n== BatchFixedLagSmoother vs IncrementalFixedLagSmoother, {m:g} min, "
                  "today's code")
            for label, d in (("incremental (ISAM2)", inc), ("batch (LM)", fls)):
                print(f"  {label:<22}{d['span_s'] / d['cpu_s']:8.0f}x CPU, update median "
                      f"{d['upd_cpu_ms'][0]:.2f} ms / p99 {d['upd_cpu_ms'][1]:.2f} ms CPU")
            print(f"  largest horizontal difference of the online tracks "
                  f"{_max_diff_m(tmp / 'inc.npz', tmp / 'fls.npz', 'online'):.4f} m")
    if args.kitti:
        for line in bench_kitti():
            print(line)
    print(f"load average (1 min) {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
