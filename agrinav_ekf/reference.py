"""The paper's filter in its readable form (Section V.E), the yardstick of the fast path.

:class:`ReferenceCore` is :class:`~agrinav_ekf.core.EkfCore` with every hot path written the
plain way, straight from the model functions of :mod:`agrinav_ekf.model`:

- predict: eq. (16) over a segment as :func:`~agrinav_ekf.model.predict_mean`,
  :func:`~agrinav_ekf.model.transition` and :func:`~agrinav_ekf.model.process_noise`, with
  dense ``P = F P F^T + Q``;
- measurements: eq. (15)'s ``h_*`` functions (GPS position with the lever arm of eq. (3),
  GPS velocity eq. (4)-(5), wheel and radar eq. (6)-(7), course from velocity);
- update: the dense Joseph form :func:`~agrinav_ekf.update.joseph_update`; the wheel and
  radar pair as one joint 6-row update.

Everything that is policy and not model (start-up, R and its growth, gates, integrity,
slip and scale learning, counting) is inherited, so the two cores differ only in how the
same numbers are computed. ``forward_pass(stream, config, core_class=ReferenceCore)`` runs
the whole filter on it; the tests hold the fast path to it node by node.
"""

from __future__ import annotations

import math

import numpy as np

from agrinav.frames import rot_rpy, wrap_angle
from agrinav_ekf.core import EkfCore
from agrinav_ekf.model import (
    NAV,
    PSI,
    SPEED_COLS,
    h_course_from_velocity,
    h_forward_speed,
    h_gps_position,
    h_gps_velocity,
    predict_mean,
    process_noise,
    transition,
)
from agrinav_ekf.update import joseph_update, nis_of


class ReferenceCore(EkfCore):
    """:class:`EkfCore` computed the plain way (see the module note)."""

    # ------------------------------------------------------------------ predict
    def predict(self, t_s, dpsi_rad, dv_mps, dp_m, bias=None) -> None:
        lay = self.layout
        t_s = float(t_s)
        dv, dp = np.asarray(dv_mps, dtype=float), np.asarray(dp_m, dtype=float)
        phi_dx, phi_dy, qd_dx, qd_dy = self.segments.disc(t_s)
        x = predict_mean(self.x, t_s, float(dpsi_rad), dv, dp, phi_dx, phi_dy, lay, bias)
        x[PSI] = wrap_angle(x[PSI])
        f = transition(self.x, t_s, dv, dp, phi_dx, phi_dy, lay, bias)
        q = process_noise(f, t_s, self.q_pos, self.q_vel, self.q_psi, qd_dx, qd_dy, lay,
                          self.segments.q_bias)
        if self.q_scale != 1.0:  # integrity: the (p, v, psi) noise scaled
            q[:NAV, :NAV] *= self.q_scale
        if self.q_psi_extra:  # the extra heading noise, all at the segment's start
            g = f[:, PSI]
            q = q + self.q_psi_extra * t_s * np.outer(g, g)
        if self.q_pos_speed:
            dq = self.q_pos_speed * (self.x[3] ** 2 + self.x[4] ** 2) * t_s
            q[0, 0] += dq
            q[1, 1] += dq
        self.x, self.p = x, f @ self.p @ f.T + q
        self.t_s += t_s

    # ------------------------------------------------------- measurement models
    def _gps_position_model(self, roll_rad, pitch_rad):
        z, h = h_gps_position(self.x, self.lever, roll_rad, pitch_rad, self.layout)
        return z.tolist(), h

    def _gps_velocity_model(self, ddv_x_mps, ddv_y_mps):
        z, h = h_gps_velocity(self.x, np.array([ddv_x_mps, ddv_y_mps]), self.layout)
        return z.tolist(), h[:, SPEED_COLS]

    def _course_model(self, ddv_x_mps, ddv_y_mps):
        z, h = h_course_from_velocity(self.x, np.array([ddv_x_mps, ddv_y_mps]), self.layout)
        return float(z[0]), h[0, SPEED_COLS].tolist()

    def _speed_h(self, roll_rad: float, pitch_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (6)-(7) from the rotation matrix itself: ``R^T v`` and its Jacobian."""
        r = rot_rpy(roll_rad, pitch_rad, self.x[PSI])
        _, h = h_forward_speed(self.x, roll_rad, pitch_rad, self.layout)
        return r.T @ self.x[3:6], h

    # ------------------------------------------------------------------ updates
    def _apply(self, kind, resid, h, r_diag, gate, c0=0) -> bool:
        dense = np.zeros((h.shape[0], self.layout.n))
        dense[:, c0:c0 + h.shape[1]] = h
        res = joseph_update(self.x, self.p, np.asarray(resid, dtype=float), dense,
                            np.diag(np.asarray(r_diag, dtype=float)), gate)
        self.counts.bump("accepted" if res.accepted else "rejected", kind)
        if res.accepted:
            self.x, self.p = res.x, res.p
            self._after_update()
        return res.accepted

    def speeds(self, wheel_mps, radar_mps, roll_rad, pitch_rad) -> None:
        """Wheel and radar of one instant: each gated on its own, those that pass in one
        joint update (two identical H blocks, diagonal R)."""
        z_pred, h = self._speed_h(roll_rad, pitch_rad)
        rows = []
        ok_w = ok_r = False
        if wheel_mps is not None:
            wheel_mps, vw = self._wheel_corrected(wheel_mps)
            rw = np.array([wheel_mps, 0.0, 0.0]) - z_pred
            ok_w = nis_of(self.p, rw, h, vw * np.eye(3)) <= self.gate_speed
            rows += [(rw, vw)] * ok_w
        if radar_mps is not None:
            vr = self.var_radar
            rr = np.array([radar_mps * self.speed_scale, 0.0, 0.0]) - z_pred
            ok_r = nis_of(self.p, rr, h, vr * np.eye(3)) <= self.gate_speed
            rows += [(rr, vr)] * ok_r
        if rows:
            resid = np.concatenate([r for r, _ in rows])
            r = np.diag(np.repeat([v for _, v in rows], 3))
            res = joseph_update(self.x, self.p, resid, np.vstack([h] * len(rows)), r,
                                math.inf)
            self.x, self.p = res.x, res.p
            self._after_update()
        if wheel_mps is not None:
            self.counts.bump("accepted" if ok_w else "rejected", "wheel")
        if radar_mps is not None:
            self.counts.bump("accepted" if ok_r else "rejected", "radar")
            if ok_r:
                self._observe_slip(self._last_wheel_mps, radar_mps)
