"""Benchmark: the batch EKF over one simulated hour, and the same model through filterpy.

Run by hand: ``nice -n 10 .venv/bin/python benchmarks/bench_ekf.py [--duration S] [--peer-s S]
[--baseline REF | --no-baseline]``.

1. ``parallel-ii`` simulated for an hour (100 Hz IMU, 1 Hz GPS, 10 Hz wheel and radar),
   preprocessed by the front end; ``EkfBackend().run`` and ``EkfBackend(smooth=True).run``
   (forward pass + RTS) timed, each the best of ``--repeat`` runs, wall and CPU time.
2. The peer: the same 13-state model run through filterpy's ``ExtendedKalmanFilter`` the
   way that library is used, one predict per IMU sample (F and Q of that 10 ms step from
   ``agrinav_ekf.model``, P = F P F^T + Q inside filterpy) and ``update`` for every wheel,
   radar, GPS position and GPS velocity measurement (filterpy's Joseph-form update; no
   gating, no course rows). It runs over the first ``--peer-s`` seconds and its real-time
   factor is over that span.
3. A plain numpy predict loop (P = F P F^T + Q at 100 Hz, F fixed), DESIGN.md's other peer.
4. The baseline: step 1 for ``git archive REF`` (default: before the compiled kernels) in a
   child process with the same interpreter (``PYTHONPATH``, as ``bench_end_to_end.py``),
   side by side with today's code run the same way, and the largest difference of the two
   trees' positions.

Prints the figures, the ratios side by side, and the machine's load average (the 2 cores
are shared: a loaded machine gives lower factors; the CPU-time factor is less affected).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if "--child" not in sys.argv:  # a child measures the tree on its PYTHONPATH
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
BASELINE = "6c138ff"
"""main before issue 15's back-end speed work (the EKF without compiled kernels)."""

from bench_end_to_end import baseline_tree  # noqa: E402

from agrinav.preprocess import build_stream  # noqa: E402
from agrinav.runformat import ReadReport, Run  # noqa: E402
from agrinav.sim import simulate  # noqa: E402
from agrinav_ekf import EkfBackend, EkfConfig  # noqa: E402
from agrinav_ekf.filter import forward_pass, layout_for  # noqa: E402
from agrinav_ekf.model import (  # noqa: E402
    SegmentModel,
    cumulative_inputs,
    h_forward_speed,
    h_gps_position,
    h_gps_velocity,
    process_noise,
    segment_increments,
)


