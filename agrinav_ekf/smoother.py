"""Rauch-Tung-Striebel backward pass over the EKF's forward pass (batch post-processing).

For each segment j -> j+1 the transition F and process noise Q are rebuilt at the forward
posterior of node j (the same linearization the forward pass used), then

    P_prior = F P_j F^T + Q,   C = P_j F^T P_prior^-1,
    x_j^s = x_j + C (x_{j+1}^s - x_{j+1}^prior),   P_j^s = P_j + C (P_{j+1}^s - P_prior) C^T,

with the heading difference wrapped.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from agrinav.errors import EstimationError
from agrinav_ekf.core import EkfCore
from agrinav_ekf.filter import ForwardPass
from agrinav_ekf.model import NAV, PSI


def rts_smooth(fp: ForwardPass, core: EkfCore) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states (M, n) and (p, v, psi) covariances (M, 7, 7) at every node of ``fp``
    (which must have been run with ``keep=True``)."""
    if fp.x_post is None or fp.p_post is None or fp.x_prior is None:
        raise EstimationError("RTS smoothing needs a forward pass that kept its states")
    m, n = fp.x_post.shape
    xs = fp.x_post.copy()
    ps_nav = np.empty((m, NAV, NAV))
    ps = fp.p_post[m - 1].copy()
    ps_nav[m - 1] = ps[:NAV, :NAV]
    for j in range(m - 2, -1, -1):  # sequential by nature: each step needs the next one
        pj = fp.p_post[j]
        f, q = core.segment_model(fp.x_post[j], fp.dt_s[j + 1], fp.dv_mps[j + 1],
                                  fp.dp_m[j + 1])
        pf = pj @ f.T
        p_prior = f @ pf + q
        p_prior = 0.5 * (p_prior + p_prior.T)
        try:
            c = cho_solve(cho_factor(p_prior), pf.T).T
        except np.linalg.LinAlgError:
            c = pf @ np.linalg.pinv(p_prior)
        d = xs[j + 1] - fp.x_prior[j + 1]
        d[PSI] = (d[PSI] + np.pi) % (2.0 * np.pi) - np.pi
        xs[j] = fp.x_post[j] + c @ d
        ps = pj + c @ (ps - p_prior) @ c.T
        ps = 0.5 * (ps + ps.T)
        ps_nav[j] = ps[:NAV, :NAV]
    xs[:, PSI] = (xs[:, PSI] + np.pi) % (2.0 * np.pi) - np.pi
    return xs, ps_nav
