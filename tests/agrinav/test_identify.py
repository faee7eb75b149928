"""GPS error model identification (paper Section II.B): subspace identification recovers
the simulator's model; the command runs on MCAP and real NMEA and rejects bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agrinav.cli import main
from agrinav.config import AxisNoiseModel, ReceiverModel, load_receiver
from agrinav.errors import EstimationError, InputError
from agrinav.identify import (
    _van_loan_matrix,
    identify_axis,
    identify_receiver,
    model_autocovariance,
    model_psd,
    resample_uniform,
    subspace_identify,
    time_constants,
)
from agrinav.sim.gps_error import colored_error

WHITE_SIGMA_M = 0.3


@pytest.fixture(scope="module")
def haicom() -> ReceiverModel:
    return load_receiver("haicom-hi204e")


@pytest.fixture(scope="module")
def sixteen_hours(haicom: ReceiverModel):
    """16 h of 1 Hz East error from the simulator's generator plus white noise."""
    rng = np.random.default_rng(20240616)
    t = np.arange(16 * 3600, dtype=float)
    e, _ = colored_error(haicom.x, t, rng)
    return t, e + WHITE_SIGMA_M * rng.standard_normal(t.size)


@pytest.fixture(scope="module")
def identified(sixteen_hours):
    _, e = sixteen_hours
    return identify_axis([e], order=3)


def test_recovers_normalized_autocovariance(haicom, identified):
    # Sign-invariant shape of the impulse response: the normalized output autocovariance
    # (C e^{A tau} P C^T / var) over 0..300 s, within 0.07 everywhere.
    lags = np.arange(0.0, 301.0)
    a = model_autocovariance(haicom.x, lags, WHITE_SIGMA_M)
    b = model_autocovariance(identified.model, lags, identified.white_sigma_m)
    assert np.max(np.abs(a / a[0] - b / b[0])) < 0.07
    # and the variance itself within 10 %
    assert b[0] == pytest.approx(a[0], rel=0.10)


def test_recovers_spectrum_and_poles(haicom, identified):
    # PSD of the identified model vs the simulator's within 1.5 dB over 1e-3..0.2 Hz.
    f = np.logspace(-3, np.log10(0.2), 40)
    pa = model_psd(haicom.x, f) + WHITE_SIGMA_M ** 2
    pb = model_psd(identified.model, f) + identified.white_sigma_m ** 2
    assert np.max(np.abs(10 * np.log10(pb / pa))) < 1.5
    # slowest pole ~64 s (within 15 %), oscillatory pair period ~37 s (within 5 %)
    (tau_a, _), (_, per_a) = time_constants(haicom.x)
    (tau_b, per_slow), (_, per_b) = time_constants(identified.model)
    assert not np.isfinite(per_slow)
    assert tau_b == pytest.approx(tau_a, rel=0.15)
    assert per_b == pytest.approx(per_a, rel=0.05)
    assert identified.white_sigma_m == pytest.approx(WHITE_SIGMA_M, rel=0.1)
    assert np.all(np.linalg.eigvals(identified.model.A).real < 0)


def test_continuous_model_reproduces_discrete_autocovariance(identified):
    # B is fitted so that the continuous model's sampled autocovariance equals the
    # identified discrete one at lags >= 1.
    d = identified.discrete.autocovariance(60)
    c = model_autocovariance(identified.model, np.arange(61.0), identified.white_sigma_m)
    assert np.max(np.abs(c - d)) < 1e-3 * d[0]


def test_van_loan_map_matches_config_discretize():
    rng = np.random.default_rng(3)
    a = np.array([[-0.1, 0.3], [-0.3, -0.05]])
    b = rng.standard_normal(2)
    _, qd = AxisNoiseModel(a, b, np.array([1.0, 0.0])).discretize(1.0)
    got = (_van_loan_matrix(a, 1.0) @ np.outer(b, b).reshape(-1)).reshape(2, 2)
    np.testing.assert_allclose(got, qd, rtol=1e-9, atol=1e-12)


def test_first_order_recovered_exactly_enough():
    # AR(1) at 1 Hz with pole 0.95 (tau = 19.5 s): order 1 finds it.
    rng = np.random.default_rng(7)
    w = rng.standard_normal(40000)
    from scipy.signal import lfilter

    y = lfilter([1.0], [1.0, -0.95], w)
    m = subspace_identify([y], order=1)
    assert m.A[0, 0] == pytest.approx(0.95, abs=0.01)


def test_resample_counts_and_cuts_gaps():
    t = np.concatenate([np.arange(0, 100.0), np.arange(103, 200.0), np.arange(300, 400.0)])
    v = np.sin(t / 10.0)
    s = resample_uniform(t, v, dt_s=1.0, max_gap_s=5.0)
    assert s.outage_gaps == 1 and s.filled_gaps == 1
    assert [seg.size for seg in s.segments] == [200, 100]
    np.testing.assert_allclose(s.segments[0][101], np.interp(101.0, t, v))
    v[5] = np.nan  # counted, not silently dropped
    assert resample_uniform(t, v).nonfinite == 1


