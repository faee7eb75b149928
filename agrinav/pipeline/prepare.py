"""The one policy that turns a run into the stream the back ends consume.

Every command that estimates a whole run (``agrinav run``, ``agrinav compare``, the suite,
``agrinav demo``, the benchmarks) calls :func:`prepare_stream`, so that the same run and the
same back end give the same track everywhere:

1. the calibration is the one given, else the run's stored one
   (:func:`agrinav.preprocess.build.calibration_from_metadata`);
2. when the run has a magnetometer and neither holds a magnetometer calibration, the
   magnetometer is calibrated on the run itself (paper Section III.A: the procedure is an
   arbitrary drive), and left out with a note if that fails;
3. a course delay fitted on the run is kept only when the drive pins it
   (:func:`delay_is_pinned`), else the receiver model's delay is used;
4. :func:`agrinav.preprocess.build_stream` with that calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agrinav.calibration.runs import magnetometer_from_run
from agrinav.config import Calibration, ReceiverModel, load_receiver
from agrinav.errors import AgrinavError, InputError
from agrinav.preprocess import PreprocessSettings, build_stream
from agrinav.preprocess.build import BuildMemo, calibration_from_metadata
from agrinav.runformat import Run
from agrinav.stream import MeasurementStream

__all__ = ["DELAY_PIN_RISE", "DELAY_PIN_WINDOW_S", "PreparedStream", "StreamSettings",
           "delay_is_pinned", "prepare_stream", "receiver_delay_s"]

DELAY_PIN_WINDOW_S = 0.25
"""A run-fitted course delay is trusted when the heading residual rises by more than
``DELAY_PIN_RISE`` within this distance of the best delay on both sides, s."""
DELAY_PIN_RISE = 0.01
"""Relative rise of the heading residual RMS that pins the delay (1 %)."""


@dataclass(frozen=True)
class StreamSettings:
    """How a run is turned into a stream (the user's choices; the policy does the rest).

    Attributes:
        calibration: magnetometer / mounting calibration (None: the run's stored one, else
            the magnetometer is calibrated on the run itself).
        crs: the global frame, any projected CRS (None: the UTM zone of the first fix).
        receiver: the cheap receiver's model (None: the run's ``vehicle.receiver``).
        preprocess: preprocessing constants (None: :class:`PreprocessSettings` defaults).
    """

    calibration: Calibration | None = None
    crs: str | None = None
    receiver: ReceiverModel | None = None
    preprocess: PreprocessSettings | None = None


@dataclass(frozen=True)
class PreparedStream:
    """A run's measurement stream and what the policy did to make it.

    Attributes:
        stream: what every back end consumes.
        notes: plain-language notes of the policy's choices (self-calibration, delay).
    """

    stream: MeasurementStream
    notes: tuple[str, ...] = ()

    def lines(self) -> tuple[str, ...]:
        """The policy's notes followed by the preprocessing report's lines."""
        return self.notes + tuple(self.stream.report.lines())


def prepare_stream(run: Run, settings: StreamSettings | None = None) -> PreparedStream:
    """The run's measurement stream under the shared policy (module docstring).

    Args:
        run: the loaded run (:func:`agrinav.runformat.read_run`).
        settings: the user's choices (None: all defaults).

    Raises:
        InputError: the run has no ``/gps/fix`` (every back end needs the cheap receiver's
            fixes) or no usable fix; an unknown CRS.
        ConfigError: the receiver model or a stored calibration cannot be read.
    """
    s = settings or StreamSettings()
    if run.get("/gps/fix") is None:
        raise InputError(f"{run.path}: run has no /gps/fix messages (every back end needs the "
                         "cheap receiver's fixes)")
    calibration = s.calibration if s.calibration is not None else calibration_from_metadata(run)

    # the self-calibration's build leaves its IMU block to the final build (BuildMemo)
    memo = BuildMemo()

    def build(cal: Calibration | None) -> MeasurementStream:
        return build_stream(run, crs=s.crs, calibration=cal, receiver=s.receiver,
                            settings=s.preprocess, memo=memo)

    imu = run.get("/imu")
    has_mag = imu is not None and imu.has("mag")
    if not has_mag or (calibration is not None and calibration.magnetometer is not None):
        return PreparedStream(build(calibration))
    try:
        fit = magnetometer_from_run(run, calibration, memo=memo)
    except AgrinavError as exc:
        return PreparedStream(build(calibration), (
            f"the run has a magnetometer but no calibration, and calibrating it on the run "
            f"failed ({exc}): the magnetometer heading is not used",))
    mag_cal = fit.calibration
    delay_note = f"fitted GPS course delay {mag_cal.course_delay_s:.2f} s"
    if not delay_is_pinned(fit.delays_s, fit.delay_rms_rad, mag_cal.course_delay_s):
        model_delay = receiver_delay_s(run, s.receiver)
        if model_delay is not None:
            delay_note = (f"the fitted GPS course delay {mag_cal.course_delay_s:.2f} s is not "
                          f"pinned by this drive (the residual is flat within "
                          f"+-{DELAY_PIN_WINDOW_S:g} s), the receiver model's "
                          f"{model_delay:.2f} s is used")
            mag_cal = replace(mag_cal, course_delay_s=model_delay)
    mounting = calibration.mounting if calibration is not None else None
    stream = build(Calibration(magnetometer=mag_cal, mounting=mounting))
    return PreparedStream(stream, (
        "the magnetometer had no calibration: it was calibrated on this run itself "
        f"(paper Section III.A; {delay_note}, heading residual "
        f"{np.rad2deg(mag_cal.residual_rms_rad):.1f} deg RMS)",))


def delay_is_pinned(delays_s: np.ndarray, rms_rad: np.ndarray, best_s: float) -> bool:
    """Whether a delay scan (delays s, residual RMS rad) pins its best delay ``best_s``:
    the residual at ``best_s -+ DELAY_PIN_WINDOW_S`` exceeds its minimum by more than
    ``DELAY_PIN_RISE`` on both sides. A straight drive (the road) leaves the residual
    nearly flat: the course delay only shows in turns, and a fit there is mostly noise."""
    d = np.asarray(delays_s, dtype=float)
    r = np.asarray(rms_rad, dtype=float)
    ok = np.isfinite(r)
    if ok.sum() < 3:
        return False
    d, r = d[ok], r[ok]
    lo, hi = best_s - DELAY_PIN_WINDOW_S, best_s + DELAY_PIN_WINDOW_S
    if lo < d[0] or hi > d[-1]:
        return False
    limit = (1.0 + DELAY_PIN_RISE) * float(r.min())
    return bool(np.interp(lo, d, r) > limit and np.interp(hi, d, r) > limit)


def receiver_delay_s(run: Run, receiver: ReceiverModel | None = None) -> float | None:
    """The course delay (s) of ``receiver``, else of the run's receiver model; None if that
    cannot be loaded."""
    if receiver is not None:
        return float(receiver.course_delay_s)
    try:
        return float(load_receiver(run.vehicle.receiver).course_delay_s)
    except AgrinavError:
        return None
