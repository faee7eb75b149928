"""Benchmark of the comparison harness's own cost (scoring and report), run by hand.

One hour of synthetic data: reference at 10 Hz, an estimate at 100 Hz, cheap GPS at 1 Hz.
Prints the time of each scoring stage and the harness's cost relative to the run length.
"""

from __future__ import annotations

import time

import numpy as np

from compare import metrics as m

HOUR_S = 3600.0


def _timed(fn, repeat: int = 3) -> tuple[float, object]:
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    rng = np.random.default_rng(0)
    t_ref = np.arange(0.0, HOUR_S, 0.1)
    ref = np.column_stack([2.0 * t_ref, 50 * np.sin(t_ref / 100), np.zeros_like(t_ref)])
    t_est = np.arange(0.0, HOUR_S, 0.01)
    est = np.column_stack([2.0 * t_est, 50 * np.sin(t_est / 100), np.zeros_like(t_est)])
    est += rng.normal(0, 0.3, est.shape)
    t_gps = np.arange(0.0, HOUR_S, 1.0)
    gps = np.column_stack([2.0 * t_gps, 50 * np.sin(t_gps / 100), np.zeros_like(t_gps)])
    gps += np.cumsum(rng.normal(0, 0.05, gps.shape), axis=0) + 2.0

    t_abs, _ = _timed(lambda: m.absolute_errors(t_est, est, t_ref, ref))
    t_path, path = _timed(lambda: m.relative_path(t_ref, ref, t_gps, gps, 120.0))
    t_rel, rel = _timed(lambda: m.relative_errors(t_est, est, path))
    t_p2p, p2p = _timed(lambda: m.pass_to_pass_m(rel.t_s, rel.err_enu_m))
    t_sweep, _ = _timed(lambda: [m.relative_path(t_ref, ref, t_gps, gps, s)
                                 for s in m.SIGMA_SWEEP_S], repeat=1)
    total = t_abs + t_rel + t_p2p + t_sweep
    print(f"one hour: {t_ref.size} reference epochs, {t_est.size} estimates, {t_gps.size} fixes")
    print(f"absolute errors        {1e3 * t_abs:8.1f} ms")
    print(f"relative path (120 s)  {1e3 * t_path:8.1f} ms")
    print(f"relative errors        {1e3 * t_rel:8.1f} ms")
    print(f"pass-to-pass           {1e3 * t_p2p:8.1f} ms  ({p2p:.2f} m)")
    print(f"sigma sweep (4 paths)  {1e3 * t_sweep:8.1f} ms")
    print(f"scoring one estimator  {1e3 * total:8.1f} ms = {HOUR_S / total:,.0f}x real time")


if __name__ == "__main__":
    main()
