"""Custom factors: analytic Jacobians against numerical derivatives, and each factor on a
tiny graph with a known answer."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from agrinav.config import load_receiver
from agrinav_fg import factors as fac
from agrinav_fg.colored import ColoredNoiseModel, floored_covariance

X = [gtsam.symbol("x", i) for i in range(4)]
V = [gtsam.symbol("v", i) for i in range(4)]
C = [gtsam.symbol("c", i) for i in range(4)]


def _pose(rng: np.random.Generator) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3.Ypr(*rng.uniform(-np.pi, np.pi, 1), *rng.uniform(-0.3, 0.3, 2)),
                       rng.normal(0, 50, 3))


def _retract(values: gtsam.Values, key: int, delta: np.ndarray) -> gtsam.Values:
    out = gtsam.Values(values)
    ch = gtsam.Symbol(key).chr()
    if ch == ord("x"):
        out.update(key, values.atPose3(key).retract(delta))
    else:
        out.update(key, values.atVector(key) + delta)
    return out


def numerical_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values,
                        eps: float = 1e-6) -> list[np.ndarray]:
    """Central differences of the unwhitened error over each key's tangent space."""
    out = []
    for key in factor.keys():
        dim = 6 if gtsam.Symbol(key).chr() == ord("x") else values.atVector(key).shape[0]
        cols = []
        for d in range(dim):
            e = np.zeros(dim)
            e[d] = eps
            plus = factor.unwhitenedError(_retract(values, key, e))
            minus = factor.unwhitenedError(_retract(values, key, -e))
            cols.append((plus - minus) / (2 * eps))
        out.append(np.column_stack(cols))
    return out


def analytic_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values) -> list[np.ndarray]:
    # the whitened linearization of a Gaussian (non-robust) model is A = W H; recover H
    # by evaluating the callback directly with a Jacobian list
    hs = gtsam.JacobianVector()
    for key in factor.keys():
        dim = 6 if gtsam.Symbol(key).chr() == ord("x") else values.atVector(key).shape[0]
        hs.append(np.zeros((factor.dim(), dim)))
    factor_err = factor.unwhitenedError(values, hs)
    assert np.all(np.isfinite(factor_err))
    return [np.asarray(h) for h in hs]


def check(factor: gtsam.CustomFactor, values: gtsam.Values) -> None:
    for a, n in zip(analytic_jacobians(factor, values), numerical_jacobians(factor, values),
                    strict=True):
        np.testing.assert_allclose(a, n, atol=1e-6, rtol=1e-5)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_gps_position_jacobians(rng):
    rec = load_receiver("haicom-hi204e")
    col = ColoredNoiseModel(rec)
    for _ in range(5):
        v = gtsam.Values()
        v.insert(X[0], _pose(rng))
        v.insert(C[0], rng.normal(0, 1.0, col.dim))
        f = fac.gps_position_factor(X[0], C[0], rng.normal(0, 1, 3), col.c_e, col.c_n,
                                    rng.normal(0, 50, 3), np.array([0.3, 0.3, 5.0]), None)
        check(f, v)
        f2 = fac.gps_position_factor(X[0], None, rng.normal(0, 1, 3), col.c_e, col.c_n,
                                     rng.normal(0, 50, 3), np.array([0.3, 0.3, 5.0]), 2.0)
        check(f2, v)


def test_body_velocity_jacobians(rng):
    for rows in ((0,), (1, 2), (0, 0, 1, 2)):
        v = gtsam.Values()
        v.insert(X[1], _pose(rng))
        v.insert(V[1], rng.normal(0, 3, 3))
        om = rng.normal(0, 0.1, 3)
        z = rng.normal(0, 1, len(rows))
        sig = np.full(len(rows), 0.2)
        check(fac.body_velocity_factor(X[1], V[1], om, rows, z, sig, None), v)


