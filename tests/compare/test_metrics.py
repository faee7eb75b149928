"""Hand-computed cases for compare.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from compare import metrics as m


def test_cep95_of_a_known_circle_is_its_radius():
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    err = 3.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    assert m.cep95_m(err) == pytest.approx(3.0)
    assert m.rmse_m(err) == pytest.approx(3.0)
    assert m.max_m(err) == pytest.approx(3.0)


def test_cep95_is_the_95_percent_quantile_of_distances():
    d = np.arange(1, 101, dtype=float)  # 1..100 m
    # 0.95 quantile with linear interpolation: index 94.05 -> 95.05 m
    assert m.cep95_m(d) == pytest.approx(95.05)
    d2, p = m.error_cdf(d[::-1])
    assert d2[0] == 1.0 and p[-1] == 1.0 and p[49] == pytest.approx(0.5)
    assert np.isnan(m.cep95_m(np.array([np.nan, np.nan])))


def test_improvement_is_the_area_reduction():
    assert m.improvement_pct(1.0, 2.0) == pytest.approx(75.0)
    assert m.improvement_pct(2.0, 2.0) == pytest.approx(0.0)
    assert m.improvement_pct(4.0, 2.0) == pytest.approx(-300.0)
    assert np.isnan(m.improvement_pct(1.0, 0.0))


def test_interpolation_never_bridges_gaps_nor_extrapolates():
    t = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    x = np.column_stack([t * 2.0, -t])
    q = np.array([-0.5, 0.5, 2.0, 5.0, 10.5, 11.0, 11.5])
    out, valid = m.interpolate_track(t, x, q, max_gap_s=2.0)
    assert valid.tolist() == [False, True, True, False, True, True, False]
    np.testing.assert_allclose(out[1], [1.0, -0.5])
    np.testing.assert_allclose(out[4], [21.0, -10.5])
    assert np.all(np.isnan(out[~valid]))
    # default gap: 3.5 x median spacing (1 s) does not bridge the 8 s hole either
    _, v2 = m.interpolate_track(t, x, q)
    assert v2.tolist() == valid.tolist()


def test_angle_interpolation_goes_the_short_way():
    t = np.array([0.0, 1.0])
    a = np.array([np.pi - 0.1, -np.pi + 0.1])
    out, valid = m.interpolate_angle(t, a, np.array([0.5]), max_gap_s=2.0)
    assert valid[0]
    assert abs(abs(out[0]) - np.pi) < 1e-9


def test_absolute_errors_of_an_offset_track():
    t = np.arange(0.0, 100.0, 1.0)
    ref = np.column_stack([t, np.zeros_like(t), np.full_like(t, 50.0)])
    est = ref + np.array([3.0, 4.0, 1.0])
    err = m.absolute_errors(t[::2] + 0.0, est[::2], t, ref, max_gap_s=2.5)
    assert err.n == 99  # t = 99 is past the estimate's last sample (98)
    np.testing.assert_allclose(err.horizontal_m, 5.0)
    np.testing.assert_allclose(err.err_enu_m[err.valid, 2], 1.0)


def test_relative_path_removes_a_constant_bias():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 600.0, 1.0)
    ref = np.column_stack([t * 1.5, 10 * np.sin(t / 50), np.zeros_like(t)])
    gps = ref + np.array([4.0, -3.0, 7.0])
    path = m.relative_path(t, ref, t, gps, sigma_s=60.0)
    np.testing.assert_allclose(path.pos_enu_m, gps, atol=1e-9)
    # raw GPS has zero relative error; an estimate carrying the bias too
    gps_rel = m.relative_errors(t, gps, path)
    assert m.cep95_m(gps_rel.err_enu_m[gps_rel.valid]) == pytest.approx(0.0, abs=1e-9)
    # the reference itself is off the relative path by exactly the bias (5 m)
    ref_rel = m.relative_errors(t, ref, path)
    np.testing.assert_allclose(ref_rel.horizontal_m, 5.0, atol=1e-9)
    # white GPS noise is (almost all) kept as relative error
    noisy = gps + np.column_stack([rng.normal(0, 1.0, (t.size, 2)), np.zeros(t.size)])
    path2 = m.relative_path(t, ref, t, noisy, sigma_s=60.0)
    rel = m.relative_errors(t, noisy, path2)
    assert 2.0 < m.cep95_m(rel.err_enu_m[rel.valid]) < 3.0  # ~2.45 m for unit sigma


def test_relative_path_sigma_separates_slow_from_fast():
    t = np.arange(0.0, 3000.0, 1.0)
    ref = np.zeros((t.size, 3))
    slow = 5.0 * np.sin(2 * np.pi * t / 2000.0)  # period 2000 s, far slower than sigma
    fast = 1.0 * np.sin(2 * np.pi * t / 20.0)  # period 20 s, far faster
    gps = np.column_stack([slow + fast, np.zeros_like(t), np.zeros_like(t)])
    path = m.relative_path(t, ref, t, gps, sigma_s=30.0)
    inner = slice(200, -200)
    np.testing.assert_allclose(path.pos_enu_m[inner, 0], slow[inner], atol=0.1)
    # a long sigma keeps less of the slow wander in the path
    path_long = m.relative_path(t, ref, t, gps, sigma_s=300.0)
    assert np.max(np.abs(path_long.pos_enu_m[inner, 0] - slow[inner])) > 0.5
    with pytest.raises(ValueError):
        m.gaussian_smooth(t, slow, 0.0)


def test_gaussian_smooth_handles_gaps_and_keeps_constants():
    t = np.concatenate([np.arange(0.0, 100.0), np.arange(160.0, 300.0)])
    v = np.full(t.size, 2.5)
    v[5] = np.nan
    out = m.gaussian_smooth(t, v, 20.0)
    np.testing.assert_allclose(out, 2.5, atol=1e-9)


def test_relative_path_does_not_bridge_a_gps_outage_with_interpolation():
    t = np.arange(0.0, 200.0, 1.0)
    ref = np.zeros((t.size, 3))
    keep = (t < 80) | (t > 140)
    gps = np.column_stack([np.where(t < 100, 1.0, 3.0), np.zeros(t.size), np.zeros(t.size)])
    path = m.relative_path(t, ref, t[keep], gps[keep], sigma_s=5.0)
    assert np.all(np.isnan(path.gps_error_enu_m[(t > 80) & (t < 140), 0]))
    # far from both edges no GPS error sample is within 4 sigma: undefined there
    assert np.isnan(path.pos_enu_m[110, 0])
    assert path.pos_enu_m[50, 0] == pytest.approx(1.0)


def test_pass_to_pass_of_a_linear_drift():
    t = np.arange(0.0, 2000.0, 1.0)
    err = np.column_stack([0.001 * t, np.zeros_like(t)])  # 1 mm/s drift
    assert m.pass_to_pass_m(t, err) == pytest.approx(0.9)
    assert np.isnan(m.pass_to_pass_m(t[:800], err[:800]))


def test_velocity_and_heading_errors():
    t = np.arange(0.0, 50.0, 0.5)
    ref = np.column_stack([2.0 * t, np.zeros_like(t)])
    vel, valid = m.reference_velocity(t, ref)
    assert valid.all()
    np.testing.assert_allclose(vel, [[2.0, 0.0]] * t.size)
    est_vel = np.column_stack([np.full(t.size, 2.0), np.full(t.size, 0.3)])
    ve = m.velocity_errors_mps(t, est_vel, t, vel)
    np.testing.assert_allclose(ve, 0.3)
    # heading across the +-pi seam: 3.1 vs -3.1 is 0.083 rad, not 6.2
    he = m.heading_errors_rad(t, np.full(t.size, 3.1), t, np.full(t.size, -3.1))
    np.testing.assert_allclose(he, 3.1 - (2 * np.pi - 3.1), atol=1e-12)


def test_relative_altitude_and_score_improvements():
    t = np.arange(0.0, 400.0, 1.0)
    ref = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    gps = ref + np.column_stack([np.zeros(t.size), 2.0 * np.sin(t / 3.0), 5.0 + np.sin(t)])
    path = m.relative_path(t, ref, t, gps, sigma_s=120.0)
    alt = m.relative_altitude_errors_m(t, ref + [0, 0, 5.0], path)
    assert m.quantile95_abs(alt) < 0.2  # the 5 m altitude bias is in the path
    est = m.EstimatorScore("ekf", m.ErrorStats.of(np.full(10, 1.0)),
                           m.ErrorStats.of(np.full(10, 0.5)))
    gps_s = m.EstimatorScore("gps", m.ErrorStats.of(np.full(10, 2.0)),
                             m.ErrorStats.of(np.full(10, 1.0)))
    out = m.with_improvements(est, gps_s, {120.0: 0.5}, {120.0: 1.0})
    assert out.abs_improvement_pct == pytest.approx(75.0)
    assert out.rel_improvement_pct == pytest.approx(75.0)
    assert out.rel_improvement_by_sigma == ((120.0, 75.0),)
    assert m.with_improvements(gps_s, gps_s).abs_improvement_pct is None


def test_gaussian_smooth_matches_the_direct_weighted_mean():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 500.0, 700))
    v = np.sin(t / 15.0) + 0.3 * rng.normal(size=t.size)
    sigma = 20.0
    w = np.exp(-0.5 * ((t[:, None] - t[None, :]) / sigma) ** 2)
    w[np.abs(t[:, None] - t[None, :]) > 4 * sigma] = 0.0
    direct = (w @ v) / w.sum(axis=1)
    np.testing.assert_allclose(m.gaussian_smooth(t, v, sigma), direct, atol=2e-3)
