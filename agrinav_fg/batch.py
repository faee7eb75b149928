"""``FgBackend``: the smoother over a whole run, online (fixed-lag) or batch (full smoothing)."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from agrinav.backend import ProgressFn, StreamSetup
from agrinav.errors import EstimationError
from agrinav.stream import MeasurementStream
from agrinav.trajectory import Estimate, Trajectory
from agrinav_fg.config import FgConfig
from agrinav_fg.graph import KeyframeState, origin_estimate, position_sigma_en_m
from agrinav_fg.keys import V, X
from agrinav_fg.online import FgStreaming


@dataclass(frozen=True)
class FgRunReport:
    """What a run did: keyframes, solver resets, skipped/flagged counts, batch iterations,
    and the GPS course delay the smoother re-fitted (s; None: the stream's was kept)."""

    keyframes: int
    resets: int
    counts: dict[str, int] = field(default_factory=dict)
    batch_iterations: int = 0
    batch_error_before: float = float("nan")
    batch_error_after: float = float("nan")
    course_delay_s: float | None = None

    def lines(self) -> list[str]:
        out = [f"keyframes: {self.keyframes}", f"smoother resets: {self.resets}"]
        if self.course_delay_s is not None:
            out.append(f"GPS course delay re-fitted from the heading track: "
                       f"{self.course_delay_s:.2f} s")
        if self.batch_iterations:
            out.append(f"batch: {self.batch_iterations} iterations, error "
                       f"{self.batch_error_before:.4g} -> {self.batch_error_after:.4g}")
        out += [f"{k}: {v}" for k, v in sorted(self.counts.items())]
        return out


def smooth_full_graph(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                      max_iterations: int, rel_tol: float = 1e-6
                      ) -> tuple[gtsam.Values, int, float, float]:
    """Gauss-Newton with step halving over a whole-run graph.

    The loop is here rather than in GTSAM's LevenbergMarquardtOptimizer because inside a C++
    optimizer every CustomFactor callback receives a copy of the whole Values (pybind11
    copies a C++ object it holds no Python wrapper for), so one iteration costs O(keys x
    custom factors): measured 2.8 s against 0.3 s here for six minutes of run, where the
    callbacks see this function's Values. A step that does not lower the error is halved
    (at most 5 times); the loop stops when the relative decrease is below ``rel_tol``.

    Returns: (optimized values, iterations, error before, error after)."""
    ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    vals = initial
    e0 = err = float(graph.error(vals))
    iterations = 0
    for _ in range(int(max_iterations)):
        iterations += 1
        delta = graph.linearize(vals).optimize(ordering)
        cand, e = vals, err
        for _halving in range(6):
            cand = vals.retract(delta)
            e = float(graph.error(cand))
            if e < err:
                break
            delta = delta.scale(0.5)
        if not e < err:
            break
        rel = (err - e) / max(err, 1e-300)
        vals, err = cand, e
        if rel < rel_tol:
            break
    return vals, iterations, e0, err


def smoothed_sigmas_en_m(graph: gtsam.NonlinearFactorGraph, vals: gtsam.Values,
                         indices: list[int]) -> np.ndarray | None:
    """East/North position sigmas (m, (K, 2)) of keyframes ``indices`` from the whole-run
    graph's marginals at ``vals`` (its optimum); None when the linear system cannot be
    factored. The graph is linearized here, not in GTSAM's Marginals (whose C++
    linearization hands every CustomFactor callback a copy of the whole Values; see
    :func:`smooth_full_graph`)."""
    try:
        marg = gtsam.Marginals(graph.linearize(vals), vals)
        out = np.empty((len(indices), 2))
        for k, i in enumerate(indices):
            out[k] = position_sigma_en_m(vals.atPose3(X(i)), marg.marginalCovariance(X(i)))
    except RuntimeError:
        return None
    return out


class FgBackend:
    """Batch interface of the smoother (``fg`` online fixed-lag, ``fg-batch`` smoothed).

    Args:
        batch: False: run the fixed-lag smoother over the run and return the at-time
            estimate of every keyframe; True: then smooth the same factors over the whole run
            (Gauss-Newton with step halving started from the fixed-lag estimates).
        lag_s: fixed-lag window, s (None: ``config.lag_s``).
        config: tunables.
    """

    def __init__(self, batch: bool = False, lag_s: float | None = None,
                 config: FgConfig | None = None) -> None:
        self.batch = bool(batch)
        self.lag_s = lag_s
        self.config = config or FgConfig()
        self.name = "fg-batch" if self.batch else "fg"
        self.report: FgRunReport | None = None
        self.progress: ProgressFn | None = None

    def run(self, stream: MeasurementStream) -> Trajectory:
        """Estimate the whole run; raises EstimationError when no estimate could start."""
        eng = FgStreaming(StreamSetup.of(stream), lag_s=self.lag_s, config=self.config,
                          record=self.batch)
        push = eng.push  # a per-record loop: the online engine is what is being run
        report = self.progress
        if report is None:
            for rec in stream.records():
                push(rec)
        else:
            # fg-batch: the fixed-lag pass takes 3/4 of the bar, the whole-run solve the rest
            share = 0.75 if self.batch else 1.0
            t0, span = stream.start_s, max(stream.end_s - stream.start_s, 1e-9)
            for k, rec in enumerate(stream.records()):
                push(rec)
                if k % 4096 == 0:
                    report(share * (rec.t_s - t0) / span)
            report(share)
        eng.finish()
        if not eng.estimates:
            raise EstimationError(
                "fg: no estimate: the run needs usable GPS fixes (quality above 0, not older "
                f"than {self.config.gps_max_age_s:g} s)")
        if not self.batch:
            self.report = FgRunReport(len(eng.estimates), eng.resets, dict(eng.counts),
                                      course_delay_s=_delay_of(eng))
            return Trajectory.from_estimates(self.name, stream.t0_ns, stream.crs, eng.estimates,
                                              tuple(eng.events))
        counts = dict(eng.counts)
        rec = eng.recording()
        try:
            vals, iters, e0, e1 = smooth_full_graph(rec.graph, rec.values,
                                                    self.config.batch_max_iterations)
        except RuntimeError:
            counts["batch smoothing failed: fixed-lag estimates returned"] = 1
            self.report = FgRunReport(len(eng.estimates), eng.resets, counts,
                                      course_delay_s=_delay_of(eng))
            return Trajectory.from_estimates(self.name, stream.t0_ns, stream.crs, eng.estimates,
                                              tuple(eng.events))
        r_imu = np.asarray(stream.vehicle.imu_lever_arm_m, dtype=float)
        # the smoothed estimate's own sigma (issue 11.8): the fixed-lag one, which saw only
        # the past and lag_s of the future, overstated it (coverage of the 95 % ellipse
        # 100 % on every real run)
        sig = smoothed_sigmas_en_m(rec.graph, vals, [kf.index for kf in rec.keyframes]) \
            if self.config.marginal_sigma else None
        if sig is None and self.config.marginal_sigma:
            counts["batch marginals failed: fixed-lag sigmas reported"] = 1
        ests = [_smoothed_estimate(kf, vals, at, r_imu, None if sig is None else sig[k])
                for k, (kf, at) in enumerate(zip(rec.keyframes, eng.estimates, strict=True))]
        self.report = FgRunReport(len(ests), eng.resets, counts, iters, e0, e1,
                                  _delay_of(eng))
        return Trajectory.from_estimates(self.name, stream.t0_ns, stream.crs, ests,
                                          tuple(eng.events))


def _delay_of(eng: FgStreaming) -> float | None:
    return eng.delay_fit.delay_s if eng.delay_fit is not None else None


def _smoothed_estimate(kf: KeyframeState, vals: gtsam.Values, at_time: Estimate,
                       imu_lever_arm_m: np.ndarray, sigma_en_m: np.ndarray | None) -> Estimate:
    """A keyframe's smoothed estimate with its smoothed sigma (m; None: the fixed-lag one,
    an upper bound)."""
    i = kf.index
    st = KeyframeState(i, kf.t_s, vals.atPose3(X(i)),
                       np.asarray(vals.atVector(V(i)), dtype=float), kf.bias, kf.colored,
                       kf.omega_radps, kf.sigma_en_m if sigma_en_m is None else sigma_en_m)
    return origin_estimate(st, imu_lever_arm_m, at_time.dead_reckoning,
                           bool(np.isfinite(at_time.heading_rad)))
