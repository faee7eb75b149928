"""The paper's state-space model (Section V.E), as pure functions on numpy arrays.

State, eq. (11): ``x = [p_E, p_N, p_U, v_E, v_N, v_U, psi, delta_x(n_x), delta_y(n_y)]``
(13 states for the paper's third-order receiver; 7 without the colored-noise states).
Input, eq. (12): ``u = [Rz(psi) a_level, omega_z]``. Dynamics, eq. (14):
``p' = v, v' = Rz(psi) a_level, psi' = omega_z, delta' = A delta + B w``.

Measurement functions, eq. (15), each returning the predicted measurement and its Jacobian:

- GPS position: ``p + R(phi, theta, psi) r_GPS + [C_x delta_x, C_y delta_y, 0]``. The
  antenna lever arm of eq. (3) is part of h (not subtracted from z with a guessed heading),
  so the heading uncertainty enters the Jacobian.
- GPS velocity, eq. (4)-(5): the horizontal velocity ``delay_s`` ago (the receiver's delay),
  ``v_h - Rz(psi) D`` where ``D`` is the IMU's velocity increment over the delay in the
  current heading frame.
- Wheel and radar, eq. (6)-(7): the paper compares ``R [v_s, 0, 0]^T`` with ``v``; with its
  isotropic R that is the same information as comparing ``[v_s, 0, 0]`` with ``R^T v``,
  which is what is done here, so that the dependence on psi is linearized too.
- GPS course and magnetometer heading: ``psi`` (minus the yaw turned during the course
  delay; plus pi when reversing) and eq. (15)'s ``atan2(v_y, v_x)``.

One cohesive thing: the model of one paper section, state to measurement functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agrinav.config import ReceiverModel

P_SL = slice(0, 3)
V_SL = slice(3, 6)
PSI = 6
NAV = 7
# the columns (v_E, v_N, v_U, psi) outside which the speed, GPS velocity and heading
# Jacobians are zero
SPEED_COLS = slice(3, 7)
# "GEN" in the comments: [[0, -1, 0], [1, 0, 0], [0, 0, 0]], d Rz(psi) / d psi = Rz(psi) GEN


@dataclass(frozen=True)
class ColoredNoise:
    """The receiver's colored position error per horizontal axis (eq. 1-2).

    Attributes:
        a_x, b_x, c_x: East axis A (1/s), B (state units / sqrt(s)), C (m per state unit).
        a_y, b_y, c_y: North axis, the same.
    """

    a_x: np.ndarray
    b_x: np.ndarray
    c_x: np.ndarray
    a_y: np.ndarray
    b_y: np.ndarray
    c_y: np.ndarray

    @staticmethod
    def of(receiver: ReceiverModel) -> ColoredNoise:
        return ColoredNoise(receiver.x.A, receiver.x.B, receiver.x.C,
                            receiver.y.A, receiver.y.B, receiver.y.C)


@dataclass(frozen=True)
class StateLayout:
    """Where each part of the state sits; ``colored`` None means the white-noise filter;
    ``bias`` adds four states the paper does not have (a named tuning's, never ``ekf``'s):
    the level-frame acceleration bias (forward, left; m/s^2), the yaw-rate bias (rad/s)
    and the vehicle's heading minus the IMU's (rad: the mounting's yaw error; the vehicle
    moves along ``psi + mount_yaw``, the IMU's axes turn with ``psi``).

    Attributes (derived): ``n_dx``, ``n_dy`` the colored-noise orders, ``n`` the state
    size, ``dx``, ``dy`` their slices, ``n_paper`` the paper's states (7 + colored), and
    with ``bias`` the slice ``ba`` of the acceleration bias and the indices ``bg`` of the
    yaw-rate bias and ``my`` of the mounting yaw (``None`` without).
    """

    colored: ColoredNoise | None
    bias: bool = False
    n_dx: int = field(init=False)
    n_dy: int = field(init=False)
    n: int = field(init=False)
    n_paper: int = field(init=False)
    dx: slice = field(init=False)
    dy: slice = field(init=False)
    ba: slice | None = field(init=False)
    bg: int | None = field(init=False)
    my: int | None = field(init=False)

    def __post_init__(self) -> None:
        c = self.colored
        ndx = 0 if c is None else int(c.a_x.shape[0])
        ndy = 0 if c is None else int(c.a_y.shape[0])
        n0 = NAV + ndx + ndy
        object.__setattr__(self, "n_dx", ndx)
        object.__setattr__(self, "n_dy", ndy)
        object.__setattr__(self, "n_paper", n0)
        object.__setattr__(self, "n", n0 + (4 if self.bias else 0))
        object.__setattr__(self, "dx", slice(NAV, NAV + ndx))
        object.__setattr__(self, "dy", slice(NAV + ndx, NAV + ndx + ndy))
        object.__setattr__(self, "ba", slice(n0, n0 + 2) if self.bias else None)
        object.__setattr__(self, "bg", n0 + 2 if self.bias else None)
        object.__setattr__(self, "my", n0 + 3 if self.bias else None)


# ----------------------------------------------------------------------------- process


def cumulative_inputs(dt_s: np.ndarray, accel_level_mps2: np.ndarray,
                      yaw_rate_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Running integrals of the input over a time grid (eq. 16's Euler steps, vectorized).

    Step k lasts ``dt_s[k]`` with the input held (zero-order hold). With
    ``W_k = sum_{j<k} omega_j dt_j`` (heading turned since the grid start):

    - ``W`` (K+1,): heading integral, rad;
    - ``A`` (K+1, 3): ``sum_{j<k} Rz(W_j) a_j dt_j``, the velocity change in the frame of the
      start heading, m/s;
    - ``PA`` (K+1, 3): ``sum_{j<k} dt_j A_j``, its integral, m.

    Args:
        dt_s: (K,) step lengths, s.
        accel_level_mps2: (K, 3) level-frame acceleration held over each step, m/s^2.
        yaw_rate_radps: (K,) heading rate held over each step, rad/s.
    """
    k = dt_s.shape[0]
    w = np.zeros(k + 1)
    np.cumsum(yaw_rate_radps * dt_s, out=w[1:])
    c, s = np.cos(w[:-1]), np.sin(w[:-1])
    ax, ay = accel_level_mps2[:, 0], accel_level_mps2[:, 1]
    inc = np.empty((k, 3))
    inc[:, 0] = (c * ax - s * ay) * dt_s
    inc[:, 1] = (s * ax + c * ay) * dt_s
    inc[:, 2] = accel_level_mps2[:, 2] * dt_s
    a = np.zeros((k + 1, 3))
    np.cumsum(inc, axis=0, out=a[1:])
    pa = np.zeros((k + 1, 3))
    np.cumsum(a[:-1] * dt_s[:, None], axis=0, out=pa[1:])
    return w, a, pa


@dataclass(frozen=True)
class Increments:
    """What the IMU input does over predict segments (arrays over M segments, or scalars).

    Attributes:
        t_s: segment length T, s.
        dpsi_rad: heading turned, rad.
        dv_mps: (M, 3) velocity change in the frame of the segment's start heading, m/s.
        dp_m: (M, 3) position change from the input alone (beyond ``v T``), same frame, m.
    """

    t_s: np.ndarray
    dpsi_rad: np.ndarray
    dv_mps: np.ndarray
    dp_m: np.ndarray


@dataclass(frozen=True)
class BiasIncrements:
    """What a unit level-frame acceleration bias does over predict segments (M of them),
    in the frame of each segment's start heading: ``mv`` (M, 2) = the integral of
    ``(cos W, sin W)`` over the segment (s), ``mp`` (M, 2) its integral again (s^2), W the
    heading turned since the segment's start. A bias ``b`` (forward, left) changes the
    velocity by ``-[[mv0, -mv1], [mv1, mv0]] b`` and the position by the same with ``mp``
    (:func:`bias_increments`)."""

    mv: np.ndarray
    mp: np.ndarray


def bias_increments(w: np.ndarray, dt_s: np.ndarray, grid_s: np.ndarray, start: np.ndarray,
                    end: np.ndarray) -> BiasIncrements:
    """:class:`BiasIncrements` of the segments ``[start, end)`` of a grid: the heading
    integral ``w`` of :func:`cumulative_inputs`, the step lengths ``dt_s`` (s) and the grid
    times ``grid_s`` (s); a unit forward acceleration run through the same cumulative
    sums."""
    c, s = np.cos(w[:-1]), np.sin(w[:-1])
    k = dt_s.shape[0]
    a = np.zeros((k + 1, 2))
    np.cumsum(np.column_stack([c * dt_s, s * dt_s]), axis=0, out=a[1:])
    pa = np.zeros((k + 1, 2))
    np.cumsum(a[:-1] * dt_s[:, None], axis=0, out=pa[1:])
    ws = w[start]
    cs, ss = np.cos(ws), np.sin(ws)
    da = a[end] - a[start]
    tt = grid_s[end] - grid_s[start]
    dpa = pa[end] - pa[start] - a[start] * tt[:, None]
    mv = np.column_stack([cs * da[:, 0] + ss * da[:, 1], -ss * da[:, 0] + cs * da[:, 1]])
    mp = np.column_stack([cs * dpa[:, 0] + ss * dpa[:, 1], -ss * dpa[:, 0] + cs * dpa[:, 1]])
    return BiasIncrements(mv, mp)


def segment_increments(w: np.ndarray, a: np.ndarray, pa: np.ndarray, t_s: np.ndarray,
                       start: np.ndarray, end: np.ndarray) -> Increments:
    """Increments of the segments ``[start, end)`` of a grid (indices into ``w``, ``a``,
    ``pa`` from :func:`cumulative_inputs`; ``t_s`` the grid times, s)."""
    ws = w[start]
    c, s = np.cos(ws), np.sin(ws)
    da = a[end] - a[start]
    tt = t_s[end] - t_s[start]
    dpa = pa[end] - pa[start] - a[start] * tt[:, None]
    dv = np.empty_like(da)
    dp = np.empty_like(da)
    # rotate by -W_start into the segment's own heading frame
    dv[:, 0] = c * da[:, 0] + s * da[:, 1]
    dv[:, 1] = -s * da[:, 0] + c * da[:, 1]
    dv[:, 2] = da[:, 2]
    dp[:, 0] = c * dpa[:, 0] + s * dpa[:, 1]
    dp[:, 1] = -s * dpa[:, 0] + c * dpa[:, 1]
    dp[:, 2] = dpa[:, 2]
    return Increments(tt, w[end] - ws, dv, dp)


def _with_bias(x: np.ndarray, t_s: float, dv_mps: np.ndarray, dp_m: np.ndarray,
               bias: BiasIncrements | None, layout: StateLayout
               ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The increments with the bias states taken off: ``dv - Mv b``, ``dp - Mp b`` (m/s,
    m), and the headings (rad) that rotate them: ``psi - b_g T / 2`` for the velocity,
    ``psi - b_g T / 3`` for the position (the yaw-rate bias turns the heading linearly over
    the segment; these are its first-order weights, exact for a constant acceleration)."""
    psi = float(x[PSI])
    if layout.ba is None or bias is None:
        return np.asarray(dv_mps, float), np.asarray(dp_m, float), psi, psi
    bx, by = float(x[layout.ba][0]), float(x[layout.ba][1])
    (mv0, mv1), (mp0, mp1) = bias.mv, bias.mp
    dv = np.array([dv_mps[0] - (mv0 * bx - mv1 * by), dv_mps[1] - (mv1 * bx + mv0 * by),
                   dv_mps[2]])
    dp = np.array([dp_m[0] - (mp0 * bx - mp1 * by), dp_m[1] - (mp1 * bx + mp0 * by), dp_m[2]])
    bg = float(x[layout.bg])
    return dv, dp, psi - bg * t_s / 2.0, psi - bg * t_s / 3.0


def predict_mean(x: np.ndarray, t_s: float, dpsi_rad: float, dv_mps: np.ndarray,
                 dp_m: np.ndarray, phi_dx: np.ndarray | None, phi_dy: np.ndarray | None,
                 layout: StateLayout, bias: BiasIncrements | None = None) -> np.ndarray:
    """Propagate the state over one segment (eq. 16 summed over its IMU steps).

    ``psi_e = psi + dpsi``, ``v_e = v + Rz(psi) dv``, ``p_e = p + v T + Rz(psi) dp`` and the
    colored states by their transition ``phi_dx``, ``phi_dy``. With the bias states
    (``layout.bias``; ``bias`` the segment's :class:`BiasIncrements`) the increments lose
    the acceleration bias, and the heading the yaw-rate bias: ``psi_e = psi + dpsi - b_g T``
    (:func:`_with_bias`); the biases stay.
    """
    dv_mps, dp_m, psi_v, psi_p = _with_bias(x, t_s, dv_mps, dp_m, bias, layout)
    cv, sv = np.cos(psi_v), np.sin(psi_v)
    cp, sp = np.cos(psi_p), np.sin(psi_p)
    out = x.copy()
    out[0] += x[3] * t_s + cp * dp_m[0] - sp * dp_m[1]
    out[1] += x[4] * t_s + sp * dp_m[0] + cp * dp_m[1]
    out[2] += x[5] * t_s + dp_m[2]
    out[3] += cv * dv_mps[0] - sv * dv_mps[1]
    out[4] += sv * dv_mps[0] + cv * dv_mps[1]
    out[5] += dv_mps[2]
    out[PSI] += dpsi_rad
    if layout.colored is not None:
        out[layout.dx] = phi_dx @ x[layout.dx]
        out[layout.dy] = phi_dy @ x[layout.dy]
    if layout.bg is not None:
        out[PSI] -= x[layout.bg] * t_s
    return out


def transition(x: np.ndarray, t_s: float, dv_mps: np.ndarray, dp_m: np.ndarray,
               phi_dx: np.ndarray | None, phi_dy: np.ndarray | None,
               layout: StateLayout, bias: BiasIncrements | None = None) -> np.ndarray:
    """Jacobian of :func:`predict_mean` with respect to the start state (the product of
    eq. (16)'s per-step Jacobians ``I + dt df/dx``)."""
    n = layout.n
    f = np.eye(n)
    f[0, 3] = f[1, 4] = f[2, 5] = t_s
    dv_mps, dp_m, psi_v, psi_p = _with_bias(x, t_s, dv_mps, dp_m, bias, layout)
    cv, sv = np.cos(psi_v), np.sin(psi_v)
    cp, sp = np.cos(psi_p), np.sin(psi_p)
    # d/dpsi of Rz(psi) d = Rz(psi) @ GEN @ d = [-s dx - c dy, c dx - s dy]
    f[0, PSI] = -sp * dp_m[0] - cp * dp_m[1]
    f[1, PSI] = cp * dp_m[0] - sp * dp_m[1]
    f[3, PSI] = -sv * dv_mps[0] - cv * dv_mps[1]
    f[4, PSI] = cv * dv_mps[0] - sv * dv_mps[1]
    if layout.colored is not None:
        f[layout.dx, layout.dx] = phi_dx
        f[layout.dy, layout.dy] = phi_dy
    if layout.ba is not None:
        (mv0, mv1), (mp0, mp1) = ((0.0, 0.0), (0.0, 0.0)) if bias is None else (bias.mv,
                                                                                  bias.mp)
        ba, bg = layout.ba, layout.bg
        # d/db of Rz(psi) (d - M b) = -Rz(psi) M, M = [[m0, -m1], [m1, m0]]
        f[3:5, ba] = -np.array([[cv * mv0 - sv * mv1, -cv * mv1 - sv * mv0],
                                [sv * mv0 + cv * mv1, -sv * mv1 + cv * mv0]])
        f[0:2, ba] = -np.array([[cp * mp0 - sp * mp1, -cp * mp1 - sp * mp0],
                                [sp * mp0 + cp * mp1, -sp * mp1 + cp * mp0]])
        # d/db_g through the headings psi - b_g T/2, psi - b_g T/3 and psi_e
        f[3:5, bg] = -t_s / 2.0 * f[3:5, PSI]
        f[0:2, bg] = -t_s / 3.0 * f[0:2, PSI]
        f[PSI, bg] = -t_s
    return f


def process_noise(f: np.ndarray, t_s: float, q_pos: np.ndarray, q_vel: np.ndarray,
                  q_psi: float, qd_dx: np.ndarray | None, qd_dy: np.ndarray | None,
                  layout: StateLayout, q_bias: tuple[float, float] = (0.0, 0.0)
                  ) -> np.ndarray:
    """Process noise accumulated over one segment of length ``t_s`` (s).

    ``q_pos``, ``q_vel`` (3,) and ``q_psi`` are Table I's variances per second. White noise
    on p, v and psi enters at every IMU step and is carried to the segment's end by the
    remaining transition; integrated over the segment this gives ``q_p T + q_v T^3/3`` on p,
    ``q_v T^2/2`` between p and v, ``q_v T`` on v. Heading noise (``q_psi T``) is split by
    the trapezoidal rule between the segment's start (carried by F: ``g = F e_psi``, which
    couples it into v and p through the segment's ``dv/dpsi``, ``dp/dpsi``) and its end:
    ``q_psi T / 2 (g g^T + e_psi e_psi^T)``. The colored block's Qd comes from the receiver
    model. The bias states (``layout.bias``) are random walks: ``q_bias`` = (acceleration
    bias (m/s^2)^2/s, yaw-rate bias (rad/s)^2/s) times T.
    """
    q = np.zeros_like(f)
    t2 = t_s * t_s
    for i in range(3):  # three axes: small scalar work, cheaper than array building
        q[i, i] = q_pos[i] * t_s + q_vel[i] * t2 * t_s / 3.0
        q[i, 3 + i] = q[3 + i, i] = q_vel[i] * t2 / 2.0
        q[3 + i, 3 + i] = q_vel[i] * t_s
    half = 0.5 * q_psi * t_s
    g = f[:, PSI]
    q += half * np.outer(g, g)
    q[PSI, PSI] += half
    if layout.colored is not None:
        q[layout.dx, layout.dx] += qd_dx
        q[layout.dy, layout.dy] += qd_dy
    if layout.ba is not None:
        q[layout.ba, layout.ba] += np.eye(2) * (q_bias[0] * t_s)
        q[layout.bg, layout.bg] += q_bias[1] * t_s
    return q


class ColoredDiscretizer:
    """Transition and Qd of the colored-noise blocks over a segment length, cached (the
    segment lengths of a run take few distinct values).

    Euler (eq. 16): ``Phi = I + A T``, ``Qd = B B^T T``; exact: ``AxisNoiseModel.discretize``.
    """

    def __init__(self, colored: ColoredNoise | None, exact: bool) -> None:
        self.colored = colored
        self.exact = exact
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def __call__(self, t_s: float) -> tuple[np.ndarray | None, np.ndarray | None,
                                            np.ndarray | None, np.ndarray | None]:
        if self.colored is None:
            return None, None, None, None
        key = int(t_s * 1e7 + 0.5)  # 0.1 us buckets
        hit = self._cache.get(key)
        if hit is None:
            hit = self._compute(key * 1e-7)
            if len(self._cache) < 4096:
                self._cache[key] = hit
        return hit

    def _compute(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        from agrinav.config import AxisNoiseModel

        m = self.colored
        out = []
        for a, b in ((m.a_x, m.b_x), (m.a_y, m.b_y)):
            if self.exact:
                out.extend(AxisNoiseModel(a, b, np.zeros(a.shape[0])).discretize(t_s))
            else:
                out.extend((np.eye(a.shape[0]) + a * t_s, np.outer(b, b) * t_s))
        return out[0], out[2], out[1], out[3]


def _blocks3(phi_d: np.ndarray | None, layout: StateLayout
             ) -> tuple[tuple[float, ...], ...] | None:
    """The rows of a colored transition made of two 3x3 blocks (East, North; nothing
    across them) as 18 Python floats, row by row, each row the 3 entries within its
    block; None for any other layout."""
    if phi_d is None or layout.n_dx != 3 or layout.n_dy != 3 or layout.bias:
        return None
    if np.any(phi_d[:3, 3:]) or np.any(phi_d[3:, :3]):
        return None
    # flat (18 floats, row by row): one unpacking in the hot loop
    return tuple(np.vstack([phi_d[:3, :3], phi_d[3:, 3:]]).ravel().tolist())


class SegmentModel:
    """:func:`transition` and :func:`process_noise` for the filter's hot loop: everything
    that depends only on the segment length is built once per length and cached; per call
    only the heading-dependent entries are filled in (same numbers as the pure functions).
    """

    def __init__(self, layout: StateLayout, q_pos: np.ndarray, q_vel: np.ndarray,
                 q_psi: float, exact_colored: bool, q_bias: tuple[float, float] = (0.0, 0.0)
                 ) -> None:
        self.layout = layout
        self.q_pos, self.q_vel, self.q_psi = q_pos, q_vel, q_psi
        self.q_bias = q_bias
        self.disc = ColoredDiscretizer(layout.colored, exact_colored)
        self._cache: dict[int, tuple] = {}
        self._last_t_s, self._last = math.nan, ()  # the last length step() used

    def templates(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(F with zero heading column, Q without the heading terms, the colored block's
        joint transition or None) for a segment of ``t_s`` s."""
        return self._templates(t_s)[:3]

    def _templates(self, t_s: float) -> tuple:
        """:meth:`templates` and the colored transition's rows as Python floats
        (:func:`_blocks3`, or None)."""
        key = int(t_s * 1e7 + 0.5)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        lay = self.layout
        phi_dx, phi_dy, qd_dx, qd_dy = self.disc(t_s)
        zero = np.zeros(lay.n)
        f0 = transition(zero, t_s, np.zeros(3), np.zeros(3), phi_dx, phi_dy, lay)
        # psi noise: the end half here, the start half added to P[psi, psi] by the caller
        q0 = process_noise(f0, t_s, self.q_pos, self.q_vel, 0.0, qd_dx, qd_dy, lay,
                           self.q_bias)
        q0[PSI, PSI] += 0.5 * self.q_psi * t_s
        q0.flags.writeable = False
        phi_d = f0[NAV:, NAV:].copy() if lay.colored is not None else None
        hit = (f0, q0, phi_d, _blocks3(phi_d, lay))
        if len(self._cache) < 4096:
            self._cache[key] = hit
        return hit

    def step_bias(self, x: np.ndarray, t_s: float, dpsi_rad: float, dv_mps, dp_m,
                  bias: BiasIncrements | None, wrap: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` for a layout with the bias states (a tuning's, not the paper's: the
        pure :func:`predict_mean` and :func:`transition` with the cached colored block and
        Q0; ``bias`` the segment's :class:`BiasIncrements`). F is a fresh array here."""
        lay = self.layout
        phi_dx, phi_dy, _, _ = self.disc(t_s)
        dv, dp = np.asarray(dv_mps, dtype=float), np.asarray(dp_m, dtype=float)
        out = predict_mean(x, t_s, dpsi_rad, dv, dp, phi_dx, phi_dy, lay, bias)
        if wrap:  # frames.wrap_angle on one float (per IMU step)
            out[PSI] = (out[PSI] + math.pi) % (2.0 * math.pi) - math.pi
        f = transition(x, t_s, dv, dp, phi_dx, phi_dy, lay, bias)
        return out, f, self._templates(t_s)[1]

    def step(self, x: np.ndarray, t_s: float, dpsi_rad: float, dv_mps, dp_m,
             wrap: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_end, F, Q0) of one segment: :func:`predict_mean` and :func:`transition`; the
        full :func:`process_noise` is ``Q0 + F (q_psi T / 2 e_psi e_psi^T) F^T``, so the
        caller adds ``q_psi T / 2`` to ``P[psi, psi]`` before ``F P F^T + Q0``.
        ``dv_mps``, ``dp_m``: 3 numbers each (lists are fastest); ``wrap``: the end heading
        wrapped to [-pi, pi). The returned F is a cached
        array that the next call for the same segment length overwrites: use it at once."""
        if t_s == self._last_t_s:  # the common case: the same segment length as before
            f0, q0, phi_d, rows = self._last
        else:
            f0, q0, phi_d, rows = self._last = self._templates(t_s)
            self._last_t_s = t_s
        xl = x.tolist()  # scalar math on Python floats: cheaper than numpy at 13 values
        c, s = math.cos(xl[PSI]), math.sin(xl[PSI])
        dp0, dp1, dp2 = dp_m
        dv0, dv1, dv2 = dv_mps
        psi_end = xl[PSI] + dpsi_rad
        if wrap:
            psi_end = (psi_end + math.pi) % (2.0 * math.pi) - math.pi
        if rows is not None:  # the paper's third-order axes, unrolled
            p0, p1, p2, v0, v1, v2, _, d0, d1, d2, e0, e1, e2 = xl
            a0, a1, a2, a3, a4, a5, a6, a7, a8, b0, b1, b2, b3, b4, b5, b6, b7, b8 = rows
            out = np.array([p0 + v0 * t_s + c * dp0 - s * dp1,
                            p1 + v1 * t_s + s * dp0 + c * dp1,
                            p2 + v2 * t_s + dp2,
                            v0 + c * dv0 - s * dv1,
                            v1 + s * dv0 + c * dv1,
                            v2 + dv2,
                            psi_end,
                            a0 * d0 + a1 * d1 + a2 * d2,
                            a3 * d0 + a4 * d1 + a5 * d2,
                            a6 * d0 + a7 * d1 + a8 * d2,
                            b0 * e0 + b1 * e1 + b2 * e2,
                            b3 * e0 + b4 * e1 + b5 * e2,
                            b6 * e0 + b7 * e1 + b8 * e2])
        else:
            out = np.empty_like(x)
            out[:NAV] = [xl[0] + xl[3] * t_s + c * dp0 - s * dp1,
                         xl[1] + xl[4] * t_s + s * dp0 + c * dp1,
                         xl[2] + xl[5] * t_s + dp2,
                         xl[3] + c * dv0 - s * dv1,
                         xl[4] + s * dv0 + c * dv1,
                         xl[5] + dv2,
                         psi_end]
            if phi_d is not None:
                out[NAV:] = phi_d @ x[NAV:]
        f = f0  # cached: only its heading column varies, and it is rewritten on every call
        f[0, PSI], f[1, PSI] = -s * dp0 - c * dp1, c * dp0 - s * dp1
        f[3, PSI], f[4, PSI] = -s * dv0 - c * dv1, c * dv0 - s * dv1
        return out, f, q0


# -------------------------------------------------------------------------- measurements


def antenna_offset(psi_rad: float, roll_rad: float, pitch_rad: float,
                   lever_arm_m: list[float]) -> tuple[list[float], list[float]]:
    """The lever arm in the global frame ``R(phi, theta, psi) r_GPS`` (3 floats, m, eq. 3)
    and its derivative with respect to psi (East and North, m/rad; Up does not depend on
    psi), from Python floats (rad, m)."""
    # scalar math: rotating one 3-vector costs less than building the matrices
    l0, l1, l2 = lever_arm_m
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    r0 = cp * l0 + sp * sr * l1 + sp * cr * l2  # r_level = Ry(pitch) Rx(roll) r_GPS
    r1 = cr * l1 - sr * l2
    r2 = -sp * l0 + cp * sr * l1 + cp * cr * l2
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    # d/dpsi Rz r_level = Rz GEN r_level
    return [c * r0 - s * r1, s * r0 + c * r1, r2], [-s * r0 - c * r1, c * r0 - s * r1]


def gps_position_template(layout: StateLayout) -> np.ndarray:
    """The GPS position Jacobian (3, n) without its heading column: identity on p and the
    colored-error rows ``C_x``, ``C_y`` (eq. 2, 15); ``template @ x`` is ``p + C delta``."""
    h = np.zeros((3, layout.n))
    h[0, 0] = h[1, 1] = h[2, 2] = 1.0
    if layout.colored is not None:
        h[0, layout.dx] = layout.colored.c_x
        h[1, layout.dy] = layout.colored.c_y
    return h


def h_gps_position(x: np.ndarray, lever_arm_m: np.ndarray, roll_rad: float, pitch_rad: float,
                   layout: StateLayout) -> tuple[np.ndarray, np.ndarray]:
    """Predicted antenna position (3,) in the global frame, m, and its Jacobian (3, n).

    Eq. (3) inverted (``p + R r_GPS``) plus the colored error ``C delta`` (eq. 2, 15).
    """
    h = gps_position_template(layout)
    off, dpsi = antenna_offset(x.item(PSI), roll_rad, pitch_rad, lever_arm_m.tolist())
    z = h.dot(x) + off
    h[0, PSI], h[1, PSI] = dpsi
    return z, h


def gps_velocity_rows(v_e_mps: float, v_n_mps: float, psi_rad: float, ddv_x_mps: float,
                      ddv_y_mps: float) -> tuple[list[float], list[list[float]]]:
    """GPS horizontal velocity ``v_h - Rz(psi) D`` (2 floats, m/s) and its derivative with
    respect to ``(v_E, v_N, v_U, psi)`` (2 rows of 4), from Python floats: velocity (m/s),
    heading (rad) and the velocity change over the delay ``D`` in the current heading
    frame (m/s), eq. (4)-(5)."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    rx, ry = c * ddv_x_mps - s * ddv_y_mps, s * ddv_x_mps + c * ddv_y_mps
    return [v_e_mps - rx, v_n_mps - ry], [[1.0, 0.0, 0.0, ry], [0.0, 1.0, 0.0, -rx]]


def course_rows(v_e_mps: float, v_n_mps: float, psi_rad: float, ddv_x_mps: float,
                ddv_y_mps: float) -> tuple[float, list[float]]:
    """Eq. (15)'s ``atan2(v_y, v_x)`` of the velocity ``delay`` ago (rad) and its derivative
    with respect to ``(v_E, v_N, v_U, psi)`` (4 floats); arguments as
    :func:`gps_velocity_rows`. Only meaningful above a minimum speed."""
    (vx, vy), ((a0, _, _, a3), (_, b1, _, b3)) = gps_velocity_rows(
        v_e_mps, v_n_mps, psi_rad, ddv_x_mps, ddv_y_mps)
    q = vx * vx + vy * vy
    jx, jy = -vy / q, vx / q
    return math.atan2(vy, vx), [jx * a0, jy * b1, 0.0, jx * a3 + jy * b3]


def h_gps_velocity(x: np.ndarray, delay_dv_mps: np.ndarray, layout: StateLayout
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted GPS horizontal velocity (2,), m/s, and Jacobian (2, n), eq. (4)-(5)
    (:func:`gps_velocity_rows`).

    ``delay_dv_mps`` (2,): the velocity change over the receiver's delay in the current
    heading frame; the GPS reports ``v_h - Rz(psi) delay_dv``.
    """
    _, _, _, v0, v1, _, psi = x[:NAV].tolist()
    z, rows = gps_velocity_rows(v0, v1, psi, float(delay_dv_mps[0]), float(delay_dv_mps[1]))
    return np.array(z), _dense(rows, layout)


def _dense(rows: list[list[float]], layout: StateLayout) -> np.ndarray:
    """A Jacobian (m, n) from its :data:`SPEED_COLS` columns (m rows of 4)."""
    h = np.zeros((len(rows), layout.n))
    h[:, SPEED_COLS] = rows
    return h


def forward_speed_rows(v_e_mps: float, v_n_mps: float, v_u_mps: float, psi_rad: float,
                       roll_rad: float, pitch_rad: float
                       ) -> tuple[list[float], list[list[float]]]:
    """Velocity in tractor axes ``R^T v`` (3 floats, m/s) and its derivative with respect
    to ``(v_E, v_N, v_U, psi)`` (3 rows of 4; the Jacobian's only non-zero columns), from
    the velocity (m/s), heading, roll and pitch (rad) as Python floats (eq. 6-7)."""
    # unrolled scalar math: this runs 10 times per simulated second, and numpy costs more
    # than the arithmetic at this size
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    l0, l1 = c * v_e_mps + s * v_n_mps, -s * v_e_mps + c * v_n_mps  # Rz^T v
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    # rows 2 and 3 of Rp^T with Rp = Ry(pitch) Rx(roll); row 1 is (cp, 0, -sp)
    a1, b1, d1 = sp * sr, cr, cp * sr
    a2, b2, d2 = sp * cr, -sr, cp * cr
    z = [cp * l0 - sp * v_u_mps, a1 * l0 + b1 * l1 + d1 * v_u_mps,
         a2 * l0 + b2 * l1 + d2 * v_u_mps]
    # d/dv: Rp^T Rz^T; d/dpsi: Rp^T GEN^T Rz^T v with GEN^T (l0, l1, l2) = (l1, -l0, 0)
    rows = [[cp * c, cp * s, -sp, cp * l1],
            [a1 * c - b1 * s, a1 * s + b1 * c, d1, a1 * l1 - b1 * l0],
            [a2 * c - b2 * s, a2 * s + b2 * c, d2, a2 * l1 - b2 * l0]]
    return z, rows


def h_forward_speed(x: np.ndarray, roll_rad: float, pitch_rad: float, layout: StateLayout
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Velocity in tractor axes ``R^T v`` (3,), m/s, and Jacobian (3, n): compared with a
    wheel or radar reading ``[v_s, 0, 0]`` (eq. 6-7, see the module note)."""
    _, _, _, v0, v1, v2, psi = x[:NAV].tolist()
    z, rows = forward_speed_rows(v0, v1, v2, psi, roll_rad, pitch_rad)
    return np.array(z), _dense(rows, layout)


def h_heading(x: np.ndarray, offset_rad: float, layout: StateLayout
              ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted heading ``psi + offset`` (1,), rad, and Jacobian (1, n) (eq. 15's x7 rows;
    ``offset`` is minus the yaw turned during a course delay, plus pi when reversing)."""
    h = np.zeros((1, layout.n))
    h[0, PSI] = 1.0
    return np.array([x[PSI] + offset_rad]), h


def h_course_from_velocity(x: np.ndarray, delay_dv_mps: np.ndarray, layout: StateLayout
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (15)'s ``atan2(v_y, v_x)`` (1,), rad, of the velocity ``delay`` ago, and its
    Jacobian (1, n) (:func:`course_rows`). Only meaningful above a minimum speed."""
    _, _, _, v0, v1, _, psi = x[:NAV].tolist()
    z, row = course_rows(v0, v1, psi, float(delay_dv_mps[0]), float(delay_dv_mps[1]))
    return np.array([z]), _dense([row], layout)
