"""The smoother's engine, ``FgStreaming``: keyframe schedule, delayed GPS velocity, start-up,
ISAM2 and recovery. What the factors are is ``agrinav_fg.graph``'s; the IMU samples are
buffered by ``agrinav_fg.imu``; the keys are ``agrinav_fg.keys``'.

Keyframes are created at GPS epochs and on a fixed schedule between them (FgConfig
``keyframe_rate_hz``). A keyframe stays open (it takes the fixes, speeds and magnetometer of
its epoch) until time moves past it, then goes to the solver and its at-time estimate is
emitted. GPS velocity and course describe ``t - delay``: they wait for the keyframe after
that time, or go between the bracketing keyframes of the window.

The delay is the stream's until the smoother's own heading track pins a better one through
a turn (``agrinav_fg.delay``, re-fitted every few seconds over the last minute): a front
end's fit on a short drive can be off by a third of a second, which puts ``2 v`` times that
into the track at every U-turn.

The solver is GTSAM's ``IncrementalFixedLagSmoother``: every new key is given its
keyframe's timestamp, so keys leave the window together with the factors that hold them.
If GTSAM throws (an indeterminate system after a long outage, say) the engine starts a fresh
smoother from the last good state with priors on everything and counts the reset; if even
that fails it waits to re-initialize from the next GPS fixes. It never raises on data.

One cohesive thing: the engine's schedule and its recovery share one state; the factors,
keys, IMU buffer, delay fit, start-up and integrity monitor are their own modules.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from agrinav.backend import StreamSetup
from agrinav.frames import wrap_angle
from agrinav.stream import (
    GpsPositionRecord,
    GpsVelocityRecord,
    HeadingRecord,
    HitchRecord,
    ImuRecord,
    Measurement,
    SpeedRecord,
    SpeedSource,
)
from agrinav.trajectory import BackendEvent, Estimate, EventKind
from agrinav_fg import factors as fac
from agrinav_fg.config import FgConfig
from agrinav_fg.delay import DelayFit, DelayTracker
from agrinav_fg.graph import (
    GraphBuilder,
    KeyframeState,
    OpenKeyframe,
    UnaryInputs,
    cross3,
    origin_estimate,
    speed_rows,
)
from agrinav_fg.imu import ImuBuffer
from agrinav_fg.integrity import DivergenceMonitor
from agrinav_fg.solver import Recording, WindowSolver
from agrinav_fg.startup import initial_heading

_EPS_T = 1e-9
_GRAVITY_MPS2 = 9.80665


# Finite-value checks per record type: one sum per vector (NaN and inf propagate); these
# run for every record (a sum over tolist() costs a fifth of a numpy dot product on 3-vectors).

def _imu_finite(m: ImuRecord) -> bool:
    return math.isfinite(sum(m.accel_tractor_mps2.tolist()) + sum(m.gyro_tractor_radps.tolist())
                         + m.roll_rad + m.pitch_rad)


def _gps_finite(m: GpsPositionRecord) -> bool:
    p = m.pos_enu_m
    return math.isfinite(float(p @ p))


def _gps_velocity_finite(m: GpsVelocityRecord) -> bool:
    v = m.vel_en_mps
    return math.isfinite(float(v @ v) + m.course_rad + m.speed_mps + m.delay_s)


def _speed_finite(m: SpeedRecord) -> bool:
    return math.isfinite(m.speed_mps)


def _heading_finite(m: HeadingRecord) -> bool:
    return math.isfinite(m.heading_rad) or not m.valid


def _hitch_finite(m: HitchRecord) -> bool:
    return True


@dataclass
class _Delayed:
    """GPS velocity/course describing ``t_s`` (report time minus delay)."""

    t_s: float
    rec: GpsVelocityRecord


class _Thinning:
    """About one record per ``period_s`` from a faster stream: a record is taken when it
    comes at least the period, less half the stream's own interval, after the last one
    taken (so a 1 Hz stream with jitter keeps every record at a 1 s period, and 10 Hz
    keeps every tenth)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._prev_t = -math.inf  # the last record seen ...
        self._taken_t = -math.inf  # ... and taken, s

    def take(self, t_s: float) -> bool:
        step = t_s - self._prev_t
        self._prev_t = t_s
        if t_s - self._taken_t < self.period_s - 0.5 * min(step, self.period_s):
            return False
        self._taken_t = t_s
        return True


