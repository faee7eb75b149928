"""The compiled kernels (agrinav_ekf.kernels) against the readable dense forms of the same
numbers: ``F P F^T + Q``, the segment predict (``SegmentModel.step``), and eq. (6)-(7)'s
speed update through ``h_forward_speed`` and the dense Joseph update (the forward-pass
tests in test_fastpath.py hold them node by node over whole runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrinav.config import load_receiver
from agrinav_ekf.kernels import predict_segment, rows_update, sandwich, speed_update
from agrinav_ekf.model import PSI, ColoredNoise, SegmentModel, StateLayout, h_forward_speed
from agrinav_ekf.update import chi2_gate, joseph_update, joseph_update_rows, nis_of


def _spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("n", [7, 13])
def test_sandwich_is_f_p_ft_plus_q(n):
    rng = np.random.default_rng(1)
    f = np.eye(n)
    f[0, 3] = f[1, 4] = f[2, 5] = 0.1
    f[:5, 6] = rng.normal(size=5)
    if n > 7:
        f[7:10, 7:10] = rng.normal(size=(3, 3))
    p, q = _spd(rng, n), np.diag(rng.uniform(0.1, 1.0, n))
    assert np.allclose(sandwich(f, p, q), f @ p @ f.T + q, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("wheel, radar", [(2.1, 2.05), (2.1, None), (None, 1.9),
                                          (2.1, 9.0)])
def test_speed_update_is_the_dense_joseph_update(wheel, radar):
    rng = np.random.default_rng(2)
    lay = StateLayout(None, bias=True)  # 11 states: the kernel is not tied to 13
    x = np.zeros(lay.n)
    x[3:6] = [1.5, 1.2, 0.05]
    x[6] = 0.7
    p = _spd(rng, lay.n) * 1e-2
    roll, pitch, vw, vr = 0.03, -0.02, 0.04, 0.01
    gate = chi2_gate(0.999, 3)
    xk, pk, ok_w, ok_r = speed_update(x, p, roll, pitch, wheel or 0.0, vw,
                                      wheel is not None, radar or 0.0, vr,
                                      radar is not None, gate)
    z, h = h_forward_speed(x, roll, pitch, lay)
    # each gated on its own, those that pass in one joint update (diagonal R)
    rows = []
    for v, var in ((wheel, vw), (radar, vr)):
        if v is not None:
            resid = np.array([v, 0.0, 0.0]) - z
            rows.append((resid, var, nis_of(p, resid, h, var * np.eye(3)) <= gate))
    assert [ok for _, _, ok in rows] == [o for o, v in ((ok_w, wheel), (ok_r, radar))
                                          if v is not None]
    used = [(r, v) for r, v, ok in rows if ok]
    assert radar != 9.0 or not ok_r  # a 7 m/s spike is gated out
    if not used:
        assert xk is x and pk is p
        return
    res = joseph_update(x, p, np.concatenate([r for r, _ in used]),
                        np.vstack([h] * len(used)),
                        np.diag(np.repeat([v for _, v in used], 3)), math.inf)
    assert np.allclose(xk, res.x, rtol=0, atol=1e-12)
    assert np.allclose(pk, res.p, rtol=1e-10, atol=1e-14)
    assert xk is not x and pk is not p  # new arrays: the caller's are not written


@pytest.mark.parametrize("colored", [True, False])
def test_predict_segment_is_the_segment_model_and_the_dense_sandwich(colored):
    rng = np.random.default_rng(3)
    lay = StateLayout(ColoredNoise.of(load_receiver("haicom-hi204e")) if colored else None)
    seg = SegmentModel(lay, np.full(3, 1e-4), np.full(3, 1e-3), 1e-5, False)
    x = rng.normal(size=lay.n)
    x[PSI] = 3.1  # the end heading wraps
    p = _spd(rng, lay.n) * 1e-2
    t_s, dpsi, dv, dp, add = 0.1, 0.2, [0.3, -0.1, 0.01], [0.02, 0.01, -0.003], 1e-6
    f0, q0, _ = seg.templates(t_s)
    xk, pk = predict_segment(x, p, f0, q0, t_s, dpsi, *dv, *dp, add)
    x_ref, f, q = seg.step(x, t_s, dpsi, dv, dp, True)
    e = np.zeros(lay.n)
    e[PSI] = 1.0
    assert np.array_equal(xk, x_ref)
    assert np.allclose(pk, f @ (p + add * np.outer(e, e)) @ f.T + q, rtol=1e-13, atol=1e-15)
    p_before = p.copy()
    predict_segment(x, p, f0, q0, t_s, dpsi, *dv, *dp, add)
    assert np.array_equal(p, p_before)  # the caller's covariance is not written


@pytest.mark.parametrize("m, c0, gate", [(1, 6, math.inf), (2, 3, math.inf), (3, 0, math.inf),
                                         (3, 0, 1e-6)])
def test_rows_update_is_joseph_update_rows(m, c0, gate):
    rng = np.random.default_rng(4)
    n = 13
    x, p = rng.normal(size=n), _spd(rng, n) * 1e-2
    w = 4 if c0 == 3 else (1 if c0 == 6 else 7)
    h = rng.normal(size=(m, w))
    resid, r_diag = rng.normal(size=m).tolist(), rng.uniform(0.1, 1.0, m).tolist()
    xk, pk, nis, ok = rows_update(x, p, np.array(resid), h, c0, np.array(r_diag), gate)
    xr, pr, nis_r = joseph_update_rows(x, p, resid, h, c0, r_diag, gate)
    assert nis == pytest.approx(nis_r, rel=1e-12)
    assert ok == (xr is not None)
    if ok:
        assert np.allclose(xk, xr, rtol=0, atol=1e-13)
        assert np.allclose(pk, pr, rtol=1e-12, atol=1e-15)
    else:
        assert xk is x and pk is p


def test_rows_update_refuses_a_non_positive_definite_s():
    x, p = np.zeros(7), np.zeros((7, 7))
    xk, pk, nis, ok = rows_update(x, p, np.array([1.0, 2.0]), np.eye(2), 0,
                                  np.array([-1.0, 1.0]), math.inf)
    assert not ok and math.isnan(nis) and xk is x and pk is p
