"""One EKF step at a time: the predict and the per-measurement updates that the batch and
the streaming modes share, and the start-up from the first fixes.

One cohesive thing: the filter's state and the operations on it; its size is the unrolled
fast paths, which :mod:`agrinav_ekf.reference` holds to the readable paper form in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agrinav.config import VehicleConfig
from agrinav.frames import wrap_angle
from agrinav.trajectory import BackendEvent, EventKind
from agrinav_ekf.config import EkfConfig
from agrinav_ekf.integrity import Action, NisMonitor, Verdict, velocity_noise_q
from agrinav_ekf.kernels import predict_segment, rows_update, sandwich, speed_update
from agrinav_ekf.model import (
    NAV,
    PSI,
    SPEED_COLS,
    BiasIncrements,
    SegmentModel,
    StateLayout,
    antenna_offset,
    course_rows,
    forward_speed_rows,
    gps_position_template,
    gps_velocity_rows,
)
from agrinav_ekf.update import (
    chi2_gate,
    ensure_pd,
)

_C0 = SPEED_COLS.start
_ONE = np.ones((1, 1))
# d psi / d (v_E, v_N, v_U, psi): the heading rows of GPS course and magnetometer (eq. 15)
_HEADING_ROW = [0.0, 0.0, 0.0, 1.0]


@dataclass
class UpdateCounts:
    """Accepted and rejected (gated) updates per measurement type, skipped inputs, and
    notes (what the filter identified on the run, e.g. a fitted course delay)."""

    accepted: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def bump(self, table: str, kind: str, n: int = 1) -> None:
        d = getattr(self, table)
        d[kind] = d.get(kind, 0) + n

    def lines(self) -> list[str]:
        out = []
        for kind in sorted(set(self.accepted) | set(self.rejected)):
            out.append(f"{kind}: {self.accepted.get(kind, 0)} used, "
                       f"{self.rejected.get(kind, 0)} gated out")
        out.extend(f"{kind}: {n} skipped" for kind, n in sorted(self.skipped.items()))
        return out + self.notes


def stationary_covariance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Stationary covariance of ``d/dt delta = A delta + B w`` (unit white w)."""
    from scipy.linalg import solve_continuous_lyapunov

    p = solve_continuous_lyapunov(a, -np.outer(b, b))
    return 0.5 * (p + p.T)


@dataclass(frozen=True)
class InitialState:
    """The filter's first state: time (s since t0), mean (n,), covariance (n, n), and what
    fixed the heading (``course``, ``magnetometer``, ``displacement``, or ``unknown`` when a
    parked start timed out)."""

    t_s: float
    x: np.ndarray
    p: np.ndarray
    heading_source: str


class Startup:
    """Collects the first fixes and speeds until a heading is known, then gives the
    :class:`InitialState` (no hand-set heading: GPS course once moving, else the
    magnetometer, else the displacement between fixes)."""

    def __init__(self, config: EkfConfig, vehicle: VehicleConfig, layout: StateLayout) -> None:
        self.cfg = config
        self.lever = np.asarray(vehicle.gps_antenna_m, dtype=float)
        self.layout = layout
        self.first_fix: np.ndarray | None = None
        self.first_fix_s: float | None = None
        self.fix: tuple[float, np.ndarray, float, float] | None = None
        self.speed_mps: float | None = None
        self.gps_speed_mps: float | None = None
        self.roll_rad = 0.0
        self.pitch_rad = 0.0

    def attitude(self, roll_rad: float, pitch_rad: float) -> None:
        self.roll_rad, self.pitch_rad = roll_rad, pitch_rad

    def add_speed(self, speed_mps: float) -> None:
        """A wheel or radar forward speed, m/s (signed)."""
        self.speed_mps = speed_mps

    def add_fix(self, t_s: float, pos_enu_m: np.ndarray, hdop: float, vdop: float
                ) -> InitialState | None:
        self.fix = (t_s, np.asarray(pos_enu_m, dtype=float), hdop, vdop)
        if self.first_fix is None:
            self.first_fix = self.fix[1]
            self.first_fix_s = t_s
            return None
        d = self.fix[1][:2] - self.first_fix[:2]
        if math.hypot(d[0], d[1]) >= self.cfg.init_min_displacement_m:
            psi = math.atan2(d[1], d[0])
            if self.speed_mps is not None and self.speed_mps < 0:
                psi += math.pi  # reversing: the tractor points against its track
            return self._make(t_s, psi, self.cfg.init_heading_sigma_displacement_deg,
                              "displacement")
        return None

    def add_course(self, t_s: float, course_rad: float, speed_mps: float,
                   turned_since_rad: float) -> InitialState | None:
        """GPS course (ENU, rad) describing ``t - delay``; ``turned_since_rad`` is the yaw
        turned since then (IMU)."""
        self.gps_speed_mps = speed_mps
        if (self.fix is None or not self.cfg.use_gps_course
                or speed_mps < self.cfg.min_course_speed_mps):
            return None
        psi = course_rad + turned_since_rad
        if self.speed_mps is not None and self.speed_mps < 0:
            psi += math.pi
        return self._make(t_s, psi, self.cfg.init_heading_sigma_course_deg, "course")

    def add_heading(self, t_s: float, heading_rad: float) -> InitialState | None:
        if self.fix is None or not self.cfg.use_magnetometer:
            return None
        return self._make(t_s, heading_rad, self.cfg.init_heading_sigma_mag_deg,
                          "magnetometer")

    def parked_timeout(self, t_s: float) -> InitialState | None:
        """Start with an unknown heading (sigma 180 deg) when the tractor has stood still
        for ``init_max_wait_s`` since the first fix with no heading source: the position
        is still worth estimating, and the first GPS course or magnetometer reading once
        it moves fixes the heading."""
        if self.first_fix_s is None or t_s - self.first_fix_s < self.cfg.init_max_wait_s:
            return None
        speeds = [abs(v) for v in (self.speed_mps, self.gps_speed_mps) if v is not None]
        if speeds and max(speeds) >= self.cfg.init_parked_speed_mps:
            return None
        return self._make(t_s, 0.0, 180.0, "unknown")

    def _make(self, t_s: float, psi: float, sigma_psi_deg: float, source: str) -> InitialState:
        t_fix, pos, hdop, vdop = self.fix  # type: ignore[misc]
        speed = self.speed_mps
        if speed is None:
            speed = self.gps_speed_mps or 0.0
        return initial_state(self.cfg, self.layout, self.lever, t_s, t_fix, pos, hdop, vdop,
                             psi, sigma_psi_deg, speed, self.roll_rad, self.pitch_rad, source)


