"""The smoother's solver: GTSAM's ``IncrementalFixedLagSmoother`` (ISAM2) over the keyframe
window, the keyframes' estimates and marginal sigmas read back, and (for the batch pass) a
record of everything it was given."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from agrinav_fg import keys
from agrinav_fg.config import FgConfig
from agrinav_fg.graph import KeyframeState, OpenKeyframe
from agrinav_fg.keys import B, C, S, V, X


@dataclass(frozen=True)
class Recording:
    """Everything a recording solver was handed (for a whole-run smoothing pass): the
    factors, the values (the fixed-lag estimates) and the keyframes in order."""

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    keyframes: tuple[KeyframeState, ...]


def isam_params(cfg: FgConfig, colored_dim: int) -> gtsam.ISAM2Params:
    """ISAM2 settings: relinearization thresholds per variable type, skip, wildfire."""
    p = gtsam.ISAM2Params()
    thr = gtsam.ISAM2ThresholdMap()
    # per variable type, in each tangent's units (pose: rad then m; colored states are
    # linear, so practically never relinearized)
    thr.insert((keys.POSE, np.array([cfg.relinearize_rot_rad] * 3
                                    + [cfg.relinearize_pos_m] * 3)))
    thr.insert((keys.VELOCITY, np.full(3, cfg.relinearize_vel_mps)))
    thr.insert((keys.BIAS, np.array([cfg.relinearize_accel_bias_mps2] * 3
                                    + [cfg.relinearize_gyro_bias_radps] * 3)))
    if colored_dim:
        thr.insert((keys.COLORED, np.full(colored_dim, 1e9)))
    if cfg.speed_scale_states:
        thr.insert((keys.SCALE, np.full(2, 1e9)))  # the speed factors are linear in the scales
    p.setRelinearizeThreshold(thr)
    p.relinearizeSkip = cfg.relinearize_skip
    p.findUnusedFactorSlots = True  # reuse slots of marginalized factors: flat memory
    gn = gtsam.ISAM2GaussNewtonParams()
    gn.setWildfireThreshold(cfg.wildfire_threshold)  # the default 1e-3 truncates updates
    p.setOptimizationParams(gn)
    return p


class WindowSolver:
    """One fixed-lag smoother at a time (``restart`` makes a fresh one).

    Args:
        cfg: window length, thresholds, marginal-sigma period.
        colored_dim: size of the colored-noise key (0: none).
        record: keep every factor and keyframe (:meth:`recording`).
    Attributes:
        update_wall_s: wall time of each keyframe update, s (benchmarks read it).
    """

    def __init__(self, cfg: FgConfig, colored_dim: int, record: bool) -> None:
        self.cfg = cfg
        self._colored_dim = colored_dim
        self._record = record
        self._graph_all = gtsam.NonlinearFactorGraph() if record else None
        self._values_all = gtsam.Values() if record else None
        self._keyframes_all: list[KeyframeState] = []
        self.update_wall_s: list[float] = []
        self.clear()

    def clear(self) -> None:
        """No smoother until the next :meth:`restart`."""
        self._smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self._theta: gtsam.Values | None = None
        self._sigma_en_m = np.full(2, np.nan)  # the last marginal sigma and its time
        self._sigma_t_s = -math.inf
        self._heading_sigma = float("nan")

    def restart(self) -> None:
        """A fresh smoother (its first keyframe gets a fresh sigma)."""
        self._smoother = gtsam.IncrementalFixedLagSmoother(
            self.cfg.lag_s, isam_params(self.cfg, self._colored_dim))
        # ISAM2 hands every CustomFactor callback its linearization point; pybind11 copies a
        # C++ Values it holds no Python wrapper for (the whole window, per factor and
        # linearization), and passes the existing wrapper when there is one. This is that
        # wrapper: a live reference to ISAM2's own Values, held as long as the smoother
        self._theta = self._smoother.getLinearizationPoint()
        self._sigma_t_s = -math.inf
        self._heading_sigma = float("nan")

    def solve(self, op: OpenKeyframe, with_bias: bool, whole_window: bool = False
              ) -> KeyframeState:
        """Add keyframe ``op`` to the smoother and read its estimate back. Raises
        RuntimeError (GTSAM) or ValueError (a non-finite estimate); the caller recovers.
        ``whole_window``: read it from the whole window's estimate (as when recording)."""
        assert self._smoother is not None
        t_wall = time.perf_counter()
        self._smoother.update(op.factors, op.values, op.stamps)
        # the whole window's values only when recording (the batch pass starts there);
        # else the newest keyframe's keys one by one
        est = self._smoother.calculateEstimate() if self._record or whole_window else None
        st = self._read_state(est, op.state, with_bias)
        if self._record:
            self._record_keyframe(st, op.factors)
            if not whole_window:
                # keep the lag-smoothed values of the whole window: the batch pass starts
                # there
                self._values_all.update(est)
        if not whole_window:
            self.update_wall_s.append(time.perf_counter() - t_wall)
        return st

    def recording(self) -> Recording:
        if self._graph_all is None:
            raise ValueError("FgStreaming.recording: the engine was made with record=False")
        return Recording(self._graph_all, self._values_all, tuple(self._keyframes_all))

    def _read_state(self, est: gtsam.Values | None, prior: KeyframeState,
                    with_bias: bool) -> KeyframeState:
        """The estimate of keyframe ``prior`` from ``est`` (None: from the smoother)."""
        i = prior.index
        sm = self._smoother
        # the smoother's estimate and a Values hold the same keys behind different getters
        if est is None:
            pose3, vector, bias_of = (sm.calculateEstimatePose3, sm.calculateEstimateVector,
                                      sm.calculateEstimateConstantBias)
        else:
            pose3, vector, bias_of = est.atPose3, est.atVector, est.atConstantBias
        pose = pose3(X(i))
        vel = np.asarray(vector(V(i)), dtype=float)
        bias = bias_of(B(i)) if with_bias else None
        col = np.asarray(vector(C(i)), dtype=float) if self._colored_dim else None
        scale = np.asarray(vector(S(i)), dtype=float) \
            if prior.speed_scale is not None else None
        if not (np.all(np.isfinite(pose.translation())) and np.all(np.isfinite(vel))):
            raise ValueError("non-finite estimate")
        sig = self._sigma_en_m
        if self.cfg.marginal_sigma and (prior.t_s >= self._sigma_t_s + self.cfg.sigma_period_s
                                        or prior.t_s < self._sigma_t_s):
            cov = sm.marginalCovariance(X(i))
            r = pose.rotation().matrix()
            c_enu = r @ cov[3:, 3:] @ r.T
            sig = np.sqrt(np.maximum(np.diag(c_enu)[:2], 0.0))
            # heading: rotation about ENU up of the body-frame rotation covariance
            up = r[2]
            head = float(np.sqrt(max(float(up @ cov[:3, :3] @ up), 0.0)))
            self._sigma_en_m, self._sigma_t_s, self._heading_sigma = sig, prior.t_s, head
        return KeyframeState(i, prior.t_s, pose, vel, bias, col, prior.omega_radps, sig, scale,
                             self._heading_sigma)

    def _record_keyframe(self, st: KeyframeState, factors: gtsam.NonlinearFactorGraph) -> None:
        # the whole-run graph; its values start at the at-time estimates
        self._graph_all.push_back(factors)
        i = st.index
        self._values_all.insert(X(i), st.pose)
        self._values_all.insert(V(i), st.vel_enu_mps)
        if st.bias is not None:
            self._values_all.insert(B(i), st.bias)
        if st.colored is not None:
            self._values_all.insert(C(i), st.colored)
        if st.speed_scale is not None:
            self._values_all.insert(S(i), st.speed_scale)
        self._keyframes_all.append(st)
