"""Every Jacobian of the EKF model against central differences, and the vectorized
segment predictor against eq. (16)'s per-sample Euler loop."""

from __future__ import annotations

import numpy as np
import pytest

from agrinav.config import load_receiver
from agrinav_ekf.model import (
    ColoredDiscretizer,
    ColoredNoise,
    StateLayout,
    cumulative_inputs,
    h_course_from_velocity,
    h_forward_speed,
    h_gps_position,
    h_gps_velocity,
    h_heading,
    predict_mean,
    segment_increments,
    transition,
)


@pytest.fixture(scope="module")
def layout() -> StateLayout:
    return StateLayout(ColoredNoise.of(load_receiver("haicom-hi204e")))


def _state(layout: StateLayout, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=layout.n)
    x[3:5] = [2.1, -1.3]
    x[6] = 2.9  # near the wrap-around
    return x


def _numjac(fun, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


def _segment(seed: int = 1, k: int = 25):
    rng = np.random.default_rng(seed)
    dt = np.full(k, 0.01) + rng.uniform(0, 0.004, k)
    acc = rng.normal(0, 0.6, (k, 3))
    yaw = rng.normal(0, 0.3, k)
    return dt, acc, yaw


def test_segment_predict_matches_per_sample_euler_loop(layout):
    dt, acc, yaw = _segment()
    x0 = _state(layout)
    disc = ColoredDiscretizer(layout.colored, exact=False)
    # reference: eq. (16) one IMU sample at a time (colored states left out: identity here)
    x = x0.copy()
    for k in range(dt.size):
        c, s = np.cos(x[6]), np.sin(x[6])
        a = np.array([c * acc[k, 0] - s * acc[k, 1], s * acc[k, 0] + c * acc[k, 1], acc[k, 2]])
        x[0:3] = x[0:3] + dt[k] * x[3:6]
        x[3:6] = x[3:6] + dt[k] * a
        x[6] = x[6] + dt[k] * yaw[k]
    w, a, pa = cumulative_inputs(dt, acc, yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    inc = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    phi_dx, phi_dy, _, _ = disc(float(inc.t_s[0]))
    got = predict_mean(x0, float(inc.t_s[0]), float(inc.dpsi_rad[0]), inc.dv_mps[0],
                       inc.dp_m[0], phi_dx, phi_dy, layout)
    np.testing.assert_allclose(got[:7], x[:7], rtol=0, atol=1e-12)
    # a segment that starts mid-grid gives the same as the loop from there
    inc2 = segment_increments(w, a, pa, grid, np.array([5]), np.array([dt.size]))
    assert inc2.t_s[0] == pytest.approx(grid[-1] - grid[5])


def test_transition_is_the_jacobian_of_the_segment_mean(layout):
    dt, acc, yaw = _segment(2)
    w, a, pa = cumulative_inputs(dt, acc, yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    inc = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    t, dpsi, dv, dp = float(inc.t_s[0]), float(inc.dpsi_rad[0]), inc.dv_mps[0], inc.dp_m[0]
    disc = ColoredDiscretizer(layout.colored, exact=True)
    phi_dx, phi_dy, _, _ = disc(t)
    x0 = _state(layout)
    f = transition(x0, t, dv, dp, phi_dx, phi_dy, layout)
    num = _numjac(lambda x: predict_mean(x, t, dpsi, dv, dp, phi_dx, phi_dy, layout), x0)
    np.testing.assert_allclose(f, num, atol=1e-8)


def test_transition_equals_product_of_per_step_jacobians(layout):
    dt, acc, yaw = _segment(4, 12)
    w, a, pa = cumulative_inputs(dt, acc, yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    lay = StateLayout(None)
    x = _state(lay)
    prod = np.eye(lay.n)
    for k in range(dt.size):  # compose one-step segments: F_k evaluated along the path
        inc = segment_increments(w, a, pa, grid, np.array([k]), np.array([k + 1]))
        fk = transition(x, float(inc.t_s[0]), inc.dv_mps[0], inc.dp_m[0], None, None, lay)
        prod = fk @ prod
        x = predict_mean(x, float(inc.t_s[0]), float(inc.dpsi_rad[0]), inc.dv_mps[0],
                         inc.dp_m[0], None, None, lay)
    x0 = _state(lay)
    inc = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    f = transition(x0, float(inc.t_s[0]), inc.dv_mps[0], inc.dp_m[0], None, None, lay)
    np.testing.assert_allclose(f, prod, atol=1e-12)


def test_gps_position_jacobian(layout):
    x0 = _state(layout)
    lever = np.array([1.0, -0.2, 3.0])
    z, h = h_gps_position(x0, lever, 0.05, -0.03, layout)
    num = _numjac(lambda x: h_gps_position(x, lever, 0.05, -0.03, layout)[0], x0)
    np.testing.assert_allclose(h, num, atol=1e-8)
    # the lever arm is turned with the heading: at psi = 0, level, it adds (1.0, -0.2, 3.0)
    x1 = np.zeros(layout.n)
    z1, _ = h_gps_position(x1, lever, 0.0, 0.0, layout)
    np.testing.assert_allclose(z1, lever, atol=1e-12)


def test_white_layout_gps_position_jacobian():
    lay = StateLayout(None)
    x0 = _state(lay)
    lever = np.array([1.0, 0.0, 3.0])
    z, h = h_gps_position(x0, lever, 0.0, 0.1, lay)
    num = _numjac(lambda x: h_gps_position(x, lever, 0.0, 0.1, lay)[0], x0)
    assert h.shape == (3, 7)
    np.testing.assert_allclose(h, num, atol=1e-8)


def test_gps_velocity_and_course_jacobians(layout):
    x0 = _state(layout)
    ddv = np.array([0.3, -0.4])
    _, h = h_gps_velocity(x0, ddv, layout)
    num = _numjac(lambda x: h_gps_velocity(x, ddv, layout)[0], x0)
    np.testing.assert_allclose(h, num, atol=1e-8)
    _, h = h_course_from_velocity(x0, ddv, layout)
    num = _numjac(lambda x: h_course_from_velocity(x, ddv, layout)[0], x0)
    np.testing.assert_allclose(h, num, atol=1e-7)
    _, h = h_heading(x0, -0.1, layout)
    num = _numjac(lambda x: h_heading(x, -0.1, layout)[0], x0)
    np.testing.assert_allclose(h, num, atol=1e-8)


def test_forward_speed_jacobian_and_value(layout):
    x0 = _state(layout)
    _, h = h_forward_speed(x0, 0.04, 0.02, layout)
    num = _numjac(lambda x: h_forward_speed(x, 0.04, 0.02, layout)[0], x0)
    np.testing.assert_allclose(h, num, atol=1e-8)
    # a tractor heading north-east at 2 m/s reads (2, 0, 0) in its own axes
    x = np.zeros(layout.n)
    x[6] = np.pi / 4
    x[3:5] = 2.0 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    z, _ = h_forward_speed(x, 0.0, 0.0, layout)
    np.testing.assert_allclose(z, [2.0, 0.0, 0.0], atol=1e-12)


def test_colored_discretizer_exact_and_euler_agree_for_short_steps(layout):
    exact = ColoredDiscretizer(layout.colored, exact=True)(0.01)
    euler = ColoredDiscretizer(layout.colored, exact=False)(0.01)
    np.testing.assert_allclose(euler[0], exact[0], atol=1e-5)
    np.testing.assert_allclose(euler[2], exact[2], rtol=0.02, atol=1e-14)


def test_segment_model_fast_path_matches_pure_functions(layout):
    from agrinav_ekf.model import SegmentModel, process_noise

    dt, acc, yaw = _segment(5, 10)
    w, a, pa = cumulative_inputs(dt, acc, yaw)
    grid = np.concatenate([[0.0], np.cumsum(dt)])
    inc = segment_increments(w, a, pa, grid, np.array([0]), np.array([dt.size]))
    t, dpsi, dv, dp = float(inc.t_s[0]), float(inc.dpsi_rad[0]), inc.dv_mps[0], inc.dp_m[0]
    qp, qv, qpsi = np.array([0.09, 0.09, 0.0025]), np.array([9e-4, 9e-4, 1e-4]), 0.017**2
    seg = SegmentModel(layout, qp, qv, qpsi, exact_colored=True)
    x0 = _state(layout)
    x1, f, q0 = seg.step(x0, t, dpsi, dv.tolist(), dp.tolist())
    phi_dx, phi_dy, qd_dx, qd_dy = seg.disc(t)
    np.testing.assert_allclose(x1, predict_mean(x0, t, dpsi, dv, dp, phi_dx, phi_dy, layout),
                               atol=1e-12)
    np.testing.assert_allclose(f, transition(x0, t, dv, dp, phi_dx, phi_dy, layout), atol=1e-12)
    p = np.diag(np.linspace(0.1, 2.0, layout.n))
    p_fast = p.copy()
    p_fast[6, 6] += 0.5 * qpsi * t
    q = process_noise(f, t, qp, qv, qpsi, qd_dx, qd_dy, layout)
    np.testing.assert_allclose(f @ p_fast @ f.T + q0, f @ p @ f.T + q, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(q) > -1e-15)