def test_heading_and_gps_velocity_jacobians(rng):
    for _ in range(5):
        v = gtsam.Values()
        v.insert(X[0], _pose(rng))
        v.insert(V[0], rng.normal(0, 3, 3))
        v.insert(V[1], rng.normal(0, 3, 3))
        # keep the measurement away from the +-pi wrap so differences are smooth
        yaw = fac.heading_of(v.atPose3(X[0]).rotation().matrix())
        check(fac.heading_factor(X[0], yaw + 0.3, 0.05, None), v)
        check(fac.gps_velocity_factor(X[0], V[0], V[1], 0.4, rng.normal(0, 0.2, 3),
                                      rng.normal(0, 2, 2), 0.3, None), v)
        check(fac.gps_velocity_factor(X[0], V[0], V[0], 1.0, rng.normal(0, 0.2, 3),
                                      rng.normal(0, 2, 2), 0.3, None), v)
        cov = fac.velocity_covariance_en(rng.uniform(-np.pi, np.pi), 0.1, 0.4)
        check(fac.gps_velocity_factor(X[0], V[0], V[1], 0.7, rng.normal(0, 0.2, 3),
                                      rng.normal(0, 2, 2), cov, None), v)


def test_velocity_covariance_is_along_and_across_the_course():
    course = np.deg2rad(30.0)
    cov = fac.velocity_covariance_en(course, 0.1, 0.5)
    along = np.array([np.cos(course), np.sin(course)])
    across = np.array([-np.sin(course), np.cos(course)])
    assert along @ cov @ along == pytest.approx(0.01)
    assert across @ cov @ across == pytest.approx(0.25)
    assert along @ cov @ across == pytest.approx(0.0, abs=1e-12)


def test_gps_velocity_covariance_weights_the_across_component_less():
    # one velocity key between a prior and a GPS velocity with a 10x larger across sigma:
    # the estimate takes the measurement along the course and stays near the prior across
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorVector(V[0], np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    g.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    z = np.array([1.0, 1.0])  # along East 1 m/s, across (North) 1 m/s for course 0
    g.add(fac.gps_velocity_factor(X[0], V[0], V[0], 1.0, np.zeros(3), z,
                                  fac.velocity_covariance_en(0.0, 0.01, 1.0), None))
    init = gtsam.Values()
    init.insert(V[0], np.zeros(3))
    init.insert(X[0], gtsam.Pose3())
    est = gtsam.GaussNewtonOptimizer(g, init).optimize().atVector(V[0])
    assert est[0] == pytest.approx(1.0 / (1.0 + 0.01 ** 2 / 0.1 ** 2), rel=1e-6)  # ~0.99
    assert est[1] == pytest.approx(1.0 / (1.0 + 1.0 / 0.1 ** 2), rel=1e-6)  # ~0.0099


def test_colored_and_cv_jacobians(rng):
    rec = load_receiver("haicom-hi204e")
    col = ColoredNoiseModel(rec)
    phi, qd = col.transition(0.5)
    v = gtsam.Values()
    c0, c1 = rng.normal(0, 1.0, col.dim), rng.normal(0, 1.0, col.dim)
    v.insert(C[0], c0)
    v.insert(C[1], c1)
    # the linear container factor's error is the Mahalanobis norm of c1 - Phi c0 under Qd
    f = fac.colored_between_factor(C[0], C[1], phi, qd)
    r = c1 - phi @ c0
    assert f.error(v) == pytest.approx(0.5 * r @ np.linalg.solve(qd, r), rel=1e-6)
    # and its whitened Jacobian carries the information [-Phi I]^T Qd^-1 [-Phi I]
    a, _ = f.linearize(v).jacobian()
    h = np.hstack([-phi, np.eye(col.dim)])
    np.testing.assert_allclose(a.T @ a, h.T @ np.linalg.solve(qd, h), rtol=1e-6,
                               atol=1e-6 * np.abs(h.T @ np.linalg.solve(qd, h)).max())
    v.insert(X[0], _pose(rng))
    v.insert(X[1], _pose(rng))
    v.insert(V[0], rng.normal(0, 3, 3))
    v.insert(V[1], rng.normal(0, 3, 3))
    check(fac.cv_motion_factor(X[0], V[0], X[1], V[1], 0.5, 0.5), v)


def test_heading_residual_wraps():
    rot = gtsam.Rot3.Ypr(np.pi - 0.01, 0.0, 0.0).matrix()
    r, _ = fac.heading_residual(rot, -np.pi + 0.01)
    assert r[0] == pytest.approx(-0.02, abs=1e-9)


def test_colored_transition_matches_model():
    rec = load_receiver("haicom-hi204e")
    col = ColoredNoiseModel(rec)
    d = col.state_scale
    phi, qd = col.transition(1.0)
    phx, qx = rec.x.discretize(1.0)
    # scaled units: Phi' = D^-1 Phi D, the same dynamics
    np.testing.assert_allclose(phi[:3, :3], phx * d[None, :3] / d[:3, None])
    np.testing.assert_allclose(phi[3:, :3], 0.0)
    # the output is unchanged by the scaling: C' d' = C d
    x = np.random.default_rng(0).normal(0, 1, 3) * d[:3]
    assert col.c_e @ (x / d[:3]) == pytest.approx(rec.x.C @ x)
    # the stationary covariance is invariant under the transition: P = Phi P Phi^T + Qd
    p = col.stationary_covariance()
    np.testing.assert_allclose(np.diag(p), 1.0, rtol=1e-6)
    np.testing.assert_allclose(phi @ p @ phi.T + qd, p, rtol=1e-5, atol=1e-6)
    assert col.stationary_sigma_en_m()[0] == pytest.approx(2.61, abs=0.05)
    assert np.sqrt(col.c_e @ p[:3, :3] @ col.c_e) == pytest.approx(2.61, abs=0.05)


def test_floored_covariance_is_invertible():
    c = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    f = floored_covariance(c, 1e-6)
    w = np.linalg.eigvalsh(f)
    assert w.min() > 0 and w.max() / w.min() < 1.01e6
    np.testing.assert_allclose(f, c, atol=2e-5)


# ------------------------------------------------------------- tiny graphs, known answers


def _solve(graph: gtsam.NonlinearFactorGraph, init: gtsam.Values) -> gtsam.Values:
    return gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()


def test_tiny_graph_gps_lever_arm():
    """Heading known, GPS fixes the antenna: the IMU point is the fix minus R l."""
    g = gtsam.NonlinearFactorGraph()
    rot = gtsam.Rot3.Ypr(0.7, 0.0, 0.0)
    g.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(rot, np.zeros(3)),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.r_[1e-3, 1e-3, 1e-3,
                                                                        1e3, 1e3, 1e3])))
    lever = np.array([0.5, -0.3, 0.4])
    z = np.array([100.0, 200.0, 30.0])
    g.add(fac.gps_position_factor(X[0], None, lever, np.zeros(1), np.zeros(1), z,
                                  np.array([0.3, 0.3, 1.0]), None))
    init = gtsam.Values()
    init.insert(X[0], gtsam.Pose3(gtsam.Rot3.Ypr(0.5, 0.0, 0.0), np.array([90.0, 190.0, 0.0])))
    res = _solve(g, init).atPose3(X[0])
    np.testing.assert_allclose(res.translation(), z - rot.matrix() @ lever, atol=1e-3)


