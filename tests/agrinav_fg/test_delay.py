"""The GPS course delay re-fit against a heading track (agrinav_fg.delay) and its use in the
online smoother."""

from __future__ import annotations

import numpy as np
import pytest

from agrinav.backend import StreamSetup
from agrinav.sim import simulate
from agrinav_fg import FgConfig, FgStreaming
from agrinav_fg.delay import fit_course_delay


def _turning_track(delay_s: float, seed: int = 0, turn: bool = True):
    """Heading track at 1 Hz with a 180 deg turn between 40 s and 65 s, and courses that
    describe the heading ``delay_s`` earlier, with 2 deg noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 120.0, 1.0)
    rate = np.where((t >= 40.0) & (t < 65.0), np.pi / 25.0, 0.0) if turn else np.zeros_like(t)
    psi = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]))])
    t_fine = np.arange(0.0, 120.0, 0.01)
    psi_f = np.interp(t_fine, t, psi)
    rep = t[5:]
    course = np.interp(rep - delay_s, t_fine, psi_f) + rng.normal(0, np.deg2rad(2.0), rep.size)
    return rep, course, np.full(rep.size, 2.0), t, psi, rate


def test_delay_fit_recovers_the_true_delay_through_a_turn():
    rep, course, speed, t, psi, rate = _turning_track(2.0, seed=1)
    cand = 1.6 + np.arange(-1.0, 1.0001, 0.05)  # the stream says 1.6 s, the truth is 2.0 s
    fit = fit_course_delay(rep, course, speed, t, psi, rate, 0.0, cand)
    assert fit is not None and fit.pinned
    assert fit.delay_s == pytest.approx(2.0, abs=0.1)
    assert fit.rms_rad == pytest.approx(np.deg2rad(2.0), rel=0.3)


def test_delay_fit_is_not_pinned_on_a_straight_drive():
    rep, course, speed, t, psi, rate = _turning_track(2.0, seed=2, turn=False)
    fit = fit_course_delay(rep, course, speed, t, psi, rate, 0.0,
                           1.6 + np.arange(-1.0, 1.0001, 0.05))
    assert fit is not None and not fit.pinned


def test_delay_fit_needs_courses_inside_the_track():
    rep, course, speed, t, psi, rate = _turning_track(2.0)
    assert fit_course_delay(rep[:5], course[:5], speed[:5], t, psi, rate, 0.0,
                            np.array([1.5, 2.0])) is None


def test_delay_fit_ignores_a_constant_heading_offset_and_a_steady_circle():
    rep, course, speed, t, psi, rate = _turning_track(2.0, seed=3)
    cand = 2.0 + np.arange(-1.0, 1.0001, 0.05)
    fit = fit_course_delay(rep, course, speed, t, psi + np.deg2rad(3.0), rate, 0.0, cand)
    assert fit is not None and fit.pinned and fit.delay_s == pytest.approx(2.0, abs=0.1)
    # a steady circle: a delay is a heading offset, nothing to pin
    t_c = np.arange(0.0, 100.0, 1.0)
    psi_c = 0.05 * t_c
    rng = np.random.default_rng(5)
    course_c = psi_c[5:] - 0.05 * 2.0 + rng.normal(0, np.deg2rad(2.0), t_c.size - 5)
    fit_c = fit_course_delay(t_c[5:], course_c, np.full(t_c.size - 5, 2.0), t_c, psi_c,
                             np.full(t_c.size, 0.05), 0.0, cand)
    assert fit_c is not None and not fit_c.pinned


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore")
def test_online_smoother_refits_the_front_ends_delay_on_a_simulated_drive():
    # around-field, seed 3: the front end's fit of the delay on this short drive is 1.66 s
    # (the receiver's true 2.0 s); one headland turn pins the smoother's re-fit
    from agrinav.pipeline import prepare_stream
    from agrinav.runformat import ReadReport, Run

    sim = simulate("around-field", 180.0, seed=3)
    run = Run("af.mcap", sim.vehicle, dict(sim.topics), sim.metadata, ReadReport())
    stream = prepare_stream(run).stream
    truth = float(sim.truth.gps_course_delay_s)
    given = float(np.atleast_1d(stream.gps_vel.delay_s)[0])
    assert abs(given - truth) > 0.25  # the case this guards
    eng = FgStreaming(StreamSetup.of(stream))
    for rec in stream.records():
        eng.push(rec)
    assert eng.delay_fit is not None and eng.delay_fit.pinned
    assert eng.delay_fit.delay_s == pytest.approx(truth, abs=0.12)
    assert eng.counts["GPS course delay re-fitted from the heading track"] >= 1
    off = FgStreaming(StreamSetup.of(stream), config=FgConfig(delay_refit=False))
    for rec in stream.records():
        off.push(rec)
    assert off.delay_fit is None
    # the run report names the re-fitted delay
    from agrinav_fg import FgBackend

    be = FgBackend()
    be.run(stream)
    assert be.report.course_delay_s == pytest.approx(eng.delay_fit.delay_s)
    assert any("re-fitted" in line for line in be.report.lines())


def test_delay_fit_pins_zero_at_the_grids_lower_edge():
    # a receiver without delay: 0 s is the physical bound (none reports the future), so
    # the rise on its one side decides; an edge that is not 0 s still cannot be pinned
    for truth in (0.0, 0.2):  # 0.2: within 0.3 s of the edge (an IMU clock 0.2 s off)
        rep, course, speed, t, psi, rate = _turning_track(truth, seed=4)
        fit = fit_course_delay(rep, course, speed, t, psi, rate, 0.0,
                               np.arange(0.0, 3.0001, 0.05))
        assert fit is not None and fit.pinned and fit.delay_s == pytest.approx(truth, abs=0.1)
    rep, course, speed, t, psi, rate = _turning_track(1.0, seed=4)
    fit = fit_course_delay(rep, course, speed, t, psi, rate, 0.0, np.arange(1.0, 3.0001, 0.05))
    assert fit is not None and not fit.pinned


def _track_with_tracker(tracker, rep, course, speed, t, heading, rate, gyro_turn, given_s):
    from agrinav.stream import GpsVelocityRecord

    kh = 0
    rec = None
    for tr, c, v in zip(rep, course, speed, strict=True):
        while kh < t.size and t[kh] <= tr:
            tracker.note_heading(float(t[kh]), float(heading[kh]), float(rate[kh]),
                                 float(gyro_turn[kh]))
            kh += 1
        rec = GpsVelocityRecord(float(tr), float(v), float(c),
                                v * np.array([np.cos(c), np.sin(c)]), given_s)
        tracker.note_course(rec, forward=True)
    return rec


def test_tracker_finds_no_delay_where_the_stream_names_two_seconds():
    # the stream names the HI-204E (2 s) for a receiver with none (field-stress): the
    # re-fit searched 2 +- 1 s and kept 2 s; it now searches from 0 s
    from agrinav_fg.delay import DelayTracker

    rep, course, speed, t, psi, rate = _turning_track(0.0, seed=5)
    tracker = DelayTracker(FgConfig(), antenna_x_m=0.0)
    rec = _track_with_tracker(tracker, rep, course, speed, t, psi, rate,
                              np.full(t.size, np.nan), 2.0)
    assert tracker.delay_s == pytest.approx(0.0, abs=0.1)
    assert tracker.delay_of(rec) == tracker.delay_s


def test_tracker_fits_against_the_gyro_turn_not_the_pulled_heading():
    # the smoother's heading is pulled by the courses placed at the delay in use (2 s):
    # half-way to the heading 2 s later; a fit against it finds about 1 s, against the
    # gyro's turns the true 0 s
    from agrinav_fg.delay import DelayTracker

    rep, course, speed, t, psi, rate = _turning_track(0.0, seed=6)
    pulled = 0.5 * psi + 0.5 * np.interp(t + 2.0, t, psi)
    turns = np.concatenate([[np.nan], np.diff(psi)])
    fits = {}
    for name, gyro in (("gyro", turns), ("heading", np.full(t.size, np.nan))):
        tracker = DelayTracker(FgConfig(), antenna_x_m=0.0)
        _track_with_tracker(tracker, rep, course, speed, t, pulled, rate, gyro, 2.0)
        fits[name] = tracker.delay_s
    assert fits["gyro"] == pytest.approx(0.0, abs=0.1)
    assert fits["heading"] is None or fits["heading"] > 0.5
