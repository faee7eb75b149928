"""The registry of estimators by name, reached only through agrinav.backend's protocols.

Names: ``gps`` (raw GPS, lever arm removed), ``ekf`` (the paper's Tables I-II),
``ekf-tracked`` (the same EKF with the named tuning
:meth:`agrinav_ekf.EkfConfig.tracked_gyro`: yaw-gyro bias tracked from the GPS course, Table
I refitted to it), ``ekf-smooth`` (EKF + RTS pass), ``fg`` (fixed-lag smoother, online),
``fg-batch`` (whole-run smoothing). Back-end packages
are imported lazily so that a missing optional back end fails only when it is asked for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from agrinav.backend import BatchEstimator, StreamingEstimator, StreamSetup
from agrinav.errors import InputError
from agrinav.stream import MeasurementStream
from agrinav.trajectory import Trajectory

BACKENDS: tuple[str, ...] = ("gps", "ekf", "ekf-tracked", "ekf-smooth", "fg", "fg-batch")
STREAMING_BACKENDS: tuple[str, ...] = ("ekf", "ekf-tracked", "fg")


def batch_backend(name: str, lag_s: float | None = None) -> BatchEstimator:
    """A batch estimator by name; ``lag_s`` (s) applies to ``fg``."""
    if name == "gps":
        from compare.gps_baseline import GpsBaseline

        return GpsBaseline()
    if name in ("ekf", "ekf-smooth"):
        from agrinav_ekf import EkfBackend

        return EkfBackend(smooth=name == "ekf-smooth")
    if name == "ekf-tracked":
        from agrinav_ekf import EkfBackend, EkfConfig

        est = EkfBackend(config=EkfConfig.tracked_gyro())
        est.name = name
        return est
    if name in ("fg", "fg-batch"):
        from agrinav_fg import FgBackend

        return FgBackend(batch=name == "fg-batch", lag_s=lag_s)
    raise InputError(f"unknown backend '{name}' (expected one of {', '.join(BACKENDS)})")


def streaming_backend(name: str, setup: StreamSetup, lag_s: float | None = None
                      ) -> StreamingEstimator:
    """A streaming estimator by name (``ekf``, ``ekf-tracked`` or ``fg``)."""
    if name in ("ekf", "ekf-tracked"):
        from agrinav_ekf import EkfConfig, EkfStreaming

        cfg = EkfConfig.tracked_gyro() if name == "ekf-tracked" else None
        st = EkfStreaming(setup, cfg)
        st.name = name
        return st
    if name == "fg":
        from agrinav_fg import FgStreaming

        return FgStreaming(setup, lag_s=lag_s)
    raise InputError(f"unknown streaming backend '{name}' (expected "
                     f"{' or '.join(STREAMING_BACKENDS)})")


@dataclass(frozen=True)
class BackendRun:
    """One back end's result on a stream, with its wall time (s)."""

    name: str
    trajectory: Trajectory
    wall_s: float


def run_backend(name: str, stream: MeasurementStream, lag_s: float | None = None) -> BackendRun:
    """Run a batch back end on ``stream``, time it and add the implement track."""
    from agrinav.implement import implement_track

    est = batch_backend(name, lag_s)
    t0 = time.perf_counter()
    traj = est.run(stream)
    wall = time.perf_counter() - t0
    if traj.implement_pos_enu_m is None and stream.hitch is not None and len(traj):
        traj = traj.with_implement(implement_track(traj, stream))
    return BackendRun(name, traj.renamed(name), wall)
