"""Batch EKF over a whole measurement stream.

The process model is linear in p, v and delta between measurement epochs and psi enters
only through ``Rz(psi)`` on the input, so the IMU samples between two epochs are summed
once for the whole run with cumulative sums (:func:`~agrinav_ekf.model.cumulative_inputs`)
and each predict is one closed-form segment step. Only the per-measurement update is a
Python loop.

One cohesive thing: the batch pass (its schedule of measurements and its outputs); the
steps are :mod:`agrinav_ekf.core`'s, the equations :mod:`agrinav_ekf.model`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from agrinav.errors import EstimationError, InputError
from agrinav.frames import wrap_angle
from agrinav.preprocess.gps import fix_interval_s, rate_sigma_factor
from agrinav.stream import MeasurementStream
from agrinav.trajectory import BackendEvent, Trajectory
from agrinav_ekf.config import EkfConfig, white_sigma_per_hdop_m
from agrinav_ekf.core import EkfCore, InitialState, Startup, UpdateCounts
from agrinav_ekf.course_delay import fit_course_delay
from agrinav_ekf.gyro_bias import GyroBiasTracker
from agrinav_ekf.model import (
    NAV,
    PSI,
    BiasIncrements,
    ColoredNoise,
    Increments,
    StateLayout,
    bias_increments,
    cumulative_inputs,
    segment_increments,
)
from agrinav_ekf.standstill import standstill_at

GPS_POS, GPS_VEL, WHEEL, RADAR, MAG, NHC = range(6)
IMU_MISSING = ("the EKF needs the IMU (/imu): its acceleration and yaw rate are the model's "
               "input (paper eq. 12), and the stream has no usable IMU sample; a GPS-only "
               "run takes --backend gps or fg")
KIND_NAMES = ("gps_position", "gps_velocity", "wheel", "radar", "magnetometer", "nhc")


def layout_for(stream_receiver, config: EkfConfig) -> StateLayout:
    """The state layout: 7 + the receiver model's orders (or 7 without colored noise),
    plus the bias states of a tuning that has them."""
    return StateLayout(ColoredNoise.of(stream_receiver) if config.colored_noise else None,
                       config.bias_states)


def antenna_lever_level_m(lever_m: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray
                          ) -> np.ndarray:
    """The antenna lever arm (3,) m, tractor axes, in the level heading frame at each
    roll/pitch (K,) rad: (K, 2) forward and left components, m."""
    lx, ly, lz = (float(v) for v in lever_m)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    # first two rows of Ry(pitch) Rx(roll) @ lever, as in model.antenna_offset
    return np.column_stack([cp * lx + sp * sr * ly + sp * cr * lz, cr * ly - sr * lz])


def gps_velocity_at_origin(vel_en_mps: np.ndarray, yaw_rate_radps: float, psi_rad: float,
                           lever_level_m: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The GPS velocity moved from the antenna to the tractor origin (eq. 3 differentiated).

    The receiver reports the antenna's velocity; turning at ``omega`` the antenna, ``r``
    ahead of the rear axle, moves sideways at ``omega r`` more than the origin, whose
    velocity the state holds (and which has no lateral speed). Left in, that sideways part
    is a course error of ``atan(omega r_x / v)``: 4-5 deg in a field turn, which the 2 deg
    course sigma then forces into the heading.

    Args:
        vel_en_mps: (2,) GPS East/North velocity, m/s.
        yaw_rate_radps: heading rate when the velocity was measured, rad/s.
        psi_rad: heading then, rad (ENU).
        lever_level_m: (2,) antenna lever arm, forward and left in the level heading
            frame, m.

    Returns:
        (origin velocity (2,) m/s, its speed m/s, its course rad ENU).
    """
    fx, fy = -yaw_rate_radps * lever_level_m[1], yaw_rate_radps * lever_level_m[0]
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    ve = float(vel_en_mps[0]) - (c * fx - s * fy)
    vn = float(vel_en_mps[1]) - (s * fx + c * fy)
    return np.array([ve, vn]), math.hypot(ve, vn), math.atan2(vn, ve)


def untracked_heading_noise(cfg: EkfConfig) -> float:
    """Heading noise added (rad^2/s) while the gyro-bias tracker has no estimate yet:
    ``q_heading_untracked_rad^2 - q_heading_rad^2`` when tracking, else 0."""
    u = cfg.q_heading_untracked_rad
    if not cfg.gyro_bias_tau_s > 0 or u is None:
        return 0.0
    return max(u * u - cfg.q_heading_rad**2, 0.0)


