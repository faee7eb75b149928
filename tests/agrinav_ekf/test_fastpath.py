"""The EKF's optimized hot paths against the readable form of the same model
(:class:`agrinav_ekf.reference.ReferenceCore`: the pure model functions ``predict_mean``,
``transition``, ``process_noise``, the ``h_*`` measurement functions and the generic dense
``joseph_update``) must give the same states (positions within 1e-6 m) and covariances
(within 1e-9 of the scale sqrt(P_ii P_jj)) at every node of a run, with the same gating
decisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

import agrinav_ekf.filter as ekf_filter
from agrinav_ekf import EkfBackend, EkfConfig
from agrinav_ekf.model import NAV, PSI, SPEED_COLS
from agrinav_ekf.reference import ReferenceCore
from agrinav_ekf.update import (
    joseph_gain_block,
    joseph_update,
    joseph_update_block,
)


def _both(stream, config=None):
    cfg = config or EkfConfig()
    fast, _ = ekf_filter.forward_pass(stream, cfg, keep=True)
    ref, core = ekf_filter.forward_pass(stream, cfg, keep=True, core_class=ReferenceCore)
    assert isinstance(core, ReferenceCore)
    return fast, ref


def _assert_same(fast, ref):
    assert fast.counts.accepted == ref.counts.accepted
    assert fast.counts.rejected == ref.counts.rejected
    dpos = np.abs(fast.x_post[:, :3] - ref.x_post[:, :3]).max()
    dpsi = np.abs((fast.x_post[:, PSI] - ref.x_post[:, PSI] + np.pi) % (2 * np.pi) - np.pi)
    d = np.sqrt(np.einsum("kii->ki", ref.p_post))
    rel = np.abs(fast.p_post - ref.p_post) / (d[:, :, None] * d[:, None, :])
    print(f"fast vs reference over {len(fast.node_t_s)} nodes: position {dpos:.1e} m, "
          f"heading {dpsi.max():.1e} rad, covariance {rel.max():.1e} of sqrt(Pii Pjj)")
    assert dpos < 1e-6
    assert dpsi.max() < 1e-9
    assert np.abs(fast.x_post[:, 3:6] - ref.x_post[:, 3:6]).max() < 1e-9
    assert rel.max() < 1e-9


def test_fast_path_matches_dense_reference_on_a_simulated_run(sim):
    # front end, roll and pitch, a 60 s GPS outage
    case = sim(duration_s=300.0, seed=3, outages=((150.0, 60.0),))
    fast, ref = _both(case.stream)
    assert fast.counts.accepted["radar"] > 2000  # the fused wheel+radar path ran
    _assert_same(fast, ref)


def test_fast_path_matches_reference_with_gating_and_magnetometer(synth):
    # radar spikes and GPS jumps gated out, magnetometer headings, wheel-only epochs
    stream, _ = synth(200.0, seed=4, radar_spikes=10, gps_jumps=4, mag=True)
    fast, ref = _both(stream)
    assert fast.counts.rejected.get("radar", 0) >= 10
    assert fast.counts.rejected.get("gps_position", 0) >= 4
    assert fast.counts.accepted.get("magnetometer", 0) > 100
    _assert_same(fast, ref)
    # the kept covariances are symmetric positive definite at every node
    p = fast.p_post
    assert np.abs(p - p.transpose(0, 2, 1)).max() < 1e-12 * np.abs(p).max()
    assert np.all(np.linalg.eigvalsh(0.5 * (p + p.transpose(0, 2, 1)))[:, 0] > 0)


def test_fast_path_matches_reference_without_colored_states(synth):
    stream, _ = synth(120.0, seed=12)
    fast, ref = _both(stream, EkfConfig(colored_noise=False))
    assert fast.x_post.shape[1] == NAV
    _assert_same(fast, ref)


def test_fast_path_matches_reference_with_the_tracked_gyro_tuning(synth):
    # the extra heading noise until the bias is tracked, the speed-proportional position
    # noise, the tracked bias taken off the yaw rate
    stream, _ = synth(200.0, seed=5)
    fast, ref = _both(stream, EkfConfig.tracked_gyro())
    _assert_same(fast, ref)


def test_fast_path_matches_reference_with_the_nhc_tuning(synth):
    # bias states, the lateral constraint and zero-velocity updates at a parked stretch
    stream, _ = synth(200.0, seed=6, speeds=False, accel_bias_mps2=(0.1, -0.05),
                      park=(100.0, 15.0))
    fast, ref = _both(stream, EkfConfig.nhc_tuning())
    assert fast.counts.accepted["nhc"] > 1000 and fast.counts.accepted["zupt"] > 20
    _assert_same(fast, ref)


def _random_case(rng, n=13, m=3):
    a = rng.normal(size=(n, n))
    p = a @ a.T + n * np.eye(n)
    hb = rng.normal(size=(m, 4))
    h = np.zeros((m, n))
    h[:, SPEED_COLS] = hb
    r = np.diag(rng.uniform(0.1, 1.0, m))
    return rng.normal(size=n), p, hb, h, r


def test_block_update_equals_dense_joseph_update():
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, p, hb, h, r = _random_case(rng)
        resid = rng.normal(size=3)
        dense = joseph_update(x, p, resid, h, r, math.inf)
        block = joseph_update_block(x, p, resid, hb, SPEED_COLS.start, r, math.inf)
        full = joseph_update_block(x, p, resid, h, 0, r, math.inf)  # H given whole
        for res in (block, full):
            np.testing.assert_allclose(res.x, dense.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(res.p, dense.p, rtol=0, atol=1e-11)
            assert res.nis == pytest.approx(dense.nis, rel=1e-12)
        # the gate decides the same way
        gate = 0.5 * dense.nis
        assert not joseph_update_block(x, p, resid, hb, 3, r, gate).accepted
        assert not joseph_update(x, p, resid, h, r, gate).accepted


def test_block_gain_is_the_joseph_form_for_any_gain():
    # a deliberately wrong S^-1 gives a suboptimal K: the standard form P - K H P would then
    # differ from the Joseph form; the block update must still equal the Joseph product
    rng = np.random.default_rng(5)
    n = 13
    for var in (0.3, 2.0):
        x, p, hb, h, _ = _random_case(rng)
        r = var * np.eye(3)
        hp = hb @ p[SPEED_COLS]
        s = h @ p @ h.T + r
        s_inv_wrong = np.linalg.inv(s) * 1.3 + 0.01
        resid = rng.normal(size=3)
        x1, p1 = joseph_gain_block(x, p, resid, hb, 3, hp, s_inv_wrong, var)
        k = p @ h.T @ s_inv_wrong.T
        a = np.eye(n) - k @ h
        joseph = a @ p @ a.T + k @ r @ k.T
        np.testing.assert_allclose(p1, joseph, rtol=0, atol=1e-10 * np.abs(joseph).max())
        standard = (np.eye(n) - k @ h) @ p
        assert np.abs(p1 - standard).max() > 1e-3 * np.abs(joseph).max()
        x_ref = x + k @ resid
        x_ref[PSI] = (x_ref[PSI] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(x1, x_ref, rtol=0, atol=1e-12)


def test_rts_over_the_fast_forward_pass_only_shrinks_sigma(synth):
    stream, _ = synth(120.0, seed=12)
    batch = EkfBackend().run(stream)
    smooth = EkfBackend(smooth=True).run(stream)
    assert np.all(np.isfinite(smooth.pos_enu_m)) and len(smooth) == len(batch)
    # RTS: no larger sigma than the filter anywhere, smaller on average
    assert np.all(smooth.sigma_en_m <= batch.sigma_en_m * (1 + 1e-9))
    assert smooth.sigma_en_m.mean() < 0.95 * batch.sigma_en_m.mean()


def _rts_reference(fp, core):
    """The RTS pass node by node with the scalar segment model (the plain form)."""
    from scipy.linalg import cho_factor, cho_solve

    m = fp.x_post.shape[0]
    xs = fp.x_post.copy()
    ps_nav = np.empty((m, NAV, NAV))
    ps = fp.p_post[m - 1].copy()
    ps_nav[m - 1] = ps[:NAV, :NAV]
    for j in range(m - 2, -1, -1):
        pj = fp.p_post[j]
        f, q = core.segment_model(fp.x_post[j], fp.dt_s[j + 1], fp.dv_mps[j + 1],
                                  fp.dp_m[j + 1])
        f = f.copy()
        pf = pj @ f.T
        p_prior = f @ pf + q
        p_prior = 0.5 * (p_prior + p_prior.T)
        c = cho_solve(cho_factor(p_prior), pf.T).T
        d = xs[j + 1] - fp.x_prior[j + 1]
        d[PSI] = (d[PSI] + np.pi) % (2.0 * np.pi) - np.pi
        xs[j] = fp.x_post[j] + c @ d
        ps = pj + c @ (ps - p_prior) @ c.T
        ps = 0.5 * (ps + ps.T)
        ps_nav[j] = ps[:NAV, :NAV]
    xs[:, PSI] = (xs[:, PSI] + np.pi) % (2.0 * np.pi) - np.pi
    return xs, ps_nav


@pytest.mark.parametrize("speed_noise", [False, True])
def test_stacked_segment_models_equal_the_scalar_one(synth, speed_noise):
    stream, _ = synth(60.0, seed=7)
    cfg = EkfConfig(q_pos_per_speed=0.03) if speed_noise else EkfConfig()
    fp, core = ekf_filter.forward_pass(stream, cfg, keep=True)
    core.q_psi_extra = 1e-5  # the extra heading noise enters both the same way
    sl = slice(0, fp.x_post.shape[0] - 1)
    nxt = slice(1, fp.x_post.shape[0])
    f, q = core.segment_models(fp.x_post[sl], fp.dt_s[nxt], fp.dv_mps[nxt], fp.dp_m[nxt])
    assert np.unique(np.round(fp.dt_s[nxt], 6)).size > 1  # several segment lengths
    for j in range(0, f.shape[0], 7):
        f1, q1 = core.segment_model(fp.x_post[j], fp.dt_s[j + 1], fp.dv_mps[j + 1],
                                    fp.dp_m[j + 1])
        np.testing.assert_allclose(f[j], f1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(q[j], q1, rtol=1e-13, atol=1e-18)


def test_blockwise_rts_equals_node_by_node_reference(synth, monkeypatch):
    import agrinav_ekf.smoother as smoother

    stream, _ = synth(120.0, seed=12)
    fp, core = ekf_filter.forward_pass(stream, EkfConfig(), keep=True)
    monkeypatch.setattr(smoother, "BLOCK", 97)  # several blocks, a short last one
    xs, ps = smoother.rts_smooth(fp, core)
    xr, pr = _rts_reference(fp, core)
    assert np.abs(xs[:, :3] - xr[:, :3]).max() < 1e-6
    d = np.sqrt(np.einsum("kii->ki", pr))
    assert (np.abs(ps - pr) / (d[:, :, None] * d[:, None, :])).max() < 1e-9
    # the smoother did something: the start is pulled towards later information
    assert np.abs(xs[:, :2] - fp.x_post[:, :2]).max() > 0.05


def test_smoother_gains_fall_back_to_the_pseudo_inverse():
    from agrinav_ekf.smoother import smoother_gains

    rng = np.random.default_rng(8)
    n = 5
    a = rng.normal(size=(3, n, n))
    p = a @ a.transpose(0, 2, 1) + np.eye(n)
    f = np.repeat(np.eye(n)[None], 3, axis=0)
    q = np.zeros((3, n, n))
    q[1] = -p[1]  # P_prior = 0 for the middle node: not positive definite
    p_prior, c = smoother_gains(p, f, q)
    np.testing.assert_allclose(c[0], p[0] @ np.linalg.inv(p_prior[0]), atol=1e-10)
    np.testing.assert_allclose(c[2], p[2] @ np.linalg.inv(p_prior[2]), atol=1e-10)
    np.testing.assert_allclose(c[1], 0.0, atol=1e-12)  # pinv of 0