def filterpy_peer(stream, span_s: float
                  ) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """Wall and CPU time (s), the span run (s), and output times/positions of the filterpy
    run."""
    from filterpy.kalman import ExtendedKalmanFilter

    cfg = EkfConfig()
    fp, core = forward_pass(stream, cfg)  # only for the start state (same start-up)
    lay = layout_for(stream.receiver, cfg)
    seg = SegmentModel(lay, core.q_pos, core.q_vel, core.q_psi, False)
    imu = stream.imu
    t0 = fp.init.t_s
    t1 = t0 + span_s
    sel = (imu.t_s >= t0) & (imu.t_s < t1)
    t_imu = imu.t_s[sel]
    dt = np.diff(np.concatenate([t_imu, [t_imu[-1] + 0.01]]))
    w, a, pa = cumulative_inputs(dt, imu.accel_level_mps2[sel], imu.yaw_rate_radps[sel])
    grid = np.concatenate([t_imu, [t_imu[-1] + dt[-1]]])
    idx = np.arange(t_imu.size)
    inc = segment_increments(w, a, pa, grid, idx, idx + 1)
    dv_l, dp_l = inc.dv_mps.tolist(), inc.dp_m.tolist()
    # measurements by IMU step
    ev = []
    for name, blk in (("wheel", stream.wheel), ("radar", stream.radar)):
        if blk is not None:
            for i in np.flatnonzero((blk.t_s >= t0) & (blk.t_s < t1) & blk.valid):
                ev.append((blk.t_s[i], name, i))
    for i in np.flatnonzero((stream.gps_pos.t_s >= t0) & (stream.gps_pos.t_s < t1)):
        ev.append((stream.gps_pos.t_s[i], "pos", i))
    for i in np.flatnonzero((stream.gps_vel.t_s >= t0) & (stream.gps_vel.t_s < t1)):
        ev.append((stream.gps_vel.t_s[i], "vel", i))
    ev.sort()
    ev_step = np.searchsorted(t_imu, [e[0] for e in ev], side="right") - 1
    lever = np.asarray(stream.vehicle.gps_antenna_m, dtype=float)
    r_w = np.eye(3) * cfg.r_wheel_mps**2
    r_r = np.eye(3) * cfg.r_radar_mps**2
    r_v = np.eye(2) * cfg.r_gps_vel_mps**2

    kf = ExtendedKalmanFilter(dim_x=lay.n, dim_z=3)
    kf.x = fp.init.x.copy()
    kf.P = fp.init.p.copy()
    state = {"x": None}

    def predict_x(u=0):  # filterpy hook: the model's mean propagation
        kf.x = state["x"]

    kf.predict_x = predict_x
    out_t, out_p = [], []
    start, start_cpu = time.perf_counter(), time.process_time()
    e = 0
    for k in range(t_imu.size):  # filterpy's usage: one predict per IMU sample
        while e < len(ev) and ev_step[e] == k - 1:
            _, kind, i = ev[e]
            if kind in ("wheel", "radar"):
                blk = stream.wheel if kind == "wheel" else stream.radar
                z = np.array([blk.speed_mps[i], 0.0, 0.0])
                kf.update(z, lambda x: h_forward_speed(x, 0.0, 0.0, lay)[1],
                          lambda x: h_forward_speed(x, 0.0, 0.0, lay)[0],
                          R=r_w if kind == "wheel" else r_r)
            elif kind == "pos":
                g = stream.gps_pos
                sh = g.hdop[i] * cfg.r_pos_per_hdop_m
                sv = g.vdop[i] * cfg.r_alt_per_vdop_m
                kf.update(g.pos_enu_m[i], lambda x: h_gps_position(x, lever, 0, 0, lay)[1],
                          lambda x: h_gps_position(x, lever, 0, 0, lay)[0],
                          R=np.diag([sh * sh, sh * sh, sv * sv]))
            else:
                v = stream.gps_vel
                kf.update(v.vel_en_mps[i], lambda x: h_gps_velocity(x, np.zeros(2), lay)[1],
                          lambda x: h_gps_velocity(x, np.zeros(2), lay)[0], R=r_v)
            e += 1
        x1, f, _ = seg.step(kf.x, float(dt[k]), float(inc.dpsi_rad[k]), dv_l[k], dp_l[k])
        _, _, qd_dx, qd_dy = seg.disc(float(dt[k]))
        kf.F = f
        kf.Q = process_noise(f, float(dt[k]), core.q_pos, core.q_vel, core.q_psi, qd_dx,
                             qd_dy, lay)
        state["x"] = x1
        kf.predict()
        if k % 10 == 0:
            out_t.append(t_imu[k] + dt[k])
            out_p.append(kf.x[:3].copy())
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return wall, cpu, float(t_imu[-1] - t_imu[0]), np.array(out_t), np.array(out_p)


def numpy_predict_loop(n: int) -> float:
    """Seconds for ``n`` predicts P = F P F^T + Q of 13 states (F fixed: a 10 ms step of
    the model, p += v dt, colored block I + A dt)."""
    f = np.eye(13)
    f[0, 3] = f[1, 4] = f[2, 5] = 0.01
    f[6, 6] = 1.0
    q = np.eye(13) * 1e-6
    p = np.eye(13)
    start = time.perf_counter()
    for _ in range(n):
        p = f @ p @ f.T + q
    return time.perf_counter() - start


def _sim_stream(duration_s: float):
    sim = simulate("parallel-ii", duration_s, seed=1)
    run = Run("bench", sim.vehicle, sim.topics, sim.metadata, ReadReport())
    return build_stream(run, crs=sim.crs)


