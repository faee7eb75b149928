"""Rauch-Tung-Striebel backward pass over the EKF's forward pass (batch post-processing).

For each segment j -> j+1 the transition F and process noise Q are rebuilt at the forward
posterior of node j (the same linearization the forward pass used), then

    P_prior = F P_j F^T + Q,   C = P_j F^T P_prior^-1,
    x_j^s = x_j + C (x_{j+1}^s - x_{j+1}^prior),   P_j^s = P_j + C (P_{j+1}^s - P_prior) C^T,

with the heading difference wrapped. Q carries the integrity's inflations
(:func:`integrity_noise`), so the backward pass is the smoother of the model the forward
pass ran.

F, Q, P_prior and the gain C depend on the forward pass only, so they are computed for a
block of nodes at once (stacked arrays, one numpy call per block instead of per node);
only the two recursions (x^s and P^s need the next node's smoothed values) are a loop.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from agrinav.errors import EstimationError
from agrinav.frames import wrap_angle
from agrinav_ekf.core import EkfCore
from agrinav_ekf.filter import ForwardPass
from agrinav_ekf.integrity import velocity_noise_q
from agrinav_ekf.model import NAV, PSI, BiasIncrements

# nodes per stacked block: bounds the memory of the (block, n, n) arrays (~1.4 MB each at
# 13 states) while keeping the per-block call overhead negligible
BLOCK = 1024


def smoother_gains(p_post: np.ndarray, f: np.ndarray, q: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(P_prior, C) of K segments: ``P_prior = F P F^T + Q`` (symmetrized) and the RTS gain
    ``C = P F^T P_prior^-1``, from posteriors ``p_post``, transitions ``f`` and noises ``q``
    (all (K, n, n)). A P_prior that is not positive definite (Cholesky fails) takes the
    pseudo-inverse, node by node."""
    pf = p_post @ f.transpose(0, 2, 1)
    p_prior = f @ pf + q
    p_prior = 0.5 * (p_prior + p_prior.transpose(0, 2, 1))
    try:
        np.linalg.cholesky(p_prior)  # all positive definite: one stacked solve
        c = np.linalg.solve(p_prior, pf.transpose(0, 2, 1)).transpose(0, 2, 1)
    except np.linalg.LinAlgError:
        c = np.empty_like(pf)
        for i in range(pf.shape[0]):  # rare: a block with a degenerate prior
            try:
                c[i] = cho_solve(cho_factor(p_prior[i]), pf[i].T).T
            except np.linalg.LinAlgError:
                c[i] = pf[i] @ np.linalg.pinv(p_prior[i])
    return p_prior, c


def _segment_models(fp: ForwardPass, core: EkfCore, lo: int, hi: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """F and Q (K, n, n) of the segments from nodes lo .. hi-1 to their successors."""
    b = fp.bias_inc
    return core.segment_models(fp.x_post[lo:hi], fp.dt_s[lo + 1:hi + 1],
                               fp.dv_mps[lo + 1:hi + 1], fp.dp_m[lo + 1:hi + 1],
                               fp.q_scale[lo + 1:hi + 1],
                               None if b is None else
                               BiasIncrements(b.mv[lo + 1:hi + 1], b.mp[lo + 1:hi + 1]))


def integrity_noise(fp: ForwardPass, core: EkfCore
                    ) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """What the forward pass's inflations mean for the backward pass: the extra process
    noise (n, n) of the segment ending at each node, and the forward posteriors with the
    outages' velocity noise carried through them.

    An inflation at a node is extra noise in the segment before it (else RTS carries the
    correction the inflation let in back across it, through Table I's small noise and the
    colored receiver states: on a car after a 30 s outage, a 127 m correction moved the
    track 5-13 m for 150 s before the outage). An after-outage inflation is a velocity
    noise over the whole outage: where the outage's nodes are pure predictions their
    posteriors are recomputed with it, so the correction is spread over the outage with the
    shape of a drift; otherwise it enters the segment before the first fix."""
    extra = {j: q.copy() for j, q in fp.prior_q.items()}
    p_post = fp.p_post
    assert p_post is not None
    n = p_post.shape[1]
    copied = False
    for j1, t_from_s, q in fp.outage_q:
        j0 = int(np.searchsorted(fp.node_t_s, t_from_s + 1e-9, side="right")) - 1
        inner = fp.measured[j0 + 1:j1] if fp.measured is not None else np.ones(1, bool)
        if j0 < 0 or j1 - j0 < 2 or np.any(inner) or np.any(fp.restart[j0 + 1:j1 + 1]):
            dq = velocity_noise_q(n, q, float(fp.node_t_s[j1] - fp.node_t_s[max(j0, 0)]))
            extra[j1] = extra[j1] + dq if j1 in extra else dq
            continue
        for j in range(j0 + 1, j1 + 1):
            dq = velocity_noise_q(n, q, float(fp.dt_s[j]))
            extra[j] = extra[j] + dq if j in extra else dq
        if not copied:
            p_post = p_post.copy()
            copied = True
        f, qq = _segment_models(fp, core, j0, j1 - 1)
        pj = p_post[j0]
        for i, j in enumerate(range(j0 + 1, j1)):  # pure predictions, now with the noise
            pj = f[i].dot(pj).dot(f[i].T) + qq[i] + extra[j]
            p_post[j] = 0.5 * (pj + pj.T)
    return extra, p_post


def rts_smooth(fp: ForwardPass, core: EkfCore) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states (M, n) and (p, v, psi) covariances (M, 7, 7) at every node of ``fp``
    (which must have been run with ``keep=True``), with the integrity's inflations in the
    priors (:func:`integrity_noise`)."""
    if fp.x_post is None or fp.p_post is None or fp.x_prior is None:
        raise EstimationError("RTS smoothing needs a forward pass that kept its states")
    m, n = fp.x_post.shape
    extra, p_post_all = integrity_noise(fp, core)
    xs = fp.x_post.copy()
    ps_nav = np.empty((m, NAV, NAV))
    ps = p_post_all[m - 1].copy()
    ps_nav[m - 1] = ps[:NAV, :NAV]
    hi = m - 1  # nodes lo .. hi-1 are smoothed from their successors
    restarts = set(np.flatnonzero(fp.restart).tolist())
    while hi > 0:
        lo = max(hi - BLOCK, 0)
        f, q = _segment_models(fp, core, lo, hi)
        for j, dq in extra.items():
            if lo < j <= hi:
                q[j - lo - 1] += dq
        p_prior, c = smoother_gains(p_post_all[lo:hi], f, q)
        x_post, x_prior, p_post = fp.x_post, fp.x_prior, p_post_all
        for i in range(hi - lo - 1, -1, -1):  # sequential by nature: each step needs the next
            j = lo + i
            if j + 1 in restarts:  # re-initialised there: nothing carries across
                xs[j] = x_post[j]
                ps = p_post[j].copy()
                ps_nav[j] = ps[:NAV, :NAV]
                continue
            ci = c[i]
            d = xs[j + 1] - x_prior[j + 1]
            # wrap_angle inlined: a scalar per node, where its asarray would dominate
            d[PSI] = (d.item(PSI) + np.pi) % (2.0 * np.pi) - np.pi
            xs[j] = x_post[j] + ci.dot(d)
            ps = p_post[j] + ci.dot(ps - p_prior[i]).dot(ci.T)
            ps = 0.5 * (ps + ps.T)
            ps_nav[j] = ps[:NAV, :NAV]
        hi = lo
    xs[:, PSI] = wrap_angle(xs[:, PSI])
    return xs, ps_nav
