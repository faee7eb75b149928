"""Single-run outputs: metrics.json shape, self-contained HTML, estimates MCAP."""

from __future__ import annotations

import json
import re

import numpy as np

from agrinav.runformat import read_run
from compare.report import metrics_dict, write_report
from compare.runner import compare_stream


def test_metrics_json_has_the_issue_shape(fake_backends, tmp_path):
    d = fake_backends
    cmp = compare_stream(d.stream, d.reference, ["gps", "ekf", "ekf-smooth"], "drive",
                         sigma_s=120.0)
    files = write_report(cmp, tmp_path / "out", figures=False)
    doc = json.loads(files.metrics_json.read_text())
    assert doc["run"] == "drive" and doc["relative_sigma_s"] == 120.0
    assert doc["duration_s"] > 290
    ekf = doc["estimators"]["ekf"]
    for k in ("abs_cep95_m", "rel_cep95_m", "abs_improvement_pct", "rel_improvement_pct",
              "wall_s", "realtime_factor", "pass_to_pass_m", "heading_95_deg"):
        assert k in ekf
    assert ekf["abs_improvement_pct"] > 99.0
    gps = doc["estimators"]["gps"]
    assert "abs_improvement_pct" not in gps and "rel_improvement_pct" not in gps
    assert gps["abs_cep95_m"] > 1.0
    bad = doc["estimators"]["ekf-smooth"]
    assert bad["status"] == "failed" and "singular" in bad["error"]
    assert bad["abs_cep95_m"] is None
    assert set(ekf["rel_improvement_pct_by_sigma"]) == {"30", "60", "120", "300"}


def test_report_html_is_self_contained(fake_backends, tmp_path):
    d = fake_backends
    cmp = compare_stream(d.stream, d.reference, ["gps", "ekf", "fg"], "drive")
    files = write_report(cmp, tmp_path)
    page = files.report_html.read_text()
    assert "http://" not in page.replace('"http://www.w3.org', "") and "https://" not in page
    assert not re.search(r'(src|href)="(?!data:)', page)
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(imgs) >= 6
    import base64

    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in imgs)
    assert "sigma <b>120 s</b>" in page
    md = files.report_md.read_text()
    assert "| ekf |" in md and "sigma" in md
    # the receiver model in use, near the top of both reports
    line = next(li for li in md.splitlines() if li.startswith("Receiver model"))
    assert md.index(line) < md.index("| ekf |")
    assert line == ("Receiver model **test**: colored sigma 2.26 / 2.26 m (East / North), "
                    "course delay 0.00 s, fix interval 1.000 s, rate factor 1.00 on the white "
                    "sigma (decorrelation 1 s).")
    assert "Receiver model <b>test</b>: colored sigma 2.26" in page


def test_estimates_mcap_holds_every_estimate(fake_backends, tmp_path):
    d = fake_backends
    cmp = compare_stream(d.stream, d.reference, ["gps", "ekf"], "drive")
    files = write_report(cmp, tmp_path, figures=False)
    run = read_run(files.estimates_mcap)
    assert run.report.total_skipped == 0
    fix = run["/estimate/ekf/fix"]
    state = run["/estimate/ekf/state"]
    assert len(fix) == len(d.truth) == len(state)
    np.testing.assert_allclose(state["pos_enu_m"], d.truth.pos_enu_m, atol=1e-4)
    assert len(run["/estimate/gps/fix"]) == len(d.stream.gps_pos)
    from agrinav.frames import geodetic_to_enu

    back = geodetic_to_enu(fix["latitude"], fix["longitude"], fix["altitude"], d.stream.crs)
    np.testing.assert_allclose(back[:, :2], d.truth.pos_enu_m[:, :2], atol=1e-3)
    # one DESIGN.md trajectory CSV per estimator
    from agrinav.trajectory_io import read_trajectory_csv

    assert sorted(p.name for p in files.trajectories_csv) == ["ekf.csv", "gps.csv"]
    csv = read_trajectory_csv(tmp_path / "ekf.csv", crs=d.stream.crs)
    np.testing.assert_allclose(csv.pos_enu_m[:, :2], d.truth.pos_enu_m[:, :2], atol=1e-3)
    header = (tmp_path / "ekf.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,lat_deg,lon_deg,alt_m,east_m,north_m,up_m")


def test_report_without_reference_is_still_written(fake_backends, tmp_path):
    d = fake_backends
    cmp = compare_stream(d.stream, None, ["gps", "ekf"], "drive")
    files = write_report(cmp, tmp_path)
    doc = json.loads(files.metrics_json.read_text())
    assert doc["has_reference"] is False
    assert doc["estimators"]["ekf"]["abs_cep95_m"] is None
    assert doc["estimators"]["ekf"]["status"] == "ok"
    assert any("no RTK reference" in n for n in doc["notes"])
    page = files.report_html.read_text()
    assert "no RTK reference" in page and "data:image/png;base64," in page
    assert metrics_dict(cmp)["estimators"]["gps"]["wall_s"] is not None


def test_an_outage_gets_its_zoomed_figure(drive_maker, fake_backends):
    from compare.plots import outage_zooms

    d = drive_maker(outage=(100.0, 160.0))
    cmp = compare_stream(d.stream, d.reference, ["gps"], "outage")
    zooms = outage_zooms(cmp)
    assert [c for c, _ in zooms] == ["outage 1: 99-161 s"]
    assert zooms[0][1][:4] == b"\x89PNG"
    assert compare_stream(fake_backends.stream, fake_backends.reference, ["gps"],
                          "none").outages_s == ()