def test_tiny_graph_colored_state_explains_offset():
    """Two fixes of a still antenna 2 m apart, 1 s apart; the position is pinned, so the
    colored states take the difference exactly as the Gaussian conditional of eq. (1)-(2)
    says (posterior mean of the stacked states given both fixes)."""
    rec = load_receiver("haicom-hi204e")
    col = ColoredNoiseModel(rec)
    phi, qd = col.transition(1.0)
    g = gtsam.NonlinearFactorGraph()
    pose = gtsam.Pose3()
    for i in range(2):
        g.add(gtsam.PriorFactorPose3(X[i], pose, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    p0 = col.stationary_covariance()
    g.add(gtsam.PriorFactorVector(C[0], np.zeros(col.dim),
                                  gtsam.noiseModel.Gaussian.Covariance(p0)))
    g.add(fac.colored_between_factor(C[0], C[1], phi, qd))
    z = [np.zeros(3), np.array([2.0, 0.0, 0.0])]
    for i in range(2):
        g.add(fac.gps_position_factor(X[i], C[i], np.zeros(3), col.c_e, col.c_n, z[i],
                                      np.array([0.3, 0.3, 1.0]), None))
    init = gtsam.Values()
    for i in range(2):
        init.insert(X[i], pose)
        init.insert(C[i], np.zeros(col.dim))
    res = _solve(g, init)
    # the same problem in closed form: joint prior of (c0, c1), two linear measurements
    joint = np.block([[p0, p0 @ phi.T], [phi @ p0, phi @ p0 @ phi.T + qd]])
    h = np.zeros((4, 2 * col.dim))
    h[0, :3], h[1, 3:6] = col.c_e, col.c_n
    h[2, 6:9], h[3, 9:] = col.c_e, col.c_n
    y = np.array([0.0, 0.0, 2.0, 0.0])
    mean = joint @ h.T @ np.linalg.solve(h @ joint @ h.T + 0.09 * np.eye(4), y)
    np.testing.assert_allclose(col.output_m(res.atVector(C[1])),
                               col.output_m(mean[col.dim:]), atol=1e-4)
    np.testing.assert_allclose(col.output_m(res.atVector(C[0])),
                               col.output_m(mean[:col.dim]), atol=1e-4)
    assert col.output_m(res.atVector(C[1]))[0] > 0.5  # the jump is partly colored error


def test_tiny_graph_forward_speed_and_nhc():
    """Heading fixed at 30 deg, speed 2 m/s and NHC: the velocity is 2 m/s along heading."""
    psi = np.deg2rad(30.0)
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(gtsam.Rot3.Ypr(psi, 0, 0), np.zeros(3)),
                                 gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
    g.add(fac.body_velocity_factor(X[0], V[0], np.zeros(3), (0, 0, 1, 2),
                                   np.array([2.1, 1.9, 0.0, 0.0]),
                                   np.array([0.1, 0.1, 0.05, 0.05]), 1.5))
    init = gtsam.Values()
    init.insert(X[0], gtsam.Pose3(gtsam.Rot3.Ypr(psi, 0, 0), np.zeros(3)))
    init.insert(V[0], np.zeros(3))
    v = _solve(g, init).atVector(V[0])
    np.testing.assert_allclose(v, 2.0 * np.array([np.cos(psi), np.sin(psi), 0.0]), atol=1e-6)


def test_tiny_graph_heading_and_gps_velocity():
    """GPS velocity between two keyframes (w = 0.25) and a heading measurement."""
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorVector(V[0], np.array([1.0, 0.0, 0.0]),
                                  gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
    g.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(gtsam.Rot3.Ypr(0.2, 0, 0), np.zeros(3)),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.r_[1e-4, 1e-4, 10.0,
                                                                        1e-4, 1e-4, 1e-4])))
    g.add(fac.heading_factor(X[0], 0.5, 0.01, None))
    # V1's East: 0.75*1 + 0.25*v1 = 2 -> v1 = 5; North: 0.25*v1n = 1 -> v1n = 4
    g.add(fac.gps_velocity_factor(X[0], V[0], V[1], 0.25, np.zeros(3), np.array([2.0, 1.0]),
                                  0.01, None))
    g.add(gtsam.PriorFactorVector(V[1], np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[1e3, 1e3, 1e-4])))
    init = gtsam.Values()
    init.insert(X[0], gtsam.Pose3())
    init.insert(V[0], np.zeros(3))
    init.insert(V[1], np.zeros(3))
    res = _solve(g, init)
    np.testing.assert_allclose(res.atVector(V[1])[:2], [5.0, 4.0], atol=1e-3)
    assert fac.heading_of(res.atPose3(X[0]).rotation().matrix()) == pytest.approx(0.5, abs=1e-3)


