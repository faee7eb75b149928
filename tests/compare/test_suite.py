"""The scenario suite: aggregation over seeds, the paper side by side, plain verdicts."""

from __future__ import annotations

import json
import shutil

import pytest

from agrinav.errors import InputError
from compare import paper_suite as su
from compare.suite import Spread


def _spread(*v: float) -> Spread:
    return Spread.of(list(v))


def test_spread_and_drive_parsing():
    s = _spread(50.0, 60.0, 70.0)
    assert s.mean == pytest.approx(60.0) and s.std == pytest.approx(10.0) and s.n == 3
    assert s.text() == "60.0 ± 10.0"
    assert Spread.of([None, float("nan")]).text() == "–"
    assert su.parse_drives(["all"]) == su.DRIVES
    assert su.parse_drives(["road,random", "road"]) == ("road", "random")
    with pytest.raises(InputError, match="unknown scenario 'moon'"):
        su.parse_drives(["moon"])


def _drive(ekf_rel: list[float], fg_rel: list[float], sweep300: float | None = None
           ) -> su.DriveSummary:
    by_sigma = {"ekf": {300.0: _spread(sweep300)}} if sweep300 is not None else {}
    return su.DriveSummary(
        "parallel-ii", su.PAPER_TABLE_III["parallel-ii"],
        abs_pct={"ekf": _spread(40.0), "fg": _spread(50.0)},
        rel_pct={"ekf": _spread(*ekf_rel), "fg": _spread(*fg_rel)},
        abs_cep95_m={}, rel_cep95_m={}, by_sigma=by_sigma,
        heading_95_deg={"ekf": _spread(2.0), "fg": _spread(1.0)}, failures={})


def test_judge_accepts_within_ten_points_and_a_better_smoother():
    lines, short = su.judge(_drive([45.0], [60.0]), ("gps", "ekf", "fg"))
    assert not short  # 45 >= 53.5 - 10
    assert all("met" in x for x in lines)


def test_judge_says_plainly_where_and_why_it_falls_short():
    lines, short = su.judge(_drive([30.0], [20.0], sweep300=60.0), ("gps", "ekf", "fg"))
    assert short
    text = " ".join(lines)
    assert "falls short of the paper's 53.5 % by 23.5 pp" in text
    assert "at sigma 300 s its relative improvement is 60.0 %" in text
    assert "below ekf's" in text


def test_suite_writes_the_side_by_side_report(sim_run, tmp_path, monkeypatch):
    import agrinav.pipeline.registry as cb
    from agrinav.pipeline import GpsBaseline

    real = cb.batch_backend
    monkeypatch.setattr(cb, "batch_backend",
                        lambda name, lag_s=None: GpsBaseline() if name in ("ekf", "fg")
                        else real(name, lag_s))
    calls = []

    def fake_sim(drive, path, duration_s, seed):
        calls.append((drive, duration_s, seed))
        shutil.copyfile(sim_run, path)
        return path

    res = su.run_suite(("parallel-ii", su.OUTAGE_DRIVE), tmp_path, backends=("gps", "ekf", "fg"),
                       seeds=2, duration_s=120.0, quiet=True, figures=False, simulate=fake_sim)
    assert calls == [("parallel-ii", 120.0, 1000), ("parallel-ii", 120.0, 1001),
                     (su.OUTAGE_DRIVE, 120.0, 2000), (su.OUTAGE_DRIVE, 120.0, 2001)]
    doc = json.loads((tmp_path / "suite.json").read_text())
    p2 = doc["drives"]["parallel-ii"]
    assert p2["paper_rel_pct"] == 53.5
    # the stand-in EKF is raw GPS: 0 % improvement, short of the paper, said so
    assert p2["rel_improvement_pct"]["ekf"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert p2["rel_improvement_pct"]["ekf"]["n"] == 2
    assert p2["acceptance_met"] is False and doc["acceptance_met"] is False
    assert any("falls short" in v for v in p2["verdicts"])
    assert (tmp_path / "parallel-ii" / "metrics.json").is_file()
    assert (tmp_path / "parallel-ii" / "seed-1001" / "metrics.json").is_file()
    assert (tmp_path / su.OUTAGE_DRIVE / "report.html").is_file()
    page = (tmp_path / "report.html").read_text()
    assert "paper rel (%)" in page and "53.5" in page and "Acceptance is NOT met" in page
    assert "https://" not in page
    assert "SHORT" in res.summary_line()