def _time_backends(stream, repeat: int) -> tuple[dict, object]:
    """Best-of-``repeat`` wall and CPU s of the batch EKF and batch + RTS (after one warm-up
    run: imports, compiled-kernel loading), and the batch trajectory."""
    EkfBackend().run(stream)
    timings, traj = {}, None
    for smooth in (False, True):
        walls, cpus = [], []
        for _ in range(max(repeat, 1)):
            t, c = time.perf_counter(), time.process_time()
            out = EkfBackend(smooth=smooth).run(stream)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        timings["rts" if smooth else "batch"] = (min(walls), min(cpus), walls)
        if not smooth:
            traj = out
    return timings, traj


def child(args: argparse.Namespace) -> None:
    """One tree (on PYTHONPATH): its timings as a JSON line, its positions into a file."""
    import agrinav_ekf

    stream = _sim_stream(args.duration)
    timings, traj = _time_backends(stream, args.repeat)
    np.save(args.positions, traj.pos_enu_m)
    print(json.dumps({"file": agrinav_ekf.__file__, "timings": timings,
                      "span_s": float(traj.t_s[-1] - traj.t_s[0])}))


def side_by_side(args: argparse.Namespace, np_rtf: float, np_rtf_cpu: float) -> None:
    """The batch EKF of the baseline tree and of today's, each in a child process."""
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        repo = Path(__file__).resolve().parents[1]
        trees = {"baseline": baseline_tree(args.baseline, tmp / "baseline"), "now": repo}
        docs = {}
        for label, tree in trees.items():
            proc = subprocess.run(
                [sys.executable, str(Path(__file__).resolve()), "--child", "--duration",
                 f"{args.duration:g}", "--repeat", str(args.repeat), "--positions",
                 str(tmp / f"{label}.npy")], env=dict(os.environ, PYTHONPATH=str(tree)),
                capture_output=True, text=True, cwd=tree)
            if proc.returncode != 0:
                raise SystemExit(f"{tree}: the child failed:\n{proc.stderr[-3000:]}")
            docs[label] = json.loads(proc.stdout.strip().splitlines()[-1])
            if not docs[label]["file"].startswith(str(tree)):
                raise SystemExit(f"the child imported {docs[label]['file']}, not {tree}")
        d = np.abs(np.load(tmp / "baseline.npy") - np.load(tmp / "now.npy")).max()
    span = docs["now"]["span_s"]
    print(f"\nbaseline {args.baseline} and today's code side by side (child processes, best "
          f"of {args.repeat}); positions differ by at most {d:.1e} m")
    print(f"{'':30s}{'baseline x':>12s}{'(CPU)':>8s}{'now x':>10s}{'(CPU)':>8s}"
          f"{'now/base CPU':>14s}{'now/numpy CPU':>15s}")
    for key, name in (("batch", "agrinav_ekf batch"), ("rts", "agrinav_ekf batch + RTS")):
        bw, bc, _ = docs["baseline"]["timings"][key]
        nw, nc, _ = docs["now"]["timings"][key]
        print(f"{name:30s}{span / bw:12,.0f}{span / bc:8,.0f}{span / nw:10,.0f}"
              f"{span / nc:8,.0f}{bc / nc:13.2f}x{span / nc / np_rtf_cpu:14.2f}x")
    print(f"{'numpy predict loop':30s}{'':12s}{'':8s}{np_rtf:10,.0f}{np_rtf_cpu:8,.0f}")
    print("issue 15.4 target: the batch EKF at least 2x the numpy predict-only loop "
          f"(CPU): now {span / docs['now']['timings']['batch'][1] / np_rtf_cpu:.2f}x, "
          f"baseline {span / docs['baseline']['timings']['batch'][1] / np_rtf_cpu:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated s (3600)")
    ap.add_argument("--peer-s", type=float, default=600.0,
                    help="span of the filterpy peer run, s (600)")
    ap.add_argument("--repeat", type=int, default=2, help="EKF timing repeats (best of)")
    ap.add_argument("--baseline", default=BASELINE, help=f"git ref (default {BASELINE})")
    ap.add_argument("--no-baseline", action="store_true", help="skip the side by side")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--positions", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return

    t = time.perf_counter()
    stream = _sim_stream(args.duration)
    print(f"simulated + preprocessed {args.duration:.0f} s of parallel-ii in "
          f"{time.perf_counter() - t:.1f} s: {len(stream.imu)} IMU samples, "
          f"{len(stream.gps_pos)} fixes, {len(stream.wheel)} wheel, {len(stream.radar)} radar")

    load0 = os.getloadavg()
    timings, traj = _time_backends(stream, args.repeat)
    timings = {False: timings["batch"], True: timings["rts"]}
    span = float(traj.t_s[-1] - traj.t_s[0])
    for smooth, name in ((False, "agrinav_ekf batch"), (True, "agrinav_ekf batch + RTS")):
        w, c, ws = timings[smooth]
        print(f"{name}: {w:.2f} s wall for {span:.0f} s -> {span / w:,.0f}x real time "
              f"(CPU {c:.2f} s -> {span / c:,.0f}x; best of "
              f"{', '.join(f'{v:.2f}' for v in ws)} s)")
    print(f"  {len(traj)} estimates at 10 Hz")
    ours, ours_cpu = timings[False][0], timings[False][1]
    rtf, rtf_cpu = span / ours, span / ours_cpu
    rtf_s, rtf_s_cpu = span / timings[True][0], span / timings[True][1]

    peer_wall, peer_cpu, peer_span, pt, pp = filterpy_peer(stream, args.peer_s)
    peer_rtf, peer_rtf_cpu = peer_span / peer_wall, peer_span / max(peer_cpu, 1e-9)
    n_pred = int(round(peer_span * 100))
    print(f"filterpy ExtendedKalmanFilter, same model: {peer_wall:.2f} s for {peer_span:.0f} s "
          f"-> {peer_rtf:,.0f}x real time ({peer_wall / n_pred * 1e6:.1f} us per IMU sample "
          "incl. updates)")
    j = np.searchsorted(traj.t_s, pt)
    ok = j < len(traj)
    d = np.hypot(*(traj.pos_enu_m[j[ok], :2] - pp[ok, :2]).T)
    print(f"  agreement with agrinav_ekf over that span: median {np.median(d):.2f} m, "
          f"95% {np.quantile(d, 0.95):.2f} m (filterpy run has no gating and no course rows)")
    n = 20000
    c = time.process_time()
    wl = numpy_predict_loop(n)
    wl_cpu = time.process_time() - c
    np_rtf, np_rtf_cpu = 1.0 / (wl / n * 100), 1.0 / (wl_cpu / n * 100)
    print(f"plain numpy 13-state predict loop: {wl / n * 1e6:.1f} us per predict -> "
          f"{np_rtf:,.0f}x real time at 100 Hz (predict only)")
    load1 = os.getloadavg()
    print()
    print(f"{'':30s}{'x real time':>12s}{'(CPU)':>8s}{'vs filterpy':>13s}"
          f"{'vs numpy loop':>15s}")
    for name, f, fc in (("agrinav_ekf batch", rtf, rtf_cpu),
                        ("agrinav_ekf batch + RTS", rtf_s, rtf_s_cpu),
                        ("filterpy EKF (same model)", peer_rtf, peer_rtf_cpu),
                        ("numpy predict loop", np_rtf, np_rtf_cpu)):
        print(f"{name:30s}{f:12,.0f}{fc:8,.0f}{f / peer_rtf:12.1f}x{f / np_rtf:14.2f}x")
    print("(ratios on wall time; CPU time = time.process_time, less affected by other load)")
    print(f"issue 4 target >= 1000x real time for the batch EKF: "
          f"{'met' if rtf >= 1000 else 'NOT met'} (wall), "
          f"{'met' if rtf_cpu >= 1000 else 'NOT met'} (CPU; {ours_cpu * 3600 / span:.2f} s "
          f"CPU per hour); DESIGN.md's peers: {rtf / peer_rtf:.1f}x filterpy on the same "
          f"model, {rtf / np_rtf:.2f}x a predict-only numpy loop; load average "
          f"{load0[0]:.2f} at the start, {load1[0]:.2f} at the end, {os.cpu_count()} cores")
    if not args.no_baseline:
        side_by_side(args, np_rtf, np_rtf_cpu)


if __name__ == "__main__":
    main()