def test_tiny_graph_cv_motion():
    """Constant velocity: two position priors 10 m apart over 5 s give 2 m/s."""
    g = gtsam.NonlinearFactorGraph()
    rot_free = np.r_[1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4]
    g.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(rot_free)))
    g.add(gtsam.PriorFactorPose3(X[1], gtsam.Pose3(gtsam.Rot3(), np.array([10.0, 0, 0])),
                                 gtsam.noiseModel.Diagonal.Sigmas(rot_free)))
    g.add(fac.cv_motion_factor(X[0], V[0], X[1], V[1], 5.0, 0.5))
    init = gtsam.Values()
    init.insert(X[0], gtsam.Pose3())
    init.insert(X[1], gtsam.Pose3())
    init.insert(V[0], np.zeros(3))
    init.insert(V[1], np.zeros(3))
    res = _solve(g, init)
    # the optimum of [p1 - p0 - v0 dt, v1 - v0] with no other velocity info: v0 = v1 = 2
    np.testing.assert_allclose(res.atVector(V[0])[0], 2.0, atol=1e-3)
    np.testing.assert_allclose(res.atVector(V[1])[0], 2.0, atol=1e-3)


S = [gtsam.symbol("s", i) for i in range(4)]


def test_scaled_body_velocity_jacobians(rng):
    # wheel and radar rows scaled by their factors, NHC rows unscaled
    for rows, which in (((0,), (1,)), ((0, 0, 1, 2), (0, 1, -1, -1)), ((1, 2), (-1, -1))):
        v = gtsam.Values()
        v.insert(X[1], _pose(rng))
        v.insert(V[1], rng.normal(0, 3, 3))
        v.insert(S[1], rng.uniform(0.9, 1.1, 2))
        z = rng.normal(0, 3, len(rows))
        f = fac.body_velocity_factor(X[1], V[1], rng.normal(0, 0.1, 3), rows, z,
                                     np.full(len(rows), 0.2), None, S[1], which)
        check(f, v)