def initial_state(cfg: EkfConfig, lay: StateLayout, lever_m: np.ndarray, t_s: float,
                  t_fix_s: float, pos_enu_m: np.ndarray, hdop: float, vdop: float,
                  psi_rad: float, sigma_psi_deg: float, speed_mps: float, roll_rad: float,
                  pitch_rad: float, source: str) -> InitialState:
    """The filter's state at ``t_s`` (s) from one antenna fix (3,) m taken at ``t_fix_s``
    (s) with its DOPs, a heading (rad) and its sigma (deg), a forward speed (m/s) and the
    attitude (rad): the start-up's and a reset's state. The colored states start at their
    stationary covariance, correlated with the position they are part of."""
    hdop = hdop if np.isfinite(hdop) else cfg.default_hdop
    vdop = vdop if np.isfinite(vdop) else cfg.default_vdop
    psi = float(wrap_angle(psi_rad))
    x = np.zeros(lay.n)
    c, s = math.cos(psi), math.sin(psi)
    x[3], x[4] = speed_mps * c, speed_mps * s
    x[PSI] = psi
    r = np.array(antenna_offset(psi, roll_rad, pitch_rad,
                                np.asarray(lever_m, dtype=float).tolist())[0])
    dt = t_s - t_fix_s
    x[0:3] = np.asarray(pos_enu_m, dtype=float) - r + x[3:6] * dt
    p = np.zeros((lay.n, lay.n))
    sig_h = hdop * cfg.r_pos_per_hdop_m
    lever_h = math.hypot(r[0], r[1]) * math.radians(sigma_psi_deg)
    p[0, 0] = p[1, 1] = sig_h**2 + lever_h**2 + (cfg.init_vel_sigma_mps * dt)**2
    p[2, 2] = (vdop * cfg.r_alt_per_vdop_m) ** 2
    p[3, 3] = p[4, 4] = cfg.init_vel_sigma_mps**2
    p[5, 5] = 0.1**2
    p[PSI, PSI] = math.radians(sigma_psi_deg) ** 2
    if lay.ba is not None:
        p[lay.ba, lay.ba] = np.eye(2) * cfg.init_accel_bias_sigma_mps2**2
        p[lay.bg, lay.bg] = cfg.init_gyro_bias_sigma_radps**2
        p[lay.my, lay.my] = math.radians(cfg.init_mount_yaw_sigma_deg) ** 2
    if lay.colored is not None:
        # p is taken from a fix holding the colored error C delta: e_p = C delta + w and
        # e_delta = -delta are correlated (delta at its stationary covariance)
        m = lay.colored
        for axis, sl, a, b, cc in ((0, lay.dx, m.a_x, m.b_x, m.c_x),
                                   (1, lay.dy, m.a_y, m.b_y, m.c_y)):
            pst = stationary_covariance(a, b)
            p[sl, sl] = pst
            p[axis, axis] += float(cc @ pst @ cc)
            p[axis, sl] = p[sl, axis] = -(cc @ pst)
    return InitialState(t_s, x, p, source)