def mag_slots(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Slot number of each magnetometer time; one heading per slot is used."""
    return np.floor(np.asarray(t_s) * rate_hz).astype(np.int64)


@dataclass(frozen=True)
class _Events:
    t_s: np.ndarray
    kind: np.ndarray
    row: np.ndarray


def _events(stream: MeasurementStream, cfg: EkfConfig, counts: UpdateCounts) -> _Events:
    """All used measurements as (time, kind, row), sorted by time then kind; unusable
    rows are counted."""
    parts = []

    def add(kind: int, t: np.ndarray, keep: np.ndarray, why: str) -> None:
        bad = int((~keep).sum())
        if bad:
            counts.bump("skipped", f"{KIND_NAMES[kind]} {why}", bad)
        idx = np.flatnonzero(keep)
        parts.append((t[idx], np.full(idx.size, kind, dtype=np.int8), idx))

    g = stream.gps_pos
    if g is not None and len(g):
        fin = np.all(np.isfinite(g.pos_enu_m), axis=1) & np.isfinite(g.t_s)
        q = np.asarray(g.fix_quality)
        add(GPS_POS, g.t_s, fin & (q != 0) & (q != 6), "non-finite, no fix or dead-reckoned")
    v = stream.gps_vel
    if v is not None and len(v):
        fin = (np.all(np.isfinite(v.vel_en_mps), axis=1) & np.isfinite(v.speed_mps)
               & np.isfinite(v.t_s))
        add(GPS_VEL, v.t_s, fin, "non-finite")
    for kind, blk, use in ((WHEEL, stream.wheel, cfg.use_wheel),
                           (RADAR, stream.radar, cfg.use_radar)):
        if blk is not None and len(blk) and use:
            keep = np.asarray(blk.valid, dtype=bool) & np.isfinite(blk.speed_mps)
            add(kind, blk.t_s, keep, "flagged invalid or non-finite")
    m = stream.mag_heading
    if m is not None and len(m) and cfg.use_magnetometer:
        keep = np.asarray(m.valid, dtype=bool) & np.isfinite(m.heading_rad)
        idx = np.flatnonzero(keep)
        if int((~keep).sum()):
            counts.bump("skipped", "magnetometer flagged invalid or non-finite",
                        int((~keep).sum()))
        slots = mag_slots(m.t_s[idx], cfg.mag_max_rate_hz)
        first = np.ones(idx.size, dtype=bool)
        first[1:] = slots[1:] != slots[:-1]
        sel = idx[first]
        parts.append((m.t_s[sel], np.full(sel.size, MAG, dtype=np.int8), sel))
    if not parts:
        raise EstimationError("the stream has no usable measurements (GPS, speeds or heading)")
    t = np.concatenate([p[0] for p in parts]).astype(float)
    kind = np.concatenate([p[1] for p in parts])
    row = np.concatenate([p[2] for p in parts])
    order = np.lexsort((kind, t))
    return _Events(t[order], kind[order], row[order])


@dataclass(frozen=True)
class _Imu:
    """IMU inputs held per sample (zero-length when the run has no IMU)."""

    t_s: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray

    @staticmethod
    def of(stream: MeasurementStream, counts: UpdateCounts) -> _Imu:
        b = stream.imu
        if b is None or not len(b):
            z = np.zeros(0)
            return _Imu(z, np.zeros((0, 3)), z, z, z)
        fin = (np.isfinite(b.t_s) & np.all(np.isfinite(b.accel_level_mps2), axis=1)
               & np.isfinite(b.yaw_rate_radps) & np.isfinite(b.roll_rad)
               & np.isfinite(b.pitch_rad))
        if not np.all(fin):
            counts.bump("skipped", "imu non-finite", int((~fin).sum()))
        return _Imu(b.t_s[fin], b.accel_level_mps2[fin], b.yaw_rate_radps[fin],
                    b.roll_rad[fin], b.pitch_rad[fin])

    def held(self, t_s: np.ndarray, gap_s: float) -> np.ndarray:
        """Index of the IMU sample held at each time (-1: none, or older than ``gap_s``)."""
        if not self.t_s.size:
            return np.full(np.shape(t_s), -1)
        i = np.searchsorted(self.t_s, t_s, side="right") - 1
        ok = (i >= 0) & (t_s - self.t_s[np.maximum(i, 0)] <= gap_s)
        return np.where(ok, i, -1)

    def attitude(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Roll and pitch held at each time, rad (0 without an IMU)."""
        if not self.t_s.size:
            return np.zeros(np.shape(t_s)), np.zeros(np.shape(t_s))
        i = np.clip(np.searchsorted(self.t_s, t_s, side="right") - 1, 0, None)
        return self.roll[i], self.pitch[i]


def _yaw_integral(imu: _Imu, gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading integral at the IMU times (for the start-up's course delay)."""
    if imu.t_s.size < 2:
        return imu.t_s, np.zeros(imu.t_s.size)
    dt = np.diff(imu.t_s)
    rate = np.where(dt <= gap_s, imu.yaw_rate[:-1], 0.0)
    return imu.t_s, np.concatenate([[0.0], np.cumsum(rate * dt)])


def gyro_bias_track(stream: MeasurementStream, ev: _Events, imu: _Imu, cfg: EkfConfig
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """The tracked yaw-rate bias (:class:`~agrinav_ekf.gyro_bias.GyroBiasTracker`) after
    each GPS velocity: (times s, bias rad/s, time the tracker became active s or inf), the
    bias holding from its time on. Empty when disabled or without an IMU or GPS velocity.
    A scalar loop over the GPS epochs (1 Hz), the same recursion the streaming filter
    runs."""
    v = stream.gps_vel
    isv = np.flatnonzero(ev.kind == GPS_VEL)
    if not cfg.gyro_bias_tau_s > 0 or v is None or not isv.size or imu.t_s.size < 2:
        return np.zeros(0), np.zeros(0), math.inf
    delay = max(v.delay_s, 0.0)
    tv = ev.t_s[isv]
    rows = ev.row[isv]
    tb = tv - delay
    tw, w = _yaw_integral(imu, cfg.imu_gap_s)
    w_b = np.interp(tb, tw, w)
    hv = imu.held(tb, cfg.imu_gap_s)
    omega = np.where(hv >= 0, imu.yaw_rate[np.maximum(hv, 0)], 0.0)
    rb, pb = imu.attitude(tb)
    lever = antenna_lever_level_m(np.asarray(stream.vehicle.gps_antenna_m), rb, pb)
    wh = stream.wheel
    if wh is not None and len(wh):
        good = np.asarray(wh.valid, dtype=bool) & np.isfinite(wh.speed_mps)
        wt, wv = wh.t_s[good], np.asarray(wh.speed_mps)[good]
        iw = np.searchsorted(wt, tv, side="right") - 1
        rev = (iw >= 0) & (wv[np.maximum(iw, 0)] < 0)
    else:
        rev = np.zeros(tv.size, dtype=bool)
    tr = GyroBiasTracker(cfg.gyro_bias_tau_s, cfg.gyro_bias_min_span_s,
                         cfg.gyro_bias_min_speed_mps)
    out = np.zeros(tv.size)
    t_active = math.inf
    for i in range(tv.size):
        r = rows[i]
        crs = float(v.course_rad[r])
        _, spd, crs = gps_velocity_at_origin(v.vel_en_mps[r], float(omega[i]), crs, lever[i])
        out[i] = tr.add(float(tv[i]), crs, float(w_b[i]), spd, bool(rev[i]))
        if tr.active and t_active == math.inf:
            t_active = float(tv[i])
    return tv, out, t_active


def _start(stream: MeasurementStream, ev: _Events, imu: _Imu, cfg: EkfConfig,
           layout: StateLayout) -> tuple[InitialState, int]:
    """Feed events to :class:`Startup` until a heading is known; returns the initial state
    and the index of the first event after it."""
    st = Startup(cfg, stream.vehicle, layout)
    tw, w = _yaw_integral(imu, cfg.imu_gap_s)
    roll, pitch = imu.attitude(ev.t_s)

    def turned(t_from: float, t_to: float) -> float:
        if tw.size < 2:
            return 0.0
        return float(np.interp(t_to, tw, w) - np.interp(t_from, tw, w))

    g, v, m = stream.gps_pos, stream.gps_vel, stream.mag_heading
    for i in range(ev.t_s.size):
        k, r, t = ev.kind[i], ev.row[i], float(ev.t_s[i])
        st.attitude(float(roll[i]), float(pitch[i]))
        init = None
        if k == GPS_POS:
            init = st.add_fix(t, g.pos_enu_m[r], float(g.hdop[r]), float(g.vdop[r]))
        elif k == GPS_VEL:
            init = st.add_course(t, float(v.course_rad[r]), float(v.speed_mps[r]),
                                 turned(t - v.delay_s, t))
        elif k in (WHEEL, RADAR):
            blk = stream.wheel if k == WHEEL else stream.radar
            if k == WHEEL or st.speed_mps is None:
                st.add_speed(float(blk.speed_mps[r]))
        elif k == MAG:
            init = st.add_heading(t, float(m.heading_rad[r]))
        if init is None:
            init = st.parked_timeout(t)
        if init is not None:
            return init, i + 1
    raise EstimationError(
        "the EKF could not start: no heading from GPS course (never above "
        f"{cfg.min_course_speed_mps} m/s), magnetometer or {cfg.init_min_displacement_m} m "
        f"of displacement between fixes, and never parked {cfg.init_max_wait_s} s after the "
        "first fix")


@dataclass(frozen=True)
class ForwardPass:
    """What the forward filter produced at every node (a measurement epoch).

    Attributes:
        node_t_s: (M,) node times, s since t0.
        x_post: (M, n) state after the node's updates.
        p_nav_post: (M, 7, 7) covariance of (p, v, psi) after the node's updates.
        last_gps_s: (M,) time of the last GPS fix used at each node, s.
        p_post, x_prior: (M, n, n) full covariance after, (M, n) state before the node's
            updates; only when kept for smoothing, else None.
        dt_s, dpsi_rad, dv_mps, dp_m: increments of the segment ending at each node (index
            0 unused).
        out_t_s: (K,) output times, s; out_node: (K,) node each is predicted from;
            out_inc: the increments from that node to the output time.
        counts: accepted/gated/skipped tallies.
        init: the initial state.
        restart: (M,) True where the state was re-initialised from the receiver (RTS does
            not smooth across).
        q_scale: (M,) the integrity's process-noise scale of the segment ending at each
            node (RTS uses it; the one-off inflations of P it does not: spread over the
            segments as white noise they would stop the correction after an outage from
            reaching back into it, where the model's own noise shapes it right).
        events: the integrity events, in time order.
        bias_inc: with the bias states, each segment's
            :class:`~agrinav_ekf.model.BiasIncrements` (index 0 unused), else None.
        prior_q: node index -> the covariance (n, n) the integrity added at that node (an
            inflation): RTS adds it to the node's prior, so that a correction the forward
            pass did not carry across the inflation is not carried back across it either.
        outage_q: (node index, start of the outage s, intensity m^2/s^3) of each
            after-outage inflation (:meth:`~agrinav_ekf.core.EkfCore._inflate_outage`):
            RTS spreads it over the outage's segments as a velocity noise.
        measured: (M,) True at nodes that had measurements (a node without is a pure
            prediction).
    """

    node_t_s: np.ndarray
    x_post: np.ndarray
    p_nav_post: np.ndarray
    last_gps_s: np.ndarray
    p_post: np.ndarray | None
    x_prior: np.ndarray | None
    dt_s: np.ndarray
    dpsi_rad: np.ndarray
    dv_mps: np.ndarray
    dp_m: np.ndarray
    out_t_s: np.ndarray
    out_node: np.ndarray
    out_inc: Increments
    counts: UpdateCounts
    init: InitialState
    restart: np.ndarray
    q_scale: np.ndarray
    events: tuple[BackendEvent, ...]
    bias_inc: BiasIncrements | None = None
    prior_q: dict[int, np.ndarray] = field(default_factory=dict)
    outage_q: tuple[tuple[int, float, float], ...] = ()
    measured: np.ndarray | None = None


def fill_node_gaps(nodes_s: np.ndarray, ev_node: np.ndarray, max_gap_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (s) with extra ones in every gap longer than ``max_gap_s`` (s; equal pieces),
    and the measurements' node indices ``ev_node`` moved to the new numbering. Without
    speed sensors a GPS outage has no measurement at all; the extra nodes give the RTS pass
    (and the outputs) states inside it, not one dead-reckoning leg from its start."""
    gaps = np.diff(nodes_s)
    long = np.flatnonzero(gaps > max_gap_s) if max_gap_s > 0 else np.zeros(0, dtype=int)
    if not long.size:
        return nodes_s, ev_node
    extra = []
    for i in long.tolist():
        k = math.ceil(gaps[i] / max_gap_s)
        extra.append(nodes_s[i] + gaps[i] * np.arange(1, k) / k)
    new = np.concatenate([nodes_s] + extra)
    new.sort(kind="stable")
    return new, np.searchsorted(new, nodes_s[ev_node])


def _with_fitted_delay(stream: MeasurementStream, imu: _Imu, cfg: EkfConfig,
                       counts: UpdateCounts) -> MeasurementStream:
    """The stream with its GPS course delay fitted on the run (``fit_course_delay``;
    :func:`~agrinav_ekf.course_delay.fit_course_delay`), noted in ``counts``."""
    v = stream.gps_vel
    if not cfg.fit_course_delay or v is None or not len(v):
        return stream
    fin = np.all(np.isfinite(v.vel_en_mps), axis=1) & np.isfinite(v.t_s)
    lever = np.asarray(stream.vehicle.gps_antenna_m, dtype=float)[:2]
    fit = fit_course_delay(imu.t_s, imu.yaw_rate, v.t_s[fin], v.vel_en_mps[fin], lever,
                           v.delay_s)
    counts.notes.append(fit.line())
    if not fit.fitted or fit.delay_s == v.delay_s:
        return stream
    return replace(stream, gps_vel=replace(v, delay_s=fit.delay_s))


def forward_pass(stream: MeasurementStream, config: EkfConfig, keep: bool = False,
                 core_class: type[EkfCore] = EkfCore) -> tuple[ForwardPass, EkfCore]:
    """Run the EKF forward over the stream; ``keep`` stores what the RTS pass needs;
    ``core_class`` computes the steps (:class:`~agrinav_ekf.reference.ReferenceCore`: the
    readable form)."""
    cfg = config
    counts = UpdateCounts()
    layout = layout_for(stream.receiver, cfg)
    ev = _events(stream, cfg, counts)
    imu = _Imu.of(stream, counts)
    if not imu.t_s.size:
        raise InputError(IMU_MISSING)
    stream = _with_fitted_delay(stream, imu, cfg, counts)
    nhc_t = np.zeros(0)
    if cfg.nhc or cfg.zupt:  # constraint epochs on the output grid, where the IMU is held
        r = cfg.nhc_rate_hz
        nhc_t = np.arange(math.ceil(imu.t_s[0] * r), math.floor(imu.t_s[-1] * r) + 1) / r
        nhc_t = nhc_t[imu.held(nhc_t, cfg.imu_gap_s) >= 0]
        order = np.lexsort((np.concatenate([ev.kind, np.full(nhc_t.size, NHC, np.int8)]),
                            np.concatenate([ev.t_s, nhc_t])))
        ev = _Events(np.concatenate([ev.t_s, nhc_t])[order],
                     np.concatenate([ev.kind, np.full(nhc_t.size, NHC, np.int8)])[order],
                     np.concatenate([ev.row, np.arange(nhc_t.size)])[order])
    bias_t, bias_v, bias_from_s = gyro_bias_track(stream, ev, imu, cfg)
    init, first = _start(stream, ev, imu, cfg, layout)
    if first > 1:
        counts.bump("skipped", "before start-up", first - 1)
    ev = _Events(ev.t_s[first:], ev.kind[first:], ev.row[first:])
    t_init = init.t_s
    t_end = max(float(ev.t_s[-1]) if ev.t_s.size else t_init,
                float(imu.t_s[-1]) if imu.t_s.size else t_init)
    rate = cfg.output_rate_hz
    k0 = math.ceil(t_init * rate - 1e-9)
    k1 = math.floor(t_end * rate + 1e-9)
    out_t = np.arange(k0, k1 + 1) / rate
    out_t = out_t[(out_t >= t_init) & (out_t <= t_end)]
    # epochs: runs of measurement times closer than epoch_merge_s share one node, at the
    # latest of their times; within a node, events go by kind (wheel then radar: fused)
    if ev.t_s.size:
        new_node = np.concatenate([[True], np.diff(ev.t_s) > cfg.epoch_merge_s])
        cluster = np.cumsum(new_node) - 1
        last = np.concatenate([np.flatnonzero(new_node)[1:] - 1, [ev.t_s.size - 1]])
        nodes = np.concatenate([[t_init], ev.t_s[last]])
        order = np.lexsort((ev.kind, cluster))
        ev = _Events(ev.t_s[order], ev.kind[order], ev.row[order])
        ev_node = cluster[order] + 1
    else:
        ev_node = np.zeros(0, dtype=np.int64)
        nodes = np.array([t_init])
    nodes, ev_node = fill_node_gaps(nodes, ev_node, cfg.max_node_gap_s)

    # time grid: every node, output time and IMU sample, from a little before the start
    # (the GPS course delay looks back) to the end; the IMU input is held over each step
    delay = stream.gps_vel.delay_s if stream.gps_vel is not None else 0.0
    t_grid0 = t_init - max(delay, 0.0) - 1.0
    tin = imu.t_s[(imu.t_s > t_grid0) & (imu.t_s < t_end)]
    grid = np.unique(np.concatenate([[t_grid0], tin, nodes, out_t]))
    held = imu.held(grid[:-1], cfg.imu_gap_s)
    ok = held >= 0
    hi = np.maximum(held, 0)
    acc = np.where(ok[:, None], imu.accel[hi] if imu.t_s.size else np.zeros(3), 0.0)
    yaw = np.where(ok, imu.yaw_rate[hi] if imu.t_s.size else 0.0, 0.0)
    if bias_t.size:  # each step takes the bias tracked at or before its start
        ib = np.searchsorted(bias_t, grid[:-1], side="right") - 1
        yaw = yaw - np.where(ib >= 0, bias_v[np.maximum(ib, 0)], 0.0)
    w, a, pa = cumulative_inputs(np.diff(grid), acc, yaw)
    ni = np.searchsorted(grid, nodes)
    m = nodes.size
    seg = segment_increments(w, a, pa, grid, ni[:-1], ni[1:])
    bias_inc = None
    if layout.bias:  # what a unit bias does over each segment (index 0 unused)
        bi = bias_increments(w, np.diff(grid), grid, ni[:-1], ni[1:])
        bias_inc = BiasIncrements(np.vstack([np.zeros((1, 2)), bi.mv]),
                                  np.vstack([np.zeros((1, 2)), bi.mp]))
    dt_s = np.concatenate([[0.0], seg.t_s])
    dpsi = np.concatenate([[0.0], seg.dpsi_rad])
    dv = np.vstack([np.zeros((1, 3)), seg.dv_mps])
    dp = np.vstack([np.zeros((1, 3)), seg.dp_m])
    out_node = np.searchsorted(nodes, out_t, side="right") - 1
    out_inc = segment_increments(w, a, pa, grid, ni[out_node], np.searchsorted(grid, out_t))

    # per-event auxiliaries, vectorized: attitude (at the event's own time), GPS delay
    roll, pitch = imu.attitude(ev.t_s)
    delay_dv = np.zeros((ev.t_s.size, 2))
    delay_dpsi = np.zeros(ev.t_s.size)
    isv = np.flatnonzero(ev.kind == GPS_VEL)
    if isv.size and delay > 0:
        te = ev.t_s[isv]
        tb = np.maximum(te - delay, grid[0])
        we, wb = np.interp(te, grid, w), np.interp(tb, grid, w)
        dax = np.interp(te, grid, a[:, 0]) - np.interp(tb, grid, a[:, 0])
        day = np.interp(te, grid, a[:, 1]) - np.interp(tb, grid, a[:, 1])
        c, s = np.cos(we), np.sin(we)
        delay_dv[isv, 0] = c * dax + s * day
        delay_dv[isv, 1] = -s * dax + c * day
        delay_dpsi[isv] = we - wb
    # the antenna's turn velocity, removed from each GPS velocity (gps_velocity_at_origin)
    lever_yaw = np.zeros(ev.t_s.size)
    lever_lv = np.zeros((ev.t_s.size, 2))
    if isv.size and cfg.gps_velocity_lever_arm and imu.t_s.size:
        tb = ev.t_s[isv] - max(delay, 0.0)
        hv = imu.held(tb, cfg.imu_gap_s)
        lever_yaw[isv] = np.where(hv >= 0, imu.yaw_rate[np.maximum(hv, 0)], 0.0)
        rb, pb = imu.attitude(tb)
        lever_lv[isv] = antenna_lever_level_m(np.asarray(stream.vehicle.gps_antenna_m), rb, pb)
    # constraint epochs: the held yaw rate (the lever of the origin ahead of the axle),
    # standstill, and the epoch's mean yaw rate (its bias while still)
    isn = np.flatnonzero(ev.kind == NHC)
    nhc_yaw = np.zeros(ev.t_s.size)
    nhc_still = np.zeros(ev.t_s.size, dtype=bool)
    nhc_mean_yaw = np.zeros(ev.t_s.size)
    if isn.size:
        te = ev.t_s[isn]
        nhc_yaw[isn] = np.interp(te, grid[:-1], yaw)
        if cfg.zupt:
            nhc_still[isn] = standstill_at(te, stream.imu, stream.gps_vel,
                                           stream.wheel if cfg.use_wheel else None,
                                           stream.radar if cfg.use_radar else None,
                                           stream.receiver, cfg.still_window_s,
                                           cfg.still_gps_speed_mps)
            span = 1.0 / cfg.nhc_rate_hz
            nhc_mean_yaw[isn] = (np.interp(te, grid, w) - np.interp(te - span, grid, w)) / span
    nhc_yaw_l, nhc_still_l = nhc_yaw.tolist(), nhc_still.tolist()
    nhc_mean_l = nhc_mean_yaw.tolist()
    lever_on = bool(cfg.gps_velocity_lever_arm)
    holdoff = cfg.mag_course_holdoff_s
    last_course = -math.inf
    mag_held = 0

    core = core_class(cfg, layout, stream.vehicle, init)
    core.counts = counts
    if stream.gps_pos is not None and len(stream.gps_pos):
        core.set_rate_factor(rate_sigma_factor(fix_interval_s(stream.gps_pos.t_s),
                                               stream.receiver.white_decorrelation_s),
                             white_sigma_per_hdop_m(stream.receiver))
    core.set_course_sigma(stream.receiver.course_sigma_deg)
    n = layout.n
    x_post = np.zeros((m, n))
    p_nav = np.zeros((m, NAV, NAV))
    last_gps = np.zeros(m)
    x_prior = np.zeros((m, n)) if keep else None
    p_post = np.zeros((m, n, n)) if keep else None
    restart = np.zeros(m, dtype=bool)
    q_scale_l = [1.0] * m
    prior_q: dict[int, np.ndarray] = {}
    outage_q: list[tuple[int, float, float]] = []
    measured = np.zeros(m, dtype=bool)
    measured[ev_node] = True

    dv_l, dp_l = dv.tolist(), dp.tolist()
    dt_l, dpsi_l, nodes_l = dt_s.tolist(), dpsi.tolist(), nodes.tolist()  # floats: cheaper
    g, v, wh, ra, mg = stream.gps_pos, stream.gps_vel, stream.wheel, stream.radar, \
        stream.mag_heading
    kinds = ev.kind.tolist()
    rows = ev.row.tolist()
    ev_node_l = ev_node.tolist()
    roll_l, pitch_l = roll.tolist(), pitch.tolist()
    wh_v = wh.speed_mps.tolist() if wh is not None else []
    ra_v = ra.speed_mps.tolist() if ra is not None else []
    ne = len(kinds)
    e = 0
    untracked = untracked_heading_noise(cfg)
    for j in range(m):  # per node: one closed-form predict, then that node's updates
        if j:
            if untracked:  # more heading noise until the gyro bias is tracked
                core.q_psi_extra = untracked if nodes_l[j - 1] < bias_from_s else 0.0
            q_scale_l[j] = core.q_scale
            if bias_inc is not None:
                core.predict(dt_l[j], dpsi_l[j], dv_l[j], dp_l[j],
                             BiasIncrements(bias_inc.mv[j], bias_inc.mp[j]))
            else:
                core.predict(dt_l[j], dpsi_l[j], dv_l[j], dp_l[j])
            core.t_s = nodes_l[j]
        if keep:
            x_prior[j] = core.x
        while e < ne and ev_node_l[e] == j:
            k, r = kinds[e], rows[e]
            if k == WHEEL:
                if e + 1 < ne and kinds[e + 1] == RADAR and ev_node_l[e + 1] == j:
                    core.speeds(wh_v[r], ra_v[rows[e + 1]], roll_l[e], pitch_l[e])
                    e += 1
                else:
                    core.speed(wh_v[r], False, roll_l[e], pitch_l[e])
            elif k == RADAR:
                core.speed(ra_v[r], True, roll_l[e], pitch_l[e])
            elif k == GPS_POS:
                core.gps_position(g.pos_enu_m[r], float(g.hdop[r]), float(g.vdop[r]),
                                  float(g.age_s[r]), roll_l[e], pitch_l[e])
            elif k == GPS_VEL:
                vel, spd, crs = v.vel_en_mps[r], float(v.speed_mps[r]), float(v.course_rad[r])
                if lever_on:
                    vel, spd, crs = gps_velocity_at_origin(
                        vel, float(lever_yaw[e]), float(core.x[PSI] - delay_dpsi[e]),
                        lever_lv[e])
                core.gps_velocity(vel, spd, crs, delay_dv[e], float(delay_dpsi[e]))
                if spd >= cfg.min_course_speed_mps:
                    last_course = float(ev.t_s[e])
            elif k == NHC:
                if nhc_still_l[e]:
                    core.zupt(nhc_mean_l[e] if layout.bias else None)
                elif cfg.nhc:
                    core.nhc(nhc_yaw_l[e], roll_l[e], pitch_l[e])
            elif float(ev.t_s[e]) - last_course < holdoff:
                mag_held += 1
            else:
                core.magnetometer(float(mg.heading_rad[r]))
            e += 1
        x_post[j] = core.x
        p_nav[j] = core.p[:NAV, :NAV]
        last_gps[j] = core.last_gps_s
        if keep:
            p_post[j] = core.p
        if core.was_reset:
            restart[j] = True
            core.was_reset = False
        if core.prior_q is not None:
            prior_q[j] = core.prior_q
            core.prior_q = None
        if core.outage_q is not None:
            outage_q.append((j, *core.outage_q))
            core.outage_q = None
    if mag_held:
        counts.bump("skipped", "magnetometer while the GPS course is used", mag_held)
    fp = ForwardPass(nodes, x_post, p_nav, last_gps, p_post, x_prior, dt_s, dpsi, dv, dp,
                     out_t, out_node, out_inc, counts, init, restart, np.array(q_scale_l),
                     tuple(core.events), bias_inc, prior_q, tuple(outage_q), measured)
    return fp, core


def predict_outputs(x: np.ndarray, p_nav: np.ndarray, inc: Increments, q_pos: np.ndarray,
                    q_vel: np.ndarray, q_psi: float) -> tuple[np.ndarray, np.ndarray]:
    """States (K, 7) and East/North sigmas (K, 2), m, predicted from node states ``x``
    (K, n) with (p, v, psi) covariances ``p_nav`` (K, 7, 7) over the increments ``inc``
    (vectorized :func:`~agrinav_ekf.model.predict_mean` and the p rows of F P F^T + Q)."""
    t = inc.t_s
    psi = x[:, PSI]
    c, s = np.cos(psi), np.sin(psi)
    dp, dv = inc.dp_m, inc.dv_mps
    out = x[:, :NAV].copy()
    out[:, 0] += x[:, 3] * t + c * dp[:, 0] - s * dp[:, 1]
    out[:, 1] += x[:, 4] * t + s * dp[:, 0] + c * dp[:, 1]
    out[:, 2] += x[:, 5] * t + dp[:, 2]
    out[:, 3] += c * dv[:, 0] - s * dv[:, 1]
    out[:, 4] += s * dv[:, 0] + c * dv[:, 1]
    out[:, 5] += dv[:, 2]
    out[:, PSI] = wrap_angle(psi + inc.dpsi_rad)
    k = x.shape[0]
    f = np.zeros((k, 2, NAV))
    f[:, 0, 0] = f[:, 1, 1] = 1.0
    f[:, 0, 3] = f[:, 1, 4] = t
    col = np.column_stack([-s * dp[:, 0] - c * dp[:, 1], c * dp[:, 0] - s * dp[:, 1]])
    f[:, 0, PSI], f[:, 1, PSI] = col[:, 0], col[:, 1]
    var = np.einsum("kij,kjl,kil->ki", f, p_nav, f)
    var += (q_pos[None, :2] * t[:, None] + q_vel[None, :2] * (t**3)[:, None] / 3.0
            + q_psi * t[:, None] / 5.0 * col**2)
    return out, np.sqrt(np.maximum(var, 0.0))


def trajectory_of(name: str, stream: MeasurementStream, fp: ForwardPass, core: EkfCore,
                  x_nodes: np.ndarray, p_nav_nodes: np.ndarray) -> Trajectory:
    """The trajectory at the output times, predicted from the given node states."""
    j = fp.out_node
    out, sig = predict_outputs(x_nodes[j], p_nav_nodes[j], fp.out_inc, core.q_pos,
                               core.q_vel, core.q_psi)
    dr = fp.out_t_s - fp.last_gps_s[j] > core.cfg.dead_reckoning_after_s
    return Trajectory(name, stream.t0_ns, stream.crs, fp.out_t_s.copy(), out[:, 0:3].copy(),
                      out[:, 3:6].copy(), out[:, PSI].copy(), sig, None, dr, fp.events)