def test_scaled_speed_residual_values():
    rot = np.eye(3)
    r, _, _, hs = fac.body_velocity_residual(rot, np.array([3.0, 0.0, 0.0]), np.zeros(3),
                                             np.array([0, 0, 1]), np.array([3.3, 2.9, 0.0]),
                                             True, np.array([0.9, 1.05]), [0, 1, -1])
    np.testing.assert_allclose(r, [3.0 - 0.9 * 3.3, 3.0 - 1.05 * 2.9, 0.0])
    np.testing.assert_allclose(hs, [[-3.3, 0.0], [0.0, -2.9], [0.0, 0.0]])


def test_speed_scale_random_walk_and_slip_on_a_tiny_graph():
    # a known forward speed of 3 m/s read by a wheel 10 % high and a radar 1 % high: the
    # scale states of two keyframes linked by the random walk take 1/1.1 and 1/1.01
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    for k in range(2):
        g.add(gtsam.PriorFactorPose3(X[k], gtsam.Pose3(),
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
        g.add(gtsam.PriorFactorVector(V[k], np.array([3.0, 0.0, 0.0]),
                                      gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
        g.add(fac.body_velocity_factor(X[k], V[k], np.zeros(3), (0, 0), np.array([3.3, 3.03]),
                                       np.array([0.05, 0.05]), None, S[k], (0, 1)))
        v.insert(X[k], gtsam.Pose3())
        v.insert(V[k], np.array([3.0, 0.0, 0.0]))
        v.insert(S[k], np.ones(2))
    g.add(gtsam.PriorFactorVector(S[0], np.ones(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    g.add(fac.speed_scale_between_factor(S[0], S[1], np.array([1e-3, 1e-3])))
    out = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    for k in range(2):
        np.testing.assert_allclose(out.atVector(S[k]), [1 / 1.1, 1 / 1.01], atol=1e-3)
    # the random walk factor itself: zero at equal states, whitened by its sigmas
    e = gtsam.Values()
    e.insert(S[0], np.array([1.0, 1.0]))
    e.insert(S[1], np.array([1.002, 1.0]))
    f = fac.speed_scale_between_factor(S[0], S[1], np.array([1e-3, 1e-3]))
    assert f.error(e) == pytest.approx(0.5 * 2.0 ** 2, rel=1e-9)


def test_gps_velocity_sigma_along_grows_with_acceleration():
    # straight, steady: the speed noise along, speed x course noise across
    along, across = fac.gps_velocity_sigmas_mps(3.0, 0.0, 0.0, 0.02, 0.1, 0.4)
    assert along == pytest.approx(0.1)
    assert across == pytest.approx(math.hypot(0.1, 0.06))
    # starting off at 0.4 m/s^2 with a delay known to 0.4 s: 0.16 m/s more along, not across
    a_up, c_up = fac.gps_velocity_sigmas_mps(3.0, 0.0, 0.4, 0.02, 0.1, 0.4)
    a_dn, c_dn = fac.gps_velocity_sigmas_mps(3.0, 0.0, -0.4, 0.02, 0.1, 0.4)
    assert a_up == pytest.approx(math.hypot(0.1, 0.16)) and a_dn == pytest.approx(a_up)
    assert c_up == pytest.approx(across) and c_dn == pytest.approx(across)
    # turning: v * rate * delay sigma on both
    a_t, c_t = fac.gps_velocity_sigmas_mps(3.0, -0.1, 0.0, 0.02, 0.1, 0.4)
    assert a_t == pytest.approx(math.hypot(0.1, 0.12))
    assert c_t == pytest.approx(math.hypot(0.1, 0.12, 0.06))