class EkfCore:
    """The filter's state and its steps. ``x`` (n,), ``p`` (n, n); ``t_s`` the time of the
    state, s since t0. Each update method counts what it used or gated out."""

    def __init__(self, config: EkfConfig, layout: StateLayout, vehicle: VehicleConfig,
                 init: InitialState) -> None:
        self.cfg = config
        self.layout = layout
        self.lever = np.asarray(vehicle.gps_antenna_m, dtype=float)
        self._lever_l = self.lever.tolist()
        self._h_pos = gps_position_template(layout)
        self.x = init.x.copy()
        self.p = init.p.copy()
        self.t_s = init.t_s
        self.last_gps_s = init.t_s
        self.gps_rejects = 0
        self.heading_rejects: dict[str, int] = {}
        self.counts = UpdateCounts()
        self.events: list[BackendEvent] = []
        self.last_nis = math.nan  # NIS of the last gated update
        # integrity (agrinav_ekf.integrity): what it did since the batch last looked
        self.was_reset = False
        # covariance the integrity added since the batch last looked (n, n), and the
        # after-outage one as a velocity noise (start of the outage s, intensity m^2/s^3):
        # the RTS pass takes both into its priors (agrinav_ekf.smoother)
        self.prior_q: np.ndarray | None = None
        self.outage_q: tuple[float, float] | None = None
        self._course_heading: tuple[float, float, float] | None = None  # t, psi, speed
        self.q_pos = np.square(np.asarray(config.q_pos_m, dtype=float))
        self.q_vel = np.square(np.asarray(config.q_vel_mps, dtype=float))
        self.q_psi = config.q_heading_rad**2
        self.q_pos_speed = config.q_pos_per_speed**2
        self.q_psi_extra = 0.0  # rad^2/s on top of q_psi, set by the filter (gyro bias)
        self.q_scale = 1.0  # process noise factor of (p, v, psi) set by the integrity checks
        self.segments = SegmentModel(layout, self.q_pos, self.q_vel, self.q_psi,
                                     config.colored_exact_phi,
                                     (config.q_accel_bias_mps2**2,
                                      config.q_gyro_bias_radps**2))
        c = config
        self.r_vel = np.eye(2) * c.r_gps_vel_mps**2
        self._r_vel_diag = [c.r_gps_vel_mps**2] * 2
        self.rate_factor = 1.0  # set_rate_factor
        self.course_sigma_rad = 0.0  # set_course_sigma (gps_velocity_course_noise)
        self._per_hdop_m = c.r_pos_per_hdop_m
        self.var_wheel, self.var_radar = c.r_wheel_mps**2, c.r_radar_mps**2
        # wheel slip: running radar/wheel ratio (None until a pair has been seen)
        self.wheel_scale: float | None = None
        self._slip_t_s = -math.inf
        self._slip_dt, self._slip_a = math.nan, 1.0  # last interval and its smoothing weight
        self._last_wheel_mps: float | None = None
        # radar/wheel scale learned from the GPS speed over ground
        self.speed_scale = 1.0
        self._scale_t_s: float | None = None
        self.gate_pos = chi2_gate(c.gate_gps_position, 3)
        self.gate_vel = chi2_gate(c.gate_gps_velocity, 2)
        self.gate_speed = chi2_gate(c.gate_speed, 3)
        self.gate_nhc = chi2_gate(c.gate_speed, 2)
        self.gate_nhc1 = chi2_gate(c.gate_speed, 1)
        self._nhc_max_psi_var = math.radians(c.nhc_max_heading_sigma_deg) ** 2
        self.gate_zaru = chi2_gate(c.gate_speed, 1)
        self._h_zupt = np.eye(3)
        self._n_updates = 0
        self.monitor_pos = self.monitor_vel = None
        if c.integrity:
            self.monitor_pos = NisMonitor("GPS fix", 3, c.nis_windows,
                                          c.nis_window_probability, c.inflate_after_rejects,
                                          c.reset_after_rejects, self.gate_pos,
                                          c.max_inflation, "GPS fixes")
            self.monitor_vel = NisMonitor("GPS velocity", 2, c.nis_windows,
                                          c.nis_window_probability, c.inflate_after_rejects,
                                          None, self.gate_vel, c.max_inflation,
                                          "GPS velocities")

    def set_rate_factor(self, factor: float, white_per_hdop_m: float = 0.0) -> None:
        """The receiver's rate factor (``agrinav.preprocess.gps.rate_sigma_factor``: 1 at
        1 Hz; 10 Hz fixes within one decorrelation time carry about one fix's information,
        so each counts with 3.2x its white sigma) on the receiver model's white sigma per
        unit HDOP (m). The GPS position sigma is the larger of Table II's ``HDOP * 1 m``
        and that inflated white sigma: Table II's is a total (three times a consumer
        receiver's white part) and stays the floor."""
        self.rate_factor = float(factor) if factor == factor and factor >= 1.0 else 1.0
        w = float(white_per_hdop_m) if white_per_hdop_m == white_per_hdop_m else 0.0
        self._per_hdop_m = max(self.cfg.r_pos_per_hdop_m, self.rate_factor * max(w, 0.0))

    def set_course_sigma(self, course_sigma_deg: float) -> None:
        """The receiver's course sigma at speed (deg): with ``gps_velocity_course_noise``
        it widens the GPS velocity's cross-track sigma by speed times it."""
        c = float(course_sigma_deg)
        self.course_sigma_rad = math.radians(c) if c == c and c > 0 else 0.0

    # ---------------------------------------------------------------- predict
    def predict(self, t_s: float, dpsi_rad: float, dv_mps: np.ndarray, dp_m: np.ndarray,
                bias: BiasIncrements | None = None) -> None:
        """Propagate over a segment of ``t_s`` seconds with the given input increments
        (:class:`~agrinav_ekf.model.Increments` of one segment; ``bias`` its
        :class:`~agrinav_ekf.model.BiasIncrements` when the layout has bias states)."""
        t_s = float(t_s)  # Python floats: numpy scalars make the scalar math below slower
        x0 = self.x
        k = self.q_scale
        # the start half of the heading noise (and any extra, all at the start)
        psi_add = (0.5 * k * self.q_psi + self.q_psi_extra) * t_s
        if self.layout.bias:
            x, f, q0 = self.segments.step_bias(x0, t_s, float(dpsi_rad), dv_mps, dp_m, bias,
                                               True)
            p = self.p.copy()
            p[PSI, PSI] += psi_add
            p = sandwich(f, p, q0)  # F P F^T + Q0, compiled (agrinav_ekf.kernels)
        else:  # mean and covariance in one compiled call (agrinav_ekf.kernels)
            f0, q0, _ = self.segments.templates(t_s)
            dv0, dv1, dv2 = dv_mps
            dp0, dp1, dp2 = dp_m
            x, p = predict_segment(x0, self.p, f0, q0, t_s, float(dpsi_rad), dv0, dv1, dv2,
                                   dp0, dp1, dp2, psi_add)
        self.x = x
        # symmetric up to rounding; symmetrized with the periodic PD check in _apply
        if k != 1.0:  # integrity: the (p, v, psi) noise scaled
            p[:NAV, :NAV] += (k - 1.0) * q0[:NAV, :NAV]
        if self.q_pos_speed:  # EkfConfig.q_pos_per_speed: horizontal noise grows with v
            v_e, v_n = x0.item(3), x0.item(4)
            dq = self.q_pos_speed * (v_e * v_e + v_n * v_n) * t_s
            p[0, 0] += dq
            p[1, 1] += dq
        self.p = p
        self.t_s += t_s

    def segment_model(self, x: np.ndarray, t_s: float, dv_mps: np.ndarray, dp_m: np.ndarray,
                      k: float = 1.0, bias: BiasIncrements | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Transition and process noise of one segment linearized at ``x`` (for RTS), the
        (p, v, psi) noise scaled by ``k`` (the integrity's ``q_scale`` then); F is the
        segment model's cached array (:meth:`SegmentModel.step`): use it at once."""
        t_s = float(t_s)
        if self.layout.bias:
            _, f, q0 = self.segments.step_bias(x, t_s, 0.0, dv_mps, dp_m, bias)
        else:
            _, f, q0 = self.segments.step(x, t_s, 0.0, dv_mps, dp_m)
        # process_noise(f, ...) is Q0 plus the start half of the heading noise carried by F;
        # any extra heading noise (gyro bias, the value now: RTS runs after the forward
        # pass) enters at the start as in predict
        g = f[:, PSI]
        q = q0 + ((0.5 * k * self.q_psi + self.q_psi_extra) * t_s) * np.outer(g, g)
        if k != 1.0:
            q[:NAV, :NAV] += (k - 1.0) * q0[:NAV, :NAV]
        if self.q_pos_speed:  # as in predict
            v_e, v_n = x.item(3), x.item(4)
            dq = self.q_pos_speed * (v_e * v_e + v_n * v_n) * t_s
            q[0, 0] += dq
            q[1, 1] += dq
        return f, q

    def segment_models(self, x: np.ndarray, t_s: np.ndarray, dv_mps: np.ndarray,
                       dp_m: np.ndarray, k: np.ndarray | None = None,
                       bias: BiasIncrements | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`segment_model` for K segments at once: start states ``x`` (K, n), lengths
        ``t_s`` (K,) s, increments ``dv_mps``, ``dp_m`` (K, 3); returns F and Q (K, n, n),
        the same numbers (the same cached templates, the same heading terms); ``k`` (K,)
        the process-noise scales of :meth:`segment_model`."""
        t_s = np.asarray(t_s, dtype=float)
        if self.layout.bias:  # a tuning's layout: segment by segment
            kk = np.ones(t_s.shape[0]) if k is None else np.asarray(k, dtype=float)
            out = [self.segment_model(x[i], float(t_s[i]), dv_mps[i], dp_m[i], float(kk[i]),
                                      None if bias is None else
                                      BiasIncrements(bias.mv[i], bias.mp[i]))
                   for i in range(t_s.shape[0])]
            return (np.stack([f.copy() for f, _ in out]), np.stack([q for _, q in out]))
        keys = np.floor(t_s * 1e7 + 0.5).astype(np.int64)  # SegmentModel's length buckets
        _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        tmpl = [self.segments.templates(float(t_s[i])) for i in first]
        f = np.stack([tp[0] for tp in tmpl])[inv]  # a fresh (K, n, n) copy
        q = np.stack([tp[1] for tp in tmpl])[inv]
        psi = x[:, PSI]
        c, s = np.cos(psi), np.sin(psi)
        dp0, dp1, dv0, dv1 = dp_m[:, 0], dp_m[:, 1], dv_mps[:, 0], dv_mps[:, 1]
        f[:, 0, PSI], f[:, 1, PSI] = -s * dp0 - c * dp1, c * dp0 - s * dp1
        f[:, 3, PSI], f[:, 4, PSI] = -s * dv0 - c * dv1, c * dv0 - s * dv1
        g = f[:, :, PSI]
        kk = np.ones(t_s.shape[0]) if k is None else np.asarray(k, dtype=float)
        if k is not None and np.any(kk != 1.0):
            q[:, :NAV, :NAV] *= kk[:, None, None]
        q += ((0.5 * kk * self.q_psi + self.q_psi_extra) * t_s)[:, None, None] * (
            g[:, :, None] * g[:, None, :])
        if self.q_pos_speed:  # as in predict
            dq = self.q_pos_speed * (x[:, 3] ** 2 + x[:, 4] ** 2) * t_s
            q[:, 0, 0] += dq
            q[:, 1, 1] += dq
        return f, q

    # ---------------------------------------------------------------- updates
    def _apply(self, kind: str, resid: list[float], h: np.ndarray, r_diag: list[float],
               gate: float, c0: int = 0) -> bool:
        """Gate and update (:func:`joseph_update_rows`, compiled: kernels.rows_update);
        ``resid`` m floats, ``h`` (m, w) the Jacobian's columns ``c0 : c0 + w`` (zero
        elsewhere), ``r_diag`` the m noise variances (diagonal R)."""
        x, p, self.last_nis, ok = rows_update(self.x, self.p, np.array(resid),
                                              np.asarray(h, dtype=float), c0,
                                              np.array(r_diag, dtype=float), gate)
        t = self.counts.accepted if ok else self.counts.rejected
        t[kind] = t.get(kind, 0) + 1
        if not ok:
            return False
        self.x, self.p = x, p
        self._after_update()
        return True

    def _after_update(self) -> None:
        # symmetrize and check every 64 updates (and at once if P[0, 0] is lost)
        self._n_updates += 1
        if self._n_updates % 64 == 0 or not self.p.item(0) > 0:
            self.p = ensure_pd(self.p)

    # ------------------------------------------------ measurement models (eq. 15)
    # The fast forms; agrinav_ekf.reference.ReferenceCore gives the same from the readable
    # h_* functions of agrinav_ekf.model, and the tests hold the two to each other.
    def _gps_position_model(self, roll_rad: float, pitch_rad: float
                            ) -> tuple[list[float], np.ndarray]:
        """Predicted antenna position (3 floats, m) and its Jacobian (3, n):
        :func:`~agrinav_ekf.model.h_gps_position` with H's constant part built once."""
        x = self.x
        off, dpsi = antenna_offset(x.item(PSI), roll_rad, pitch_rad, self._lever_l)
        h = self._h_pos.copy()
        z0, z1, z2 = h.dot(x).tolist()
        h[0, PSI], h[1, PSI] = dpsi
        return [z0 + off[0], z1 + off[1], z2 + off[2]], h

    def _gps_velocity_model(self, ddv_x_mps: float, ddv_y_mps: float
                            ) -> tuple[list[float], np.ndarray]:
        """Predicted GPS velocity (2 floats, m/s) and its Jacobian's :data:`SPEED_COLS`
        columns (2, 4): :func:`~agrinav_ekf.model.h_gps_velocity`."""
        _, _, _, v0, v1, _, psi = self.x[:NAV].tolist()
        zp, rows = gps_velocity_rows(v0, v1, psi, ddv_x_mps, ddv_y_mps)
        return zp, np.array(rows)

    def _course_model(self, ddv_x_mps: float, ddv_y_mps: float) -> tuple[float, list[float]]:
        """Eq. (15)'s atan2 row (rad) and its :data:`SPEED_COLS` columns (4 floats):
        :func:`~agrinav_ekf.model.h_course_from_velocity`."""
        _, _, _, v0, v1, _, psi = self.x[:NAV].tolist()
        return course_rows(v0, v1, psi, ddv_x_mps, ddv_y_mps)

    def gps_position(self, pos_enu_m: np.ndarray, hdop: float, vdop: float, age_s: float,
                     roll_rad: float, pitch_rad: float) -> bool:
        """Antenna fix (3,), m; DOPs; age of the fix, s; tractor roll/pitch, rad."""
        cfg = self.cfg
        hdop = hdop if hdop == hdop else cfg.default_hdop  # NaN check, scalar and fast
        vdop = vdop if vdop == vdop else cfg.default_vdop
        grow = 1.0 + cfg.stale_sigma_growth_per_s * max(age_s, 0.0) if age_s == age_s else 1.0
        sh = hdop * self._per_hdop_m * grow
        sv = vdop * cfg.r_alt_per_vdop_m * grow
        r_diag = [sh * sh, sh * sh, sv * sv]
        p0, p1, p2 = np.asarray(pos_enu_m, dtype=float).tolist()
        mon = self.monitor_pos
        gate = self.gate_pos
        if mon is None and self.gps_rejects >= cfg.gps_max_consecutive_rejects:
            gate = float("inf")  # many in a row: the filter drifted, not the receiver
        after_outage = self.dead_reckoning()
        (z0, z1, z2), h = self._gps_position_model(roll_rad, pitch_rad)
        ok = self._apply("gps_position", [p0 - z0, p1 - z1, p2 - z2], h, r_diag, gate)
        if mon is not None:
            v = mon.add(self.last_nis, ok, after_outage)
            if v.action in (Action.INFLATE, Action.ADAPT):
                if after_outage and v.action is Action.INFLATE and mon.rejects == 1:
                    self._inflate_outage(v, [p0 - z0, p1 - z1], h, r_diag)
                else:
                    self._inflate(v)
                if not ok:  # the same fix against the inflated covariance
                    self.counts.bump("rejected", "gps_position", -1)
                    (z0, z1, z2), h = self._gps_position_model(roll_rad, pitch_rad)
                    ok = self._apply("gps_position", [p0 - z0, p1 - z1, p2 - z2], h,
                                     r_diag, gate)
                    if ok:
                        mon.used()
            elif v.action is Action.RELAX and not cfg.use_gps_velocity:
                self.q_scale = max(1.0, self.q_scale * v.factor)
            elif v.action is Action.RESET:
                self._reset_from_fix(pos_enu_m, hdop, vdop, roll_rad, pitch_rad, v)
                self.counts.bump("rejected", "gps_position", -1)
                self.counts.bump("accepted", "gps_position")
                ok = True
        if ok:
            self.last_gps_s = self.t_s
            self.gps_rejects = 0
        else:
            self.gps_rejects += 1
        return ok

    # ---------------------------------------------------------------- integrity
    def _inflate(self, v: Verdict) -> None:
        """Scale the (p, v, psi) block of P by ``v.factor`` and its cross terms by the
        square root (P stays positive definite)."""
        k = v.factor
        new = self.p.copy()
        r = math.sqrt(k)
        new[:NAV, :] *= r
        new[:, :NAV] *= r
        self._add_prior_q(new - self.p)
        self.p = new
        detail = v.detail
        if v.action is Action.ADAPT:
            # the squared ratio: the scale needed is found in a few windows, not a dozen
            # (a window's NIS ratio understates how much noise was missing); each window
            # well inside its expectation halves it back at most
            self.q_scale = min(self.q_scale * k * k, self.cfg.max_inflation)
            detail += f": covariance x{k:.3g}, process noise x{self.q_scale:.3g} of Table I"
        self.events.append(BackendEvent(self.t_s, EventKind.INFLATION, detail))

    def _add_prior_q(self, dq: np.ndarray) -> None:
        self.prior_q = dq if self.prior_q is None else self.prior_q + dq

    def _inflate_outage(self, v: Verdict, resid_en_m: list[float], h: np.ndarray,
                        r_diag: list[float]) -> None:
        """The first fix after dead reckoning is outside the gate: the dead reckoning
        drifted faster than Table I's noise admits (an IMU's level-acceleration error
        grows the position error with t^2). The drift is taken as a white velocity noise
        of intensity ``q`` (m^2/s^3, East and North) over the ``T`` s since the last fix
        used, so P grows by ``q [[T^3/3, T^2/2], [T^2/2, T]]`` per axis, with ``q`` such
        that the predicted horizontal spread covers the fix's innovation (at most
        ``max_inflation`` times Table I's velocity noise): the fix then
        corrects the velocity as well as the position, and the RTS pass spreads the
        correction over the outage (the shape of a drift), not back before it."""
        t = max(self.t_s - self.last_gps_s, 1e-3)
        hph = h[:2].dot(self.p).dot(h[:2].T)
        s_h = 0.5 * (hph[0, 0] + hph[1, 1] + r_diag[0] + r_diag[1])  # per axis, m^2
        need = 0.5 * (resid_en_m[0] ** 2 + resid_en_m[1] ** 2)
        q_table = float(self.q_vel[:2].mean())  # Table I's, m^2/s^3
        q = min(3.0 * max(need - s_h, 0.0) / t**3, self.cfg.max_inflation * q_table)
        self.p = self.p + velocity_noise_q(self.layout.n, q, t)
        self.outage_q = (self.last_gps_s, q)
        self.events.append(BackendEvent(
            self.t_s, EventKind.INFLATION,
            f"{v.detail.split(': covariance')[0]}: {t:.0f} s of dead reckoning drifted "
            f"{math.sqrt(2.0 * need):.0f} m, covariance grown as a velocity noise of "
            f"{math.sqrt(q):.2g} m/s per sqrt(s) over it"))

    def _reset_from_fix(self, pos_enu_m: np.ndarray, hdop: float, vdop: float,
                        roll_rad: float, pitch_rad: float, v: Verdict) -> None:
        """Re-initialise position, velocity and heading from the receiver: the fix, the
        last GPS course and speed when they are recent (else the filter's own heading
        and speed, with the start-up's sigmas); the other states keep their values."""
        cfg = self.cfg
        x = self.x
        psi, sig = x.item(PSI), max(math.degrees(math.sqrt(self.p[PSI, PSI])),
                                    cfg.init_heading_sigma_displacement_deg)
        speed = math.cos(psi) * x.item(3) + math.sin(psi) * x.item(4)
        ch = self._course_heading
        if ch is not None and self.t_s - ch[0] <= cfg.dead_reckoning_after_s:
            psi, sig, speed = ch[1], cfg.init_heading_sigma_course_deg, ch[2]
        off = math.hypot(*(np.asarray(pos_enu_m[:2], dtype=float)
                           - self._gps_position_model(roll_rad, pitch_rad)[0][:2]))
        init = initial_state(cfg, self.layout, self.lever, self.t_s, self.t_s, pos_enu_m,
                             hdop, vdop, psi, sig, speed, roll_rad, pitch_rad, "reset")
        n = self.layout.n_paper  # the paper's states; a tuning's biases are the sensor's
        self.x = self.x.copy()
        self.x[:n] = init.x[:n]
        p = self.p.copy()
        p[:n, :] = 0.0
        p[:, :n] = 0.0
        p[:n, :n] = init.p[:n, :n]
        self.p = p
        self.was_reset = True
        self.events.append(BackendEvent(
            self.t_s, EventKind.RESET,
            f"{v.detail}: re-initialised from the receiver ({off:.0f} m from the estimate)"))

    def gps_velocity(self, vel_en_mps: np.ndarray, speed_mps: float, course_rad: float,
                     delay_dv_mps: np.ndarray, delay_dpsi_rad: float) -> None:
        """GPS velocity (2,) m/s, speed m/s and course rad (ENU), describing ``t - delay``;
        ``delay_dv_mps`` (2,) and ``delay_dpsi_rad``: the IMU's velocity change (current
        heading frame) and yaw over the delay."""
        cfg = self.cfg
        ddx, ddy = float(delay_dv_mps[0]), float(delay_dv_mps[1])
        if cfg.use_gps_velocity:
            zp, rows = self._gps_velocity_model(ddx, ddy)
            self._learn_speed_scale(speed_mps, math.hypot(zp[0], zp[1]))
            ve, vn = np.asarray(vel_en_mps, dtype=float).tolist()
            r_diag, turn = self._gps_velocity_noise(speed_mps, ve, vn)
            if turn is not None:
                rows = turn.dot(rows)
                ve, vn = turn.dot([ve, vn]).tolist()
                zp = turn.dot(zp).tolist()
            ok = self._apply("gps_velocity", [ve - zp[0], vn - zp[1]], rows,
                             r_diag, self.gate_vel, _C0)
            mon = self.monitor_vel
            if mon is not None:
                v = mon.add(self.last_nis, ok, self.dead_reckoning())
                if v.action is Action.RELAX:
                    self.q_scale = max(1.0, self.q_scale * v.factor)
                elif v.action in (Action.INFLATE, Action.ADAPT):
                    self._inflate(v)
                    if not ok:  # the same velocity against the inflated covariance
                        self.counts.bump("rejected", "gps_velocity", -1)
                        zp, rows = self._gps_velocity_model(ddx, ddy)
                        if turn is not None:
                            rows = turn.dot(rows)
                            zp = turn.dot(zp).tolist()
                        ok = self._apply("gps_velocity", [ve - zp[0], vn - zp[1]], rows,
                                         r_diag, self.gate_vel, _C0)
                        if ok:
                            mon.used()
        if not cfg.use_gps_course or not speed_mps >= cfg.min_course_speed_mps:
            return
        _, _, _, v0, v1, _, psi = self.x[:NAV].tolist()
        sig = math.radians(cfg.r_gps_course_deg)
        var = sig * sig + (cfg.course_speed_sigma_mps / speed_mps) ** 2
        fwd = math.cos(psi) * v0 + math.sin(psi) * v1
        offset = -delay_dpsi_rad + (math.pi if fwd < 0 else 0.0)
        # the heading the course gives now (a reset starts from it)
        self._course_heading = (self.t_s, course_rad - offset, speed_mps if fwd >= 0
                                else -speed_mps)
        my = self.layout.my  # the course is the vehicle's heading, not the IMU's
        zs, rows = [psi + offset + (self.x.item(my) if my is not None else 0.0)], [_HEADING_ROW]
        if cfg.course_velocity_rows and math.hypot(v0, v1) >= cfg.min_course_speed_mps:
            z2, row2 = self._course_model(ddx, ddy)
            zs.append(z2)
            rows.append(row2)
        self._heading_update("gps_course", course_rad, zs, rows, var,
                             (1.0,) if my is not None else ())

    def _gps_velocity_noise(self, speed_mps: float, ve_mps: float, vn_mps: float
                            ) -> tuple[list[float], np.ndarray | None]:
        """The GPS velocity's noise variances (m^2/s^2) and the rotation (2, 2) from East,
        North to along, across its course that makes them diagonal (None: Table II's
        isotropic sigma, no rotation). The receiver's course noise moves the velocity
        across the track by speed times the course error (``gps_velocity_course_noise``)."""
        if not (self.cfg.gps_velocity_course_noise and self.course_sigma_rad > 0):
            return self._r_vel_diag, None
        spd = math.hypot(ve_mps, vn_mps)
        if not spd > 0:
            return self._r_vel_diag, None
        c, s = ve_mps / spd, vn_mps / spd
        r = self._r_vel_diag[0]
        across = abs(speed_mps) * self.course_sigma_rad
        return [r, r + across * across], np.array([[c, s], [-s, c]])

    def _heading_update(self, kind: str, z: float, zs: list[float], rows: list[list[float]],
                        var: float, mount_yaw: tuple[float, ...] = ()) -> None:
        """Heading ``z`` (rad) against the predictions ``zs`` (rad) with Jacobian rows over
        :data:`SPEED_COLS` and noise ``var`` (rad^2) each; residuals wrapped. ``mount_yaw``:
        the first rows' derivatives by the mounting-yaw state (a tuning's)."""
        m = len(zs)
        resid = [(z - zp + math.pi) % (2.0 * math.pi) - math.pi for zp in zs]
        gate = chi2_gate(self.cfg.gate_heading, m)
        n_rej = self.heading_rejects.get(kind, 0)
        if n_rej >= self.cfg.gps_max_consecutive_rejects:
            gate = float("inf")  # a run of rejections: the filter's heading is what is off
        if mount_yaw:
            h = np.zeros((m, self.layout.n))
            h[:, SPEED_COLS] = rows
            h[:len(mount_yaw), self.layout.my] = mount_yaw
            ok = self._apply(kind, resid, h, [var] * m, gate, 0)
        else:
            ok = self._apply(kind, resid, np.array(rows), [var] * m, gate, _C0)
        self.heading_rejects[kind] = 0 if ok else n_rej + 1

    def _learn_speed_scale(self, gps_speed_mps: float, predicted_speed_mps: float) -> None:
        """Nudge the radar/wheel scale towards GPS speed / predicted speed (both m/s, at
        ``t - delay``; the prediction rides on the scaled speeds, so this integrates the
        remaining ratio)."""
        cfg = self.cfg
        lo = cfg.speed_scale_min_speed_mps
        if cfg.speed_scale_tau_s <= 0 or not (gps_speed_mps > lo and predicted_speed_mps > lo):
            return
        step = cfg.speed_scale_max_step
        ratio = min(max(gps_speed_mps / predicted_speed_mps, 1.0 - step), 1.0 + step)
        if self._scale_t_s is not None:
            a = 1.0 - math.exp(-(self.t_s - self._scale_t_s) / cfg.speed_scale_tau_s)
            lo, hi = cfg.speed_scale_bounds
            self.speed_scale = min(max(self.speed_scale * (1.0 + a * (ratio - 1.0)), lo), hi)
        self._scale_t_s = self.t_s

    def _observe_slip(self, wheel_mps: float | None, radar_mps: float) -> None:
        """Update the running radar/wheel ratio with one radar reading and the latest wheel
        reading (both raw, m/s); only at speed and with the same sign."""
        cfg = self.cfg
        lo = cfg.wheel_slip_min_speed_mps
        if wheel_mps is None or not (abs(wheel_mps) > lo and abs(radar_mps) > lo
                                     and wheel_mps * radar_mps > 0):
            return
        lo, hi = cfg.wheel_scale_bounds
        ratio = min(max(radar_mps / wheel_mps, lo), hi)
        if self.wheel_scale is None:
            self.wheel_scale = ratio
        else:
            dt = self.t_s - self._slip_t_s
            if dt != self._slip_dt:  # the pairs come at a fixed rate: one exp per rate
                tau = cfg.wheel_slip_tau_s
                self._slip_dt = dt
                self._slip_a = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
            self.wheel_scale += self._slip_a * (ratio - self.wheel_scale)
        self._slip_t_s = self.t_s

    def _wheel_corrected(self, wheel_mps: float) -> tuple[float, float]:
        """(slip-corrected wheel speed m/s, its variance m^2/s^2): scaled by the radar ratio
        once known, else the raw reading with the slip term added to the variance."""
        self._last_wheel_mps = wheel_mps
        k = self.speed_scale
        if self.wheel_scale is not None:
            return wheel_mps * self.wheel_scale * k, self.var_wheel
        slip = self.cfg.wheel_slip_sigma * wheel_mps
        return wheel_mps * k, self.var_wheel + slip * slip

    def speed(self, speed_mps: float, radar: bool, roll_rad: float, pitch_rad: float) -> None:
        """Wheel or radar forward speed, m/s (signed), on its own (:meth:`speeds`)."""
        if radar:
            self.speeds(None, speed_mps, roll_rad, pitch_rad)
        else:
            self.speeds(speed_mps, None, roll_rad, pitch_rad)

    def speeds(self, wheel_mps: float | None, radar_mps: float | None, roll_rad: float,
               pitch_rad: float) -> None:
        """Wheel and radar speeds of the same instant, m/s (signed; either may be None);
        tractor roll and pitch, rad.

        Each is gated on its own; the two that pass are fused by inverse-variance weight
        into one 3-row update, which is exactly the joint update (same H, diagonal R) at a
        third of the cost. The wheel is slip-corrected (:meth:`_wheel_corrected`) with the
        ratio known before this pair (as the streaming path, which sees the wheel first);
        a radar reading that passes the gate then updates the ratio (gated spikes do not).
        """
        # the filter's hottest path (10 pairs per simulated second): the gates and the
        # Joseph update compiled (agrinav_ekf.kernels.speed_update), the policy here
        has_w, has_r = wheel_mps is not None, radar_mps is not None
        vw = 0.0
        if has_w:
            wheel_mps, vw = self._wheel_corrected(wheel_mps)
        x, p, ok_w, ok_r = speed_update(
            self.x, self.p, roll_rad, pitch_rad, wheel_mps if has_w else 0.0, vw, has_w,
            radar_mps * self.speed_scale if has_r else 0.0, self.var_radar, has_r,
            self.gate_speed)
        if ok_w or ok_r:
            self.x, self.p = x, p
            n = self._n_updates = self._n_updates + 1  # _after_update, inlined
            if n % 64 == 0 or not p.item(0) > 0:
                self.p = ensure_pd(p)
        counts = self.counts
        if wheel_mps is not None:
            t = counts.accepted if ok_w else counts.rejected
            t["wheel"] = t.get("wheel", 0) + 1
        if radar_mps is not None:
            t = counts.accepted if ok_r else counts.rejected
            t["radar"] = t.get("radar", 0) + 1
            if ok_r:
                self._observe_slip(self._last_wheel_mps, radar_mps)

    def nhc(self, yaw_rate_radps: float, roll_rad: float, pitch_rad: float) -> bool:
        """The non-holonomic constraint (a tuning's, not the paper's): lateral (and, with
        a vertical sigma, vertical) velocity of the vehicle origin in vehicle axes are zero,
        but for the lateral ``omega * nhc_axle_offset_m`` of an origin ahead of the rear
        axle; yaw rate rad/s, roll and pitch rad (the rows of eq. (6)-(7)'s ``R^T v`` the
        speed sensors do not measure)."""
        cfg = self.cfg
        if not self.p.item(PSI * (self.layout.n + 1)) < self._nhc_max_psi_var:
            if cfg.nhc_course_when_unknown:
                return self._nhc_course(yaw_rate_radps)
            self.counts.bump("skipped", "nhc while the heading is unknown")
            return False
        xl = self.x.tolist()
        lay = self.layout
        my = lay.my
        psi_v = xl[PSI] + (xl[my] if my is not None else 0.0)  # the vehicle's heading
        (_, z1, z2), rows = forward_speed_rows(xl[3], xl[4], xl[5], psi_v, roll_rad,
                                               pitch_rad)
        w = yaw_rate_radps
        var_l = cfg.nhc_lateral_sigma_mps**2 + (w * cfg.nhc_axle_sigma_m) ** 2
        sv = cfg.nhc_vertical_sigma_mps
        k = 2 if sv > 0 else 1
        h = np.zeros((k, lay.n))
        h[:, SPEED_COLS] = rows[1:1 + k]
        if my is not None:
            h[:, my] = h[:, PSI]
        resid = [w * cfg.nhc_axle_offset_m - z1, -z2][:k]
        r = [var_l, sv * sv][:k]
        return self._apply("nhc", resid, h, r, self.gate_nhc if k == 2 else self.gate_nhc1)

    def _nhc_course(self, yaw_rate_radps: float) -> bool:
        """The non-holonomic constraint while the heading is unknown: the vehicle's heading
        is the course of its velocity, ``wrap(atan2(v_N, v_E) - psi - mount_yaw) = 0`` (the
        lateral row's linearization would turn the velocity towards a heading tens of
        degrees off; the angle is wrapped, not linearized in it). Only without a recent
        GPS course (too slow for one, or a receiver without velocity: the velocity comes
        from the fixes alone, and then nothing else ever tells the heading) and while the
        velocity's direction is known: the speed above three of its sigmas. Sigma: the
        lateral sigma over the speed."""
        cfg = self.cfg
        ch = self._course_heading
        if ch is not None and self.t_s - ch[0] <= cfg.dead_reckoning_after_s:
            # the GPS course tells the heading (its rejection is the integrity's matter)
            self.counts.bump("skipped", "nhc while the heading is unknown")
            return False
        v0, v1 = self.x.item(3), self.x.item(4)
        sp2 = v0 * v0 + v1 * v1
        p = self.p
        var_v = 0.5 * (p.item(3 * (self.layout.n + 1)) + p.item(4 * (self.layout.n + 1)))
        if not sp2 > 9.0 * var_v or not sp2 > 0.0:
            self.counts.bump("skipped", "nhc while the heading and the velocity are unknown")
            return False
        lay = self.layout
        my = lay.my
        psi_v = self.x.item(PSI) + (self.x.item(my) if my is not None else 0.0)
        resid = (math.atan2(v1, v0) - psi_v + math.pi) % (2.0 * math.pi) - math.pi
        h = np.zeros((1, lay.n))
        h[0, 3], h[0, 4], h[0, PSI] = -v1 / sp2, v0 / sp2, -1.0
        if my is not None:
            h[0, my] = -1.0
        w = yaw_rate_radps
        var = (cfg.nhc_lateral_sigma_mps**2 + (w * cfg.nhc_axle_sigma_m) ** 2) / sp2
        # the measurement is 0: its residual is minus the wrapped prediction
        return self._apply("nhc_course", [-resid], h, [var], math.inf)

    def zupt(self, yaw_rate_radps: float | None) -> None:
        """Standing still (a tuning's measurements): zero velocity and, with the bias
        states, the epoch's mean yaw rate (rad/s, None: unknown) as the yaw-rate bias."""
        cfg = self.cfg
        v0, v1, v2 = self.x[3:6].tolist()
        var = cfg.zupt_sigma_mps**2
        # ungated: standstill is already the verdict of the IMU and the speeds, and the
        # filter's velocity a few tenths off after a stop would gate every one out
        self._apply("zupt", [-v0, -v1, -v2], self._h_zupt, [var, var, var], math.inf, 3)
        bg = self.layout.bg
        if bg is not None and yaw_rate_radps is not None:
            self._apply("zaru", [yaw_rate_radps - self.x.item(bg)], _ONE,
                        [cfg.zaru_sigma_radps**2], self.gate_zaru, bg)

    def magnetometer(self, heading_rad: float) -> None:
        """Calibrated magnetometer heading, rad (ENU)."""
        cfg = self.cfg
        _, _, _, v0, v1, _, psi = self.x[:NAV].tolist()
        var = math.radians(cfg.r_mag_deg) ** 2
        zs, rows = [psi], [_HEADING_ROW]
        if cfg.course_velocity_rows and math.hypot(v0, v1) >= cfg.min_course_speed_mps:
            fwd = math.cos(psi) * v0 + math.sin(psi) * v1
            z2, row2 = self._course_model(0.0, 0.0)
            if fwd < 0:
                z2 = z2 - math.pi  # reversing: the velocity points behind the heading
            zs.append(z2)
            rows.append(row2)
        self._heading_update("magnetometer", heading_rad, zs, rows, var)

    # ---------------------------------------------------------------- output
    def sigma_en_m(self) -> np.ndarray:
        return np.sqrt(np.array([self.p[0, 0], self.p[1, 1]]))

    def dead_reckoning(self) -> bool:
        return self.t_s - self.last_gps_s > self.cfg.dead_reckoning_after_s
