"""The runner: back ends through one interface, scored at the antenna, failures reported."""

from __future__ import annotations

import numpy as np
import pytest

from agrinav.errors import EstimationError, InputError
from agrinav.pipeline import GpsBaseline
from compare.runner import compare_stream, gps_outages
from compare.scoring_point import antenna_track


def test_gps_baseline_maps_back_onto_the_raw_fixes(drive):
    traj = GpsBaseline().run(drive.stream)
    g = drive.stream.gps_pos
    np.testing.assert_allclose(antenna_track(traj, drive.stream), g.pos_enu_m, atol=1e-9)
    # the lever arm really was removed: the origin is ~ |lever arm| horizontally away
    d = np.hypot(*(traj.pos_enu_m[:, :2] - g.pos_enu_m[:, :2]).T)
    assert np.all(d > 0.9) and np.all(d < 1.3)
    assert np.all(np.isfinite(traj.sigma_en_m))


def test_gps_baseline_without_fixes_fails_clearly(drive):
    from dataclasses import replace

    with pytest.raises(EstimationError, match="no GPS position"):
        GpsBaseline().run(replace(drive.stream, gps_pos=None))


def test_truth_scores_zero_and_gps_scores_its_error(fake_backends):
    d = fake_backends
    cmp = compare_stream(d.stream, d.reference, ["gps", "ekf", "fg"], "test", sigma_s=60.0)
    ekf, fg, gps = cmp.scores["ekf"], cmp.scores["fg"], cmp.scores["gps"]
    assert ekf.absolute.cep95_m < 1e-6
    assert fg.absolute.cep95_m == pytest.approx(0.5, abs=1e-6)
    err = d.stream.gps_pos.pos_enu_m[:, :2] - d.reference.pos_enu_m[:, :2]
    assert gps.absolute.cep95_m == pytest.approx(np.quantile(np.hypot(*err.T), 0.95))
    assert ekf.abs_improvement_pct == pytest.approx(100.0)
    assert gps.abs_improvement_pct is None
    # the truth sits off the relative path by the smoothed GPS error: a finite relative score
    assert 0.0 < ekf.relative.cep95_m < gps.absolute.cep95_m
    assert ekf.heading_95_deg < 1e-6 and ekf.velocity_95_mps < 1e-6
    assert [s for s, _ in ekf.rel_improvement_by_sigma] == [30.0, 60.0, 120.0, 300.0]
    assert all(r.ok for r in cmp.results) and cmp.sigma_s == 60.0


def test_a_failing_backend_is_reported_and_the_others_still_score(fake_backends):
    d = fake_backends
    cmp = compare_stream(d.stream, d.reference, ["ekf", "ekf-smooth"], "test")
    names = [r.name for r in cmp.results]
    assert names == ["gps", "ekf", "ekf-smooth"]  # gps is always scored
    bad = cmp.result("ekf-smooth")
    assert not bad.ok and bad.trajectory is None
    assert bad.error == "RuntimeError: matrix went singular at t=12.0 s"
    assert "ekf-smooth" not in cmp.scores and "ekf" in cmp.scores
    assert any("ekf-smooth" in n and "failed" in n for n in cmp.notes)


def test_no_reference_skips_scores_with_a_note(fake_backends):
    d = fake_backends
    cmp = compare_stream(d.stream, None, ["gps", "ekf"], "test")
    assert cmp.scores["ekf"].absolute is None and cmp.scores["gps"].absolute is None
    assert cmp.path is None and not cmp.series
    assert any("no RTK reference" in n for n in cmp.notes)
    assert cmp.result("ekf").ok and cmp.result("ekf").wall_s >= 0


def test_outage_detection_and_no_bridging(drive_maker, monkeypatch):
    d = drive_maker(outage=(100.0, 160.0))
    assert gps_outages(d.stream) == ((99.0, 161.0),)
    cmp = compare_stream(d.stream, d.reference, ["gps"], "test")
    ab = cmp.series["gps"].absolute
    inside = (ab.t_s > 99.0) & (ab.t_s < 161.0)
    assert not ab.valid[inside].any() and ab.valid[~inside].sum() > 200


def test_bad_options_are_input_errors(drive):
    with pytest.raises(InputError, match="unknown backend 'kalman'"):
        compare_stream(drive.stream, drive.reference, ["kalman"], "t")
    with pytest.raises(InputError, match="sigma"):
        compare_stream(drive.stream, drive.reference, ["gps"], "t", sigma_s=0.0)
