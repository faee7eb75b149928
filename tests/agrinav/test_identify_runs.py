"""``agrinav identify`` on a run's own error against its reference: moving simulated and
real runs, the fix-reference time offset, and the refusal without a reference."""

from __future__ import annotations

import re

import numpy as np
import pytest

from agrinav.cli import main
from agrinav.config import load_receiver
from agrinav.identify import identify_receiver, time_constants
from agrinav.reference_error import (
    is_moving,
    reference_at,
    reference_error,
    reference_time_offset_s,
)
from agrinav.runformat import write_run
from agrinav.sim import simulate
from agrinav.sim.gps_error import colored_error


def _track(t: np.ndarray) -> np.ndarray:
    """A 20 m radius circle at 2 m/s, East/North/Up, m."""
    w = 2.0 / 20.0
    return np.column_stack([20 * np.cos(w * t), 20 * np.sin(w * t), 0 * t])


def test_reference_at_bridges_short_gaps_only():
    tr = np.array([0.0, 1.0, 2.0, 5.0, 6.0])
    r = np.column_stack([tr, 2 * tr])
    ok, v = reference_at(np.array([-0.5, 0.5, 1.5, 3.0, 5.5, 7.0]), tr, r, max_gap_s=2.0)
    assert ok.tolist() == [False, True, True, False, True, False]
    np.testing.assert_allclose(v[:, 1], [1.0, 3.0, 11.0])


def test_time_offset_between_fixes_and_reference_is_found():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 300.0, 0.1)
    fixes = _track(t) + 0.3 * rng.standard_normal((t.size, 3))
    t_ref = np.arange(0.0, 300.0, 0.5)
    ref = _track(t_ref)
    # the reference's stamps are 0.8 s late: the fix at t is the reference stamped t + 0.8
    off, rms0, rms1 = reference_time_offset_s(t, fixes[:, :2], t_ref + 0.8, ref[:, :2])
    assert off == pytest.approx(0.8, abs=0.03)
    assert rms0 > 3 * rms1  # 1.6 m along track at 2 m/s against 0.3 m noise
    err = reference_error(t, fixes, t_ref + 0.8, ref)
    assert err.moving and err.applied_offset_s == 0.0  # reported, not applied
    assert err.fix_interval_s == pytest.approx(0.1)
    fitted = reference_error(t, fixes, t_ref + 0.8, ref, offset_s=None)
    assert fitted.applied_offset_s == pytest.approx(0.8, abs=0.03)
    assert np.std(fitted.error_enu_m[:, 0]) == pytest.approx(0.3, rel=0.15)


def test_is_moving():
    rng = np.random.default_rng(1)
    still = 2.0 * rng.standard_normal((600, 2))
    assert not is_moving(still) and not is_moving(still, np.full(600, 0.05))
    t = np.arange(60.0)
    assert is_moving(np.column_stack([2.0 * t, 0.0 * t]))  # 120 m along a line
    assert not is_moving(_track(t)[:, :2])  # a 20 m circle is within a wander's spread...
    assert is_moving(_track(t)[:, :2], np.full(60, 2.0))  # ...its speed says it moves
    assert is_moving(still, np.full(600, 1.2))  # walking slowly on the spot's scale


def _gnss_only(tmp_path, sim, name: str, with_reference: bool = True):
    topics = ["/gps/fix", "/gps/velocity"] + (["/reference/fix"] if with_reference else [])
    path = tmp_path / f"{name}.mcap"
    write_run(path, [sim.topics[k] for k in topics], sim.vehicle, {})
    return path


def test_moving_run_without_reference_is_refused(tmp_path, capsys):
    run = _gnss_only(tmp_path, simulate("road", 120.0, seed=2), "road", with_reference=False)
    out = tmp_path / "rx.json"
    assert main(["identify", str(run), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no reference" in err[0] and "moves" in err[0]
    assert not out.exists()


def test_moving_nmea_log_is_refused(realdata, tmp_path, capsys):
    # about 80 s of walking with a Haicom HI-305N: no reference, so no model
    rc = main(["identify", str(realdata / "nmea" / "haicom-305N.log"), "-o",
               str(tmp_path / "w.json")])
    assert rc == 2 and "cannot be told from its motion" in capsys.readouterr().err


@pytest.mark.slow
def test_moving_simulated_run_recovers_the_receiver(tmp_path, capsys):
    # an hour of parallel passes with the generic receiver (first order, 1.5 m, 60 s):
    # the fixes minus the RTK reference at the antenna give back its colored part
    true = load_receiver("generic")
    run = _gnss_only(tmp_path, simulate("parallel-ii", 3600.0, seed=3, receiver="generic"),
                     "passes")
    out = tmp_path / "rx.json"
    assert main(["identify", str(run), "-o", str(out), "--order", "1"]) == 0
    line = capsys.readouterr().out
    assert line.startswith("moving run against its reference (3601 fixes at 1 Hz")
    off = re.search(r"best fix-reference time offset ([+-][0-9.]+) s", line)
    assert off is not None and abs(float(off.group(1))) < 0.3  # the simulator's clocks agree
    rec = load_receiver(out)
    for ax in (rec.x, rec.y):
        assert ax.stationary_sigma_m() == pytest.approx(true.x.stationary_sigma_m(), rel=0.25)
        (tau, _), = time_constants(ax)
        # one hour is 60 correlation times: the estimate's spread is about 20 %
        assert tau == pytest.approx(60.0, rel=0.4)
    assert rec.white_noise_sigma_m == pytest.approx(true.white_noise_sigma_m, rel=0.5)
    assert rec.course_delay_s == 0.0 and "generic's, not identified" in rec.note
    assert "moving" in rec.note
    # identified on the fixes as they move (no reference subtracted) it would be the
    # field's size, not metres
    assert rec.cep95_m < 8.0


def test_real_rover_receiver_against_its_reference(realdata, tmp_path, capsys):
    from compare.real_runs import import_canada_rover

    run = tmp_path / "rover.mcap"
    import_canada_rover(realdata / "canada-rover", run)
    out = tmp_path / "rover.json"
    assert main(["identify", str(run), "-o", str(out), "--order", "1"]) == 0
    line = capsys.readouterr().out
    assert line.startswith("moving run against its reference")
    assert "at 20.6 Hz" in line or "at 20.7 Hz" in line
    rec = load_receiver(out)
    for ax in (rec.x, rec.y):
        assert np.all(np.linalg.eigvals(ax.A).real < 0)
        # the README: about 1 m RMS horizontal with a slowly varying offset
        assert 0.2 < ax.stationary_sigma_m() < 2.0
    assert 0.5 < rec.cep95_m < 3.0


def test_what_is_not_identified_is_the_generic_receivers():
    # not the HI-204E's 2 s course delay: a capture does not show the delay at all
    rng = np.random.default_rng(4)
    t = np.arange(1800.0)
    generic = load_receiver("generic")
    e = np.column_stack([colored_error(generic.x, t, rng)[0], colored_error(generic.y, t, rng)[0]])
    res = identify_receiver(t, e + 0.3 * rng.standard_normal(e.shape), order=1)
    rec = res.receiver
    assert rec.course_delay_s == generic.course_delay_s == 0.0
    assert rec.white_decorrelation_s == generic.white_decorrelation_s
    assert rec.speed_sigma_mps == generic.speed_sigma_mps
    assert rec.bias_sigma_m == generic.bias_sigma_m  # no reference: not observable
    assert "generic's, not identified" in rec.note