class FgStreaming:
    """The online fixed-lag smoother (streaming back end ``fg``).

    Args:
        setup: time origin, CRS, vehicle geometry and receiver model.
        lag_s: smoother window, s (None: ``config.lag_s``, default 10 s).
        config: tunables (None: defaults).
        record: keep every factor and keyframe estimate for a later full smoothing pass
            (:meth:`recording`; used by :class:`agrinav_fg.FgBackend` in batch mode).
    """

    name = "fg"

    def __init__(self, setup: StreamSetup, lag_s: float | None = None,
                 config: FgConfig | None = None, record: bool = False) -> None:
        cfg = config or FgConfig()
        if lag_s is not None:
            cfg = replace(cfg, lag_s=float(lag_s))
        self.cfg = cfg
        self.setup = setup
        self.graph = GraphBuilder(cfg, setup.vehicle, setup.receiver)
        self._colored_dim = self.graph.colored.dim if self.graph.colored is not None else 0
        self._imu = ImuBuffer(cfg)
        self.counts: dict[str, int] = {}
        self.resets = 0  # solver resets
        self.events: list[BackendEvent] = []  # every restart, in time order
        self._monitor = DivergenceMonitor(cfg.nis_gate_2dof, cfg.nis_gate_1dof,
                                          cfg.divergence_s, cfg.nis_window,
                                          cfg.nis_window_mean) \
            if cfg.divergence_check else None
        self._fix_var_m2 = self.graph.fix_variance_m2()
        self._restart: str | None = None  # a divergence's reason until the next fix
        self._last_vel: GpsVelocityRecord | None = None
        self._first_input_t = math.nan  # the first record of a stretch without estimates
        self._gave_up = False
        self._delay = DelayTracker(cfg, float(self.graph.r_ant[0]))
        self.estimates: list[Estimate] = []
        self._solver = WindowSolver(cfg, self._colored_dim, record)
        self.update_wall_s = self._solver.update_wall_s  # per keyframe update, s (benchmarks)
        self._next_index = 0
        self._last_t = -math.inf
        self._last_gps_used_t = -math.inf
        self._fix_gap_s = 0.0  # between the last two fixes used (not across an outage), s
        self._thin_pos = _Thinning(cfg.keyframe_period_s) if cfg.gps_thin_to_keyframes else None
        self._thin_vel = _Thinning(cfg.keyframe_period_s) if cfg.gps_thin_to_keyframes else None
        self._mag: tuple[float, float] | None = None
        self._merge_s = cfg.keyframe_merge_s
        # record type -> (finite-value check, handler)
        self._handlers = {
            ImuRecord: (_imu_finite, self._on_imu),
            GpsPositionRecord: (_gps_finite, self._on_gps),
            GpsVelocityRecord: (_gps_velocity_finite, self._on_gps_velocity),
            SpeedRecord: (_speed_finite, self._on_speed),
            HeadingRecord: (_heading_finite, self._on_heading),
            HitchRecord: (_hitch_finite, self._on_hitch)}
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        """Forget the graph: wait for initialization from the next data."""
        self._solver.clear()
        self._initialized = False
        self._open: OpenKeyframe | None = None
        self._last: KeyframeState | None = None
        self._window: deque[tuple[float, KeyframeState]] = deque()
        self._late = gtsam.NonlinearFactorGraph()
        self._delayed: list[_Delayed] = []
        self._imu.drop()
        self._speed_acc: dict[SpeedSource, list[tuple[float, float]]] = {}
        self._next_kf_t = math.inf
        # fixes before start-up (heading from displacement), the last
        # init_max_displacement_age_s of them: a 20 Hz receiver's last 64 fixes were 3 s,
        # too short to see a slow rover's 3 m
        self._fixes: deque[tuple[float, np.ndarray]] = deque()
        self._last_fix_index = -1  # the newest keyframe that holds a fix
        self._pre_vel: GpsVelocityRecord | None = None
        self._delay.clear()
        self._pre_speed: tuple[float, float] | None = None
        self._heading_known = True
        self._first_fix_t = math.nan  # the first fix waiting for a start-up heading
        self._acc_lp = np.zeros(2)  # low-passed forward/left acceleration, m/s^2 (attitude)
        if self._monitor is not None:
            self._monitor.clear()

    def _stamp(self, t: float) -> float:
        """The smoother timestamp of a key created at ``t``: times are quantized to
        ``marginalize_step_s`` so that keys leave the window in groups, every few updates,
        instead of one keyframe per update (see FgConfig)."""
        q = self.cfg.marginalize_step_s
        return math.floor(t / q) * q if q > 0 else t

    def _count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    @property
    def imu_mode(self) -> bool:
        return self._imu.seen

    @property
    def delay_fit(self) -> DelayFit | None:
        """The last pinned course-delay re-fit (None: the stream's delay was kept)."""
        return self._delay.fit

    def latest(self) -> Estimate | None:
        """The newest keyframe estimate so far."""
        return self.estimates[-1] if self.estimates else None

    def recording(self) -> Recording:
        """What was handed to the solver so far (an engine made with ``record=True``)."""
        return self._solver.recording()

    # ------------------------------------------------------------------ push

    def push(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (time order); return the estimate of the keyframe that
        this measurement completed, if any (the newest one when several completed)."""
        # this runs for every record (~230 per second of a run): one dict look-up for the
        # handler and an inline check for keyframe work instead of calls
        n_before = len(self.estimates)
        t = float(measurement.t_s)
        if not math.isfinite(t):
            self._count("non-finite time skipped")
            return None
        if t < self._last_t - _EPS_T:
            self._count("time going backwards skipped")
            return None
        if t > self._last_t:
            self._last_t = t
        entry = self._handlers.get(type(measurement)) or self._handler_of(measurement)
        if entry is None:
            return None
        finite, handler = entry
        if not finite(measurement):
            self._count(f"{type(measurement).__name__}: non-finite values skipped")
            return None
        if self._initialized:
            op = self._open
            if (t > op.t_s + self._merge_s) if op is not None \
                    else (t >= self._next_kf_t - _EPS_T):
                self._advance_to(t)
        elif not self._gave_up:
            self._check_give_up(t)
        handler(measurement)
        return self.estimates[-1] if len(self.estimates) > n_before else None

    def _event(self, t_s: float, kind: EventKind, detail: str) -> None:
        self.events.append(BackendEvent(float(t_s), kind, detail))

    def _check_give_up(self, t: float) -> None:
        """Inputs for ``give_up_after_s`` without an estimate: say so, once a stretch."""
        if math.isnan(self._first_input_t):
            self._first_input_t = t
        elif t - self._first_input_t >= self.cfg.give_up_after_s:
            self._gave_up = True
            fixes = self.counts.get("GPS fixes before the heading was known (start-up) skipped",
                                    0)
            why = ("no usable GPS fix yet" if not self._fixes else
                   f"{fixes} fixes but no heading yet")
            self._event(t, EventKind.GAVE_UP,
                        f"no estimate for {t - self._first_input_t:.0f} s of inputs: {why}")

    def _handler_of(self, m: Measurement) -> tuple | None:
        """(check, handler) of a record whose type is a subclass of a stream record (None,
        counted, for an unknown type)."""
        for typ, h in self._handlers.items():
            if isinstance(m, typ):
                return h
        self._count(f"unknown record type {type(m).__name__} skipped")
        return None

    def _on_hitch(self, m: HitchRecord) -> None:
        """The implement track is computed from the trajectory (agrinav.implement)."""

    def finish(self) -> Estimate | None:
        """Hand the open keyframe (if any) to the smoother; call at the end of a stream."""
        n_before = len(self.estimates)
        if self._open is not None:
            self._flush()
        return self.estimates[-1] if len(self.estimates) > n_before else None

    def _advance_to(self, t: float) -> None:
        """Flush the open keyframe once time has moved past it and create the scheduled
        keyframes up to ``t``."""
        while self._initialized:
            if self._open is not None and t > self._open.t_s + self.cfg.keyframe_merge_s:
                self._flush()
                continue
            if self._open is None and t >= self._next_kf_t - _EPS_T:
                self._create_keyframe(self._next_kf_t)
                continue
            break

    # ------------------------------------------------------------------ records

    def _on_imu(self, m: ImuRecord) -> None:
        if not self._initialized:
            self._imu.note_before_start(m)
        elif self._imu.seen:
            self._imu.add(m)
        else:
            self._count("IMU records after start-up without IMU ignored")

    def _gps_ok(self, m: GpsPositionRecord) -> bool:
        if m.fix_quality == 0:
            self._count("GPS fixes without a fix (quality 0) skipped")
            return False
        if m.fix_quality == 6:
            self._count("GPS fixes in receiver dead reckoning (quality 6) skipped")
            return False
        if m.age_s > self.cfg.gps_max_age_s:
            self._count(f"GPS fixes older than {self.cfg.gps_max_age_s:g} s skipped")
            return False
        return True

    def _on_gps(self, m: GpsPositionRecord) -> None:
        if not self._gps_ok(m):
            return
        if not self._initialized:
            self._note_fix(m)
            self._try_initialize(m)
            return
        if self._thin_pos is not None and not self._thin_pos.take(m.t_s):
            self._count("GPS fixes thinned to the keyframe rate (not independent)")
            return
        if self._restart is not None:
            self._restart_from_receiver(m)
            return
        op = self._open
        if op is None and self._attach_to_last(m):
            return
        if op is None or abs(m.t_s - op.t_s) > self.cfg.keyframe_merge_s:
            if op is not None:
                self._flush()
            self._create_keyframe(m.t_s)
            op = self._open
        assert op is not None
        op.factors.add(self.graph.gps_position_factor(op.index, m))
        op.gps_used = True
        op.fix_enu_m = m.pos_enu_m
        self._note_fix_used(m.t_s)
        self._last_fix_index = op.index

    def _note_fix_used(self, t_s: float) -> None:
        gap = t_s - self._last_gps_used_t
        if gap <= self.cfg.dead_reckoning_after_s:
            self._fix_gap_s = gap
        self._last_gps_used_t = t_s

    def _note_fix(self, m: GpsPositionRecord) -> None:
        """Remember a fix before start-up (the last init_max_displacement_age_s of them)."""
        fixes = self._fixes
        fixes.append((m.t_s, np.asarray(m.pos_enu_m, dtype=float)))
        while fixes[0][0] < m.t_s - self.cfg.init_max_displacement_age_s:
            fixes.popleft()

    def _attach_to_last(self, m: GpsPositionRecord) -> bool:
        """A fix shortly after the committed keyframe (one without a fix) goes onto that
        keyframe, moved back by the antenna's velocity times the time between them; True
        when it did. Its own keyframe would make an IMU interval of a few hundredths of a
        second, whose information swamps the window's: a jittering 20 Hz receiver's thinned
        fix came 0.03 s after every few scheduled keyframes and ISAM2 threw
        "indeterminate linear system" at each (canada-rover: 8 solver resets in 45 s)."""
        last = self._last
        dt = m.t_s - last.t_s if last is not None else math.inf
        if not 0.0 < dt <= self.cfg.fix_attach_s or self._last_fix_index == last.index:
            return False
        r = last.pose.rotation().matrix()
        v_ant = last.vel_enu_mps + r @ cross3(last.omega_radps, self.graph.l_ant)
        back = replace(m, pos_enu_m=np.asarray(m.pos_enu_m, dtype=float) - v_ant * dt)
        self._late.add(self.graph.gps_position_factor(
            last.index, back, self.cfg.fix_attach_vel_sigma_mps * dt))
        self._count("GPS fixes attached to the keyframe just before them (time-corrected)")
        self._note_fix_used(m.t_s)
        self._last_fix_index = last.index
        return True

    def _on_gps_velocity(self, m: GpsVelocityRecord) -> None:
        if not self._initialized:
            self._pre_vel = m
            return
        if self._thin_vel is not None and not self._thin_vel.take(m.t_s):
            self._count("GPS velocities thinned to the keyframe rate (not independent)")
            return
        self._last_vel = m
        if self.cfg.delay_refit:
            last = self._last
            forward = m.speed_mps >= self.cfg.course_min_speed_mps and last is not None \
                and float(last.pose.rotation().matrix()[:, 0] @ last.vel_enu_mps) > 0.0
            if self._delay.note_course(m, forward):
                self._count("GPS course delay re-fitted from the heading track")
        d = _Delayed(m.t_s - max(self._delay.delay_of(m), 0.0), m)
        if not self._heading_known and m.speed_mps >= self.cfg.course_min_speed_mps \
                and self._restart is None:
            self._restart = (f"heading found from the GPS course ({m.speed_mps:.1f} m/s) "
                             "after a start with the heading unknown")
        elif self._monitor is not None and m.speed_mps >= self.cfg.course_min_speed_mps:
            self._check_speed(d)
        op, last = self._open, self._last
        newest_t = op.t_s if op is not None else last.t_s
        if d.t_s > newest_t + _EPS_T:
            self._delayed.append(d)
        elif op is not None and last is not None and d.t_s > last.t_s:
            self.graph.add_gps_velocity(op.factors, last, op.state, d.t_s, d.rec)
        elif last is None:
            self._count("GPS velocity older than the smoother window skipped")
        else:
            self._delayed_factor(d, into=op.factors if op is not None else self._late)

    def _on_speed(self, m: SpeedRecord) -> None:
        if not m.valid:
            self._count(f"{m.source.value} speeds flagged as outliers skipped")
            return
        if not self._initialized:
            self._pre_speed = (m.t_s, m.speed_mps)
            return
        self._speed_acc.setdefault(m.source, []).append((m.t_s, m.speed_mps))

    def _on_heading(self, m: HeadingRecord) -> None:
        if not m.valid:
            self._count("magnetometer headings flagged invalid skipped")
            return
        self._mag = (m.t_s, m.heading_rad)

    # ------------------------------------------------------------------ start-up

    def _try_initialize(self, m: GpsPositionRecord) -> None:
        psi = initial_heading(m.t_s, m.pos_enu_m, self._mag, self._pre_vel, self._pre_speed,
                              self._fixes, self.cfg)
        if math.isnan(self._first_fix_t):
            self._first_fix_t = m.t_s
        unknown = psi is None and m.t_s - self._first_fix_t >= self.cfg.unknown_heading_start_s
        if psi is None and not unknown:
            self._count("GPS fixes before the heading was known (start-up) skipped")
            return
        if unknown:
            self._count("starts with the heading unknown (no motion, no magnetometer)")
            self._start_at_fix(m, 0.0, math.pi)
            self._heading_known = False
            return
        self._start_at_fix(m, psi, None)

    def _start_at_fix(self, m: GpsPositionRecord, psi: float, psi_sigma: float | None,
                      bias: gtsam.imuBias.ConstantBias | None = None) -> None:
        """A new chain at fix ``m`` with heading ``psi`` (rad), the fix on its keyframe."""
        imu = self._imu.last
        roll, pitch = (imu.roll_rad, imu.pitch_rad) if imu is not None else (0.0, 0.0)
        pose = self.graph.start_pose(psi, roll, pitch, m.pos_enu_m)
        vel = np.zeros(3)
        v = self._pre_vel
        if v is not None and m.t_s - v.t_s <= 2.0:
            vel[:2] = v.vel_en_mps
        elif self._pre_speed is not None and m.t_s - self._pre_speed[0] <= 1.0:
            vel[:2] = self._pre_speed[1] * np.array([math.cos(psi), math.sin(psi)])
        self._start_chain(m.t_s, pose, vel, bias, None, psi_sigma=psi_sigma)
        self._first_input_t = math.nan
        self._on_gps(m)

    def _restart_from_receiver(self, m: GpsPositionRecord) -> None:
        """A divergence (or the heading found after an unknown start): a new chain at fix
        ``m``: heading from a recent GPS course (else the last estimate's), velocity from
        the GPS velocity, the IMU bias kept with its start-up prior, colored states and
        speed scales afresh."""
        reason, self._restart = self._restart, None
        if self._open is not None:
            self._flush()
        last = self._last
        v = self._last_vel
        moving = v is not None and m.t_s - v.t_s <= 2.0 \
            and v.speed_mps >= self.cfg.course_min_speed_mps
        if moving:
            psi = float(wrap_angle(v.course_rad))
        elif last is not None and self._heading_known:
            psi = fac.heading_of(last.pose.rotation().matrix())
        else:
            psi = None
        known = psi is not None
        self._event(m.t_s, EventKind.RESET, f"{reason}: restarted from the receiver"
                    + ("" if known else " (heading unknown)"))
        self._count("restarts from the receiver")
        self._reset_state()
        self._note_fix(m)
        if not moving:
            self._pre_vel = None
        else:
            self._pre_vel = v
        self._start_at_fix(m, psi if known else 0.0, None if known else math.pi,
                           last.bias if last is not None else None)
        self._heading_known = known

    def _start_chain(self, t: float, pose: gtsam.Pose3, vel: np.ndarray,
                     bias: gtsam.imuBias.ConstantBias | None, colored: np.ndarray | None,
                     psi_sigma: float | None, speed_scale: np.ndarray | None = None) -> None:
        """First keyframe of a (new) smoother with priors on every key."""
        cfg = self.cfg
        self._solver.restart()
        self._initialized = True
        self._window.clear()
        self._delayed.clear()
        self._late = gtsam.NonlinearFactorGraph()
        self._speed_acc.clear()
        i = self._next_index
        self._next_index += 1
        imu_mode = self._imu.seen
        if imu_mode and bias is None:
            bias = gtsam.imuBias.ConstantBias()
        op = self.graph.first_keyframe(
            i, t, self._stamp(t), pose, vel, bias, colored, speed_scale,
            cfg.init_heading_sigma_rad if psi_sigma is None else psi_sigma, imu_mode,
            self._imu.rate_at(t, bias))
        self._add_unary(op)
        self._open = op
        self._begin_interval(op.state)

    def _begin_interval(self, st: KeyframeState) -> None:
        self._next_kf_t = st.t_s + self.cfg.keyframe_period_s
        self._imu.begin(st.t_s, st.bias)

    # ------------------------------------------------------------------ keyframes

    def _attitude_sigma(self, prev: KeyframeState | None, st: KeyframeState,
                        still: bool) -> float:
        """Sigma (rad) of the front end's roll/pitch at keyframe ``st`` (after ``prev``).

        The front end levels its roll/pitch on the specific force and compensates the
        vehicle's acceleration only with a speed sensor (agrinav.preprocess): without one
        its tilt is off by about a/g whenever the vehicle accelerates, brakes or turns. The
        sigma then grows with the horizontal acceleration between the last two committed
        keyframes (``FgConfig.attitude_needs_speed``; the open keyframe's IMU prediction
        alone is too noisy on a rough-terrain rover)."""
        cfg = self.cfg
        if still or not cfg.attitude_needs_speed or any(self._speed_acc.values()) \
                or prev is None or not self._heading_known:
            return cfg.attitude_sigma_rad
        win = self._window
        if len(win) < 2:
            return cfg.attitude_sigma_rad
        a, b = win[-2][1], win[-1][1]
        dt = b.t_s - a.t_s
        if dt <= 0.0:
            return cfg.attitude_sigma_rad
        # the filter's tilt error is its low-passed a/g, in the tractor's axes (pitch from
        # the forward, roll from the lateral acceleration): a rover's jitter averages out,
        # a car's braking or a turn's centripetal acceleration does not. One error is
        # shared by the keyframes within the filter's memory: their sigmas are multiplied
        # by the root of their count, so that they do not average a bias down
        acc_body = b.pose.rotation().matrix().T @ ((b.vel_enu_mps - a.vel_enu_mps) / dt)
        mem = max(cfg.attitude_filter_memory_s, dt)
        self._acc_lp += min(dt / mem, 1.0) * (acc_body[:2] - self._acc_lp)
        acc = float(np.hypot(*self._acc_lp))
        if self._aided(st.t_s):
            # with fixes (and their velocities) the tilt is pinned anyway, and the
            # hand-held walk scored better with the tight factor there
            return cfg.attitude_sigma_rad
        return min(math.hypot(cfg.attitude_sigma_rad,
                              math.sqrt(mem / dt) * acc / _GRAVITY_MPS2),
                   max(cfg.attitude_max_sigma_rad, cfg.attitude_sigma_rad))

    def _aided(self, t_s: float) -> bool:
        """Is a keyframe at ``t_s`` still "with fixes": the last fix used at most
        ``attitude_aided_periods`` fix intervals (the keyframe period or the receiver's last
        fix gap, the longer) before it, and at most ``dead_reckoning_after_s``?"""
        cfg = self.cfg
        aided_s = min(cfg.attitude_aided_periods * max(cfg.keyframe_period_s, self._fix_gap_s),
                      cfg.dead_reckoning_after_s)
        return t_s - self._last_gps_used_t <= aided_s

    def _add_unary(self, op: OpenKeyframe, prev: KeyframeState | None = None) -> None:
        """Attitude, speeds with the non-holonomic constraint, magnetometer of ``op``
        (``prev``: the keyframe before it, None at a chain's first)."""
        st = op.state
        imu = self._imu.fresh(st.t_s)
        mag = None
        if self._mag is not None and \
                abs(self._mag[0] - st.t_s) <= 0.5 * self.cfg.keyframe_period_s:
            mag = self._mag[1]
            self._mag = None
        still = self.cfg.zupt and self._still(st.t_s, imu)
        inputs = UnaryInputs((imu.roll_rad, imu.pitch_rad) if imu is not None else None,
                             speed_rows(self._speed_acc, st.t_s, self.cfg), mag, still,
                             self._attitude_sigma(prev, st, still),
                             None if prev is None or self._aided(st.t_s)
                             else self.cfg.nhc_lateral_dr_sigma_mps)
        self._speed_acc = {}
        self.graph.add_unary(op.factors, st, self._imu.seen, inputs)

    def _still(self, t: float, imu: ImuRecord | None) -> bool:
        """Is the keyframe at ``t`` at standstill (FgConfig ``zupt``)?"""
        cfg = self.cfg
        v = self._last_vel
        gps = v if v is not None and t - v.t_s <= 1.5 else None
        if gps is not None and gps.speed_mps >= cfg.still_gps_speed_mps:
            return False
        samples = [s_ for s_ in self._speed_acc.values() if s_]
        if samples:
            return all(abs(sum(x[1] for x in s_) / len(s_)) < cfg.still_speed_mps
                       for s_ in samples)
        if gps is None or self._delay.delay_of(gps) > 0.3:
            return False
        return imu is None or float(np.linalg.norm(imu.gyro_tractor_radps)) \
            < cfg.still_gyro_radps

    def _create_keyframe(self, t: float) -> None:
        """A new keyframe at ``t`` linked to the last one; it stays open until flushed."""
        prev = self._last
        assert prev is not None and self._open is None
        j = self._next_index
        self._next_index += 1
        pim = self._imu.close(t, t - prev.t_s)
        if pim is None and self._imu.seen:
            self._count("keyframe intervals without IMU (constant-velocity model)")
        op = self.graph.next_keyframe(prev, j, t, self._stamp(t), pim, self._imu.seen,
                                      self._imu.rate_at(t, prev.bias))
        if pim is not None:
            r_prev = prev.pose.rotation().matrix()
            op.gyro_turn_rad = float(wrap_angle(
                fac.heading_of(r_prev @ pim.deltaRij().matrix()) - fac.heading_of(r_prev)))
        self._add_unary(op, prev)
        self._open = op
        still = []
        for d in self._delayed:
            if d.t_s <= t + _EPS_T:
                self.graph.add_gps_velocity(op.factors, prev, op.state, d.t_s, d.rec)
            else:
                still.append(d)
        self._delayed = still
        self._begin_interval(op.state)

    def _delayed_factor(self, d: _Delayed, into: gtsam.NonlinearFactorGraph) -> None:
        """GPS velocity and course at ``d.t_s`` between the bracketing window keyframes."""
        win = self._window
        times = [w[0] for w in win]
        k = bisect_left(times, d.t_s)
        if k == 0 or not win:
            self._count("GPS velocity older than the smoother window skipped")
            return
        if k >= len(win):
            a = b = win[-1][1]
        else:
            a, b = win[k - 1][1], win[k][1]
        oldest_safe = self._last.t_s - self.cfg.lag_s + 2.0 * self.cfg.keyframe_period_s
        if a.t_s < oldest_safe:
            self._count("GPS velocity older than the smoother window skipped")
            return
        self.graph.add_gps_velocity(into, a, b, d.t_s, d.rec)

    # ------------------------------------------------------------------ solve

    def _flush(self) -> None:
        """Hand the open keyframe to the smoother and emit its at-time estimate."""
        op = self._open
        assert op is not None
        self._open = None
        if self._late.size():
            op.factors.push_back(self._late)
            self._late = gtsam.NonlinearFactorGraph()
        try:
            st = self._solver.solve(op, self._imu.seen)
        except (RuntimeError, ValueError) as exc:
            self._recover(op, exc)
            return
        self._commit(st, op.gyro_turn_rad)
        if self._monitor is not None and op.fix_enu_m is not None and self._restart is None:
            d = self.graph.antenna_enu_m(st) - op.fix_enu_m
            sig2 = float(np.mean(st.sigma_en_m ** 2)) if np.all(np.isfinite(st.sigma_en_m)) \
                else 0.0
            why = self._monitor.position(st.t_s, float(d[0]), float(d[1]),
                                         sig2 + self._fix_var_m2)
            if why is not None:
                self._restart = why
        sc = st.speed_scale
        if self._monitor is not None and sc is not None and self._restart is None \
                and float(np.max(np.abs(sc - 1.0))) > self.cfg.speed_scale_bound:
            self._restart = (f"speed-scale states {sc[0]:.2f} (wheel) {sc[1]:.2f} (radar) "
                             f"beyond 1 +- {self.cfg.speed_scale_bound:g}")

    def _check_speed(self, d: _Delayed) -> None:
        """The committed keyframe nearest the time a GPS speed describes, against it."""
        win = self._window
        if not win or self._restart is not None:
            return
        k = bisect_left([w[0] for w in win], d.t_s)
        near = [win[j][1] for j in (k - 1, k) if 0 <= j < len(win)]
        st = min(near, key=lambda s_: abs(s_.t_s - d.t_s))
        if abs(st.t_s - d.t_s) > 0.5 * self.cfg.keyframe_period_s:
            return
        m = d.rec
        dv = float(np.hypot(st.vel_enu_mps[0], st.vel_enu_mps[1])) - m.speed_mps
        var = self.cfg.gps_vel_sigma_mps ** 2 + self.cfg.divergence_speed_sigma_mps ** 2 \
            + (0.05 * m.speed_mps) ** 2
        why = self._monitor.speed(st.t_s, dv, var)
        if why is not None:
            self._restart = why

    def _commit(self, st: KeyframeState, gyro_turn_rad: float = math.nan) -> None:
        self._last = st
        self._window.append((st.t_s, st))
        if self.cfg.delay_refit:
            self._delay.note_heading(st.t_s, fac.heading_of(st.pose.rotation().matrix()),
                                     float(st.omega_radps[2]), gyro_turn_rad)
        while self._window and self._window[0][0] < st.t_s - self.cfg.lag_s:
            self._window.popleft()
        dr = st.t_s - self._last_gps_used_t > self.cfg.dead_reckoning_after_s
        if not self._heading_known and st.heading_sigma_rad < self.cfg.heading_known_sigma_rad:
            self._heading_known = True
        self.estimates.append(origin_estimate(st, self.graph.r_imu, dr, self._heading_known))

    def _recover(self, op: OpenKeyframe, exc: Exception) -> None:
        """The solver threw: restart from the open keyframe's prediction with priors."""
        self.resets += 1
        self._count("smoother resets")
        base = op.state
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        lost = "; waiting for the next fixes to start again"
        if self._last is None or not np.all(np.isfinite(base.pose.translation())):
            self._event(base.t_s, EventKind.SOLVER_RESET, f"{first}{lost}")
            self._reset_state()
            return
        known = self._heading_known
        try:
            self._start_chain(base.t_s, base.pose, base.vel_enu_mps, base.bias, base.colored,
                              psi_sigma=self.cfg.init_heading_sigma_rad if known else math.pi,
                              speed_scale=base.speed_scale)
            self._flush_reset()
            self._event(base.t_s, EventKind.SOLVER_RESET,
                        f"{first}; restarted from the last good state")
        except (RuntimeError, ValueError):
            self._event(base.t_s, EventKind.SOLVER_RESET, f"{first}; the restart failed too{lost}")
            self._reset_state()

    def _flush_reset(self) -> None:
        op = self._open
        assert op is not None
        self._open = None
        self._commit(self._solver.solve(op, self._imu.seen, whole_window=True))
