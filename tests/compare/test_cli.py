"""``agrinav compare`` and ``agrinav demo`` end to end on a short simulated run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agrinav.cli import main


def _assert_one_line_error(capsys, code: int, expect: str, rc: int) -> None:
    err = capsys.readouterr().err.strip()
    assert rc == code
    assert expect in err and len(err.splitlines()) == 1, err


def test_compare_a_run_writes_every_output(sim_run, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["compare", str(sim_run), "-o", str(out), "--backends", "gps", "ekf",
               "--sigma", "60", "--quiet"])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert "report" in line and str(out / "report.html") in line and "sigma 60 s" in line
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["relative_sigma_s"] == 60.0 and doc["run"] == "parallel-ii"
    assert doc["duration_s"] == pytest.approx(120.0, abs=1.5)
    ekf = doc["estimators"]["ekf"]
    assert ekf["status"] == "ok" and ekf["abs_cep95_m"] > 0 and ekf["realtime_factor"] > 1
    assert isinstance(ekf["rel_improvement_pct"], float)
    assert (out / "report.md").is_file() and (out / "estimates.mcap").is_file()
    # the simulated magnetometer comes uncalibrated: it is calibrated on the run, and said so
    assert any("calibrated on this run itself" in n for n in doc["notes"])
    assert "data:image/png;base64," in (out / "report.html").read_text()


def test_compare_without_reference_still_reports(sim_run_no_reference, tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["compare", str(sim_run_no_reference), "-o", str(out), "--backends", "gps",
               "--quiet"])
    assert rc == 0
    cap = capsys.readouterr()
    assert "no RTK reference" in cap.err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["has_reference"] is False
    assert doc["estimators"]["gps"]["abs_cep95_m"] is None
    assert (out / "report.html").is_file()


def test_bad_inputs_give_one_line_errors(sim_run, tmp_path, capsys):
    out = str(tmp_path / "x")
    _assert_one_line_error(capsys, 2, "no such file",
                    main(["compare", str(tmp_path / "nope.mcap"), "-o", out]))
    _assert_one_line_error(capsys, 2, "unknown backend 'kalman'",
                    main(["compare", str(sim_run), "-o", out, "--backends", "kalman"]))
    _assert_one_line_error(capsys, 2, "--sigma must be a positive",
                    main(["compare", str(sim_run), "-o", out, "--sigma", "-5"]))
    _assert_one_line_error(capsys, 2, "not both",
                    main(["compare", str(sim_run), "-o", out, "--scenarios", "all"]))
    _assert_one_line_error(capsys, 2, "unknown scenario 'moon'",
                    main(["compare", "-o", out, "--scenarios", "moon"]))
    _assert_one_line_error(capsys, 2, "give RUN.mcap or --scenarios", main(["compare", "-o", out]))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    _assert_one_line_error(capsys, 2, "not an MCAP file", main(["compare", str(junk), "-o", out]))
    _assert_one_line_error(capsys, 2, "--seeds must be at least 1",
                    main(["compare", "-o", out, "--scenarios", "road", "--seeds", "0"]))


def test_truncated_run_is_read_as_far_as_it_goes(sim_run, tmp_path, capsys):
    data = sim_run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rc = main(["compare", str(cut), "-o", str(tmp_path / "c"), "--backends", "gps",
               "--quiet", "--no-figures"])
    assert rc == 0
    doc = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert doc["duration_s"] < 110
    assert any("truncated" in n or "broke" in n or "chunk" in n for n in doc["notes"])


def test_demo_writes_the_report(sim_run, tmp_path, capsys, monkeypatch):
    import compare.commands.demo as demo

    monkeypatch.setattr(demo, "DEMO_RUN", sim_run)
    monkeypatch.setattr(demo.run_demo, "__defaults__", (sim_run, ("gps",), False))
    rc = main(["demo", "-o", str(tmp_path / "demo"), "--backends", "gps", "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out.strip()
    assert out.endswith(str(tmp_path / "demo" / "report.html"))
    assert (tmp_path / "demo" / "report.html").is_file()


def test_demo_without_the_bundled_run_says_how_to_make_it(tmp_path, capsys, monkeypatch):
    import compare.commands.demo as demo

    monkeypatch.setattr(demo.run_demo, "__defaults__",
                        (tmp_path / "missing.mcap", ("gps",), False))
    _assert_one_line_error(capsys, 2, "agrinav simulate parallel-ii",
                    main(["demo", "-o", str(tmp_path / "d")]))


def test_compare_scenarios_from_the_cli(sim_run, tmp_path, capsys, monkeypatch):
    import shutil

    import compare.paper_suite as su

    monkeypatch.setattr(su, "simulate_drive",
                        lambda drive, path, duration_s, seed: shutil.copyfile(sim_run, path))
    out = tmp_path / "suite"
    rc = main(["compare", "--scenarios", "road", "-o", str(out), "--seeds", "1",
               "--backends", "gps", "--duration", "120", "--no-figures", "--quiet"])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("suite: 1 drives x 1 seeds (120 s") and str(out) in line
    doc = json.loads((out / "suite.json").read_text())
    assert doc["drives"]["road"]["paper_rel_pct"] == 47.4
    assert "acceptance not judged" in line and doc["acceptance_met"] is False
    assert (out / "road" / "metrics.json").is_file()


def test_scenarios_exit_1_and_name_the_drive_when_acceptance_fails(tmp_path, capsys,
                                                                   monkeypatch):
    import compare.paper_suite as su

    def fake_suite(drives, out_dir, **kw):
        short = su.DriveSummary("road", (45.0, 47.4), {}, {}, {}, {}, {}, {}, {},
                                verdicts=("EKF relative improvement 20.0 % vs the paper's "
                                          "47.4 %: short by 17.4 pp", "context line"),
                                short=True)
        met = su.DriveSummary("random", (40.0, 42.0), {}, {}, {}, {}, {}, {}, {},
                              verdicts=("met",))
        return su.SuiteResult(Path(out_dir), (short, met), ("ekf",), 1, 60.0, 120.0,
                              Path(out_dir) / "report.html")

    monkeypatch.setattr(su, "run_suite", fake_suite)
    rc = main(["compare", "--scenarios", "road", "random", "-o", str(tmp_path / "s"),
               "--seeds", "1", "--backends", "ekf", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "acceptance NOT met: road: EKF relative improvement 20.0 %" in err
    assert "context line" not in err and "random" not in err