def test_identify_receiver_with_gaps_and_reference(haicom):
    rng = np.random.default_rng(11)
    t = np.arange(4 * 3600, dtype=float)
    ex, _ = colored_error(haicom.x, t, rng)
    ey, _ = colored_error(haicom.y, t, rng)
    pos = np.column_stack([ex + 500.0, ey - 200.0]) + 1.5  # bias 1.5 m per axis
    keep = (t < 3000) | (t > 3100)  # one outage
    res = identify_receiver(t[keep], pos[keep], order=3, reference_en_m=np.array([500.0,
                                                                                  -200.0]))
    assert res.outage_gaps == 1
    assert res.receiver.bias_sigma_m == pytest.approx(1.5, abs=0.6)
    obj = res.receiver.to_dict()
    back = ReceiverModel.from_dict(json.loads(json.dumps(obj)))
    np.testing.assert_allclose(back.x.A, res.x.model.A)
    assert "order 3" in res.summary() and "1 outage gaps" in res.summary()
    # the 95% radius is about the reference (bias included), as the paper measured it
    assert res.about_reference and "about the reference" in res.summary()
    err = pos[keep] - np.array([500.0, -200.0])
    assert res.cep95_m == pytest.approx(np.percentile(np.hypot(err[:, 0], err[:, 1]), 95),
                                        rel=0.02)


def test_too_short_for_order_is_a_clear_error():
    with pytest.raises(EstimationError, match="order 3"):
        subspace_identify([np.random.default_rng(0).standard_normal(8)], order=3)
    with pytest.raises(InputError):
        identify_receiver(np.arange(3.0), np.zeros((3, 2)))


def _stationary_run(tmp_path, haicom, hours: float = 1.0):
    from agrinav.frames import enu_to_geodetic
    from agrinav.runformat import Columns, write_run

    rng = np.random.default_rng(5)
    t = np.arange(hours * 3600, dtype=float)
    ex, _ = colored_error(haicom.x, t, rng)
    ey, _ = colored_error(haicom.y, t, rng)
    crs = "EPSG:32635"
    enu = np.column_stack([390000.0 + ex, 6700000.0 + ey, 30.0 + 0 * t])
    geo = enu_to_geodetic(enu, crs)
    t_ns = 1_700_000_000_000_000_000 + (t * 1e9).astype(np.int64)
    fix = Columns.from_arrays("/gps/fix", t_ns, latitude_deg=geo[:, 0],
                              longitude_deg=geo[:, 1], altitude_m=geo[:, 2],
                              hdop=np.full(t.size, 1.2), fix_quality=np.ones(t.size, int))
    path = tmp_path / "stationary.mcap"
    write_run(path, [fix], None, {})
    return path


def test_cli_on_mcap_run(tmp_path, haicom, capsys):
    run = _stationary_run(tmp_path, haicom)
    out = tmp_path / "rx.json"
    assert main(["identify", str(run), "-o", str(out), "--crs", "EPSG:32635"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("order 3") and "95% radius" in line
    rec = load_receiver(out)
    assert rec.x.order == 3
    assert np.all(np.linalg.eigvals(rec.x.A).real < 0)
    # the identified colored sigma is close to the simulator's over one hour
    assert rec.x.stationary_sigma_m() == pytest.approx(haicom.x.stationary_sigma_m(), rel=0.5)


@pytest.mark.parametrize("name", ["et-332.log", "gpslim236.log"])
def test_cli_on_real_stationary_nmea(realdata, tmp_path, name, capsys):
    out = tmp_path / "real.json"
    rc = main(["identify", str(realdata / "nmea" / name), "-o", str(out), "--order", "1"])
    assert rc == 0
    rec = load_receiver(out)
    for ax in (rec.x, rec.y):
        assert np.all(np.isfinite(ax.A)) and np.all(np.isfinite(ax.B))
        assert np.all(np.linalg.eigvals(ax.A).real < 0)  # stable
    assert np.isfinite(rec.cep95_m) and rec.cep95_m < 50.0
    assert "order 1" in capsys.readouterr().out


def test_cli_bad_inputs(tmp_path, capsys):
    assert main(["identify", str(tmp_path / "missing.nmea"), "-o",
                 str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file" in err[0]
    junk = tmp_path / "junk.nmea"
    junk.write_text("hello\nworld\n")
    assert main(["identify", str(junk), "-o", str(tmp_path / "o.json")]) == 2
    assert "usable GPS fixes" in capsys.readouterr().err
    assert main(["identify", str(junk), "-o", str(tmp_path / "o.json"), "--order", "0"]) == 2
    assert not (tmp_path / "o.json").exists()
