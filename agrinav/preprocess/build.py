"""``build_stream``: a whole run into one :class:`~agrinav.stream.MeasurementStream`, the
entry point of both back ends, ``agrinav run``, ``compare`` and the online mode.

The IMU path is causal throughout (the same recursions as :mod:`.streaming`), so the online
mode sees the numbers the batch path gives; see ``streaming.py`` for the few differences.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from agrinav.config import Calibration, ReceiverModel, VehicleConfig, load_receiver
from agrinav.errors import ConfigError, InputError
from agrinav.jsontext import JsonError, parse_json
from agrinav.preprocess.attitude import (
    AttitudeFilterDesign,
    estimate_roll_pitch,
    vehicle_acceleration_tractor,
)
from agrinav.preprocess.gps import first_fix_crs, gps_position_block, gps_velocity_block
from agrinav.preprocess.iir import lowpass1
from agrinav.preprocess.imu import (
    accel_level,
    backward_difference,
    case_to_tractor,
    mounting_rpy,
    specific_force_at_origin,
    tractor_roll_pitch_from_unit,
    yaw_rate,
)
from agrinav.preprocess.magnetometer import heading_block
from agrinav.preprocess.settings import PreprocessSettings, RollPitchSource
from agrinav.preprocess.speeds import hold_previous, radar_block, wheel_block
from agrinav.preprocess.standstill import (
    gyro_bias_causal,
    lagged_still_counts,
    standstill_mask,
)
from agrinav.preprocess.tally import Tally
from agrinav.runformat import Columns, Run
from agrinav.stream import (
    GpsVelocityBlock,
    HitchBlock,
    ImuBlock,
    MeasurementStream,
    SpeedBlock,
)

CALIBRATION_METADATA = "agrinav.calibration"
IMU = "imu"

TOPIC_FIX = "/gps/fix"
TOPIC_VEL = "/gps/velocity"
TOPIC_IMU = "/imu"
TOPIC_WHEEL = "/vehicle/wheel_speed"
TOPIC_RADAR = "/vehicle/radar_speed"
TOPIC_HITCH = "/vehicle/hitch_angle"

REQUIRED: dict[str, tuple[str, ...]] = {
    TOPIC_FIX: ("latitude_deg", "longitude_deg", "altitude_m"),
    TOPIC_VEL: ("speed_mps", "course_deg"),
    TOPIC_IMU: ("accel_mps2", "gyro_radps"),
    TOPIC_WHEEL: ("speed_mps",),
    TOPIC_RADAR: ("speed_mps",),
    TOPIC_HITCH: ("angle_rad",),
}
STREAM_TOPICS: tuple[str, ...] = tuple(REQUIRED)
"""Every topic :func:`build_stream` (and so :func:`agrinav.pipeline.prepare_stream`) reads:
a command that only estimates reads these alone (``read_run(path, STREAM_TOPICS)``)."""


def calibration_from_metadata(run: Run) -> Calibration | None:
    """The calibration the importer stored in the run (metadata ``agrinav.calibration``,
    ``{"json": ...}``), or None."""
    rec = run.metadata.get(CALIBRATION_METADATA)
    if not rec:
        return None
    where = f"{run.path} metadata {CALIBRATION_METADATA}"
    try:
        obj = parse_json(rec["json"])
    except (KeyError, TypeError, JsonError):
        raise ConfigError(f"{where}: expected a 'json' entry holding a JSON object") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{where}: expected a JSON object")
    return Calibration.from_dict(obj, where=where)


def clean_columns(cols: Columns | None, required: Sequence[str], tally: Tally
                  ) -> Columns | None:
    """Rows with finite required fields and strictly increasing time; the rest counted.

    The run reader already drops such rows; this guards runs assembled in memory."""
    if cols is None or len(cols) == 0:
        return None
    keep = np.ones(len(cols), dtype=bool)
    for k in required:
        if k not in cols.data:
            raise InputError(f"topic {cols.topic}: field '{k}' missing (expected in every "
                             f"message)")
        a = np.asarray(cols.data[k], dtype=float)
        fin = np.isfinite(a) if a.ndim == 1 else np.all(np.isfinite(a), axis=1)
        tally.add(cols.topic, f"skipped: '{k}' not finite", int(np.sum(keep & ~fin)))
        keep &= fin
    t = np.asarray(cols.t_ns, dtype=np.int64)
    idx = np.flatnonzero(keep)
    if idx.size > 1:
        running = np.maximum.accumulate(t[idx])
        ok = np.ones(idx.size, dtype=bool)
        ok[1:] = t[idx][1:] > running[:-1]
        tally.add(cols.topic, "skipped: time going backwards or duplicated",
                  int(np.sum(~ok)))
        idx = idx[ok]
    if idx.size == len(cols):
        return cols
    return cols.select(idx) if idx.size else None


@dataclass(frozen=True)
class HeldSpeed:
    """The tractor's forward speed at the IMU times, for the IMU path.

    Attributes:
        speed_mps: (N,) signed forward speed held at the sample times (causal: the latest
            sample strictly before), m/s.
        known: (N,) True once the source's first sample has arrived (before it the speed is
            taken as 0 and the tractor as moving).
        moving: (N,) the standstill sources say the tractor moves (or cannot say it stands
            still): the wheel speed or the valid radar at or above its threshold (each
            counts once it has reported), or without either, GPS.
        lag_s: how late the standstill verdict on a sample is known, s (the confirmation
            time, or for GPS its delay plus a margin).
        source: "radar", "wheel" or "gps" (of the speed).
        confirm_s: the standstill must last this long after a sample, s (0 for GPS, whose
            verdict already looks at the reports on both sides).
    """

    speed_mps: np.ndarray
    known: np.ndarray
    moving: np.ndarray
    lag_s: float
    source: str
    confirm_s: float = 0.0


def standstill_threshold_mps(source: str, s: PreprocessSettings,
                             receiver: ReceiverModel) -> float:
    """Standstill speed threshold (m/s) for a speed source: the settings' wheel and radar
    thresholds; for GPS speed over ground at least three times the receiver's speed noise
    (it never reads exactly zero)."""
    if source == "gps":
        return max(s.standstill_speed_mps, 3.0 * receiver.speed_sigma_mps)
    if source == "radar":
        return s.standstill_radar_mps
    return s.standstill_speed_mps


def gps_slow(t_s: np.ndarray, t_eff_s: np.ndarray, speed_mps: np.ndarray,
             threshold_mps: float) -> np.ndarray:
    """True where the GPS reports on both sides of each time (s) on the delay-corrected
    axis ``t_eff_s`` (s) are below ``threshold_mps`` (m/s)."""
    p = np.searchsorted(t_eff_s, t_s, side="right") - 1
    q = np.searchsorted(t_eff_s, t_s, side="left")
    m = t_eff_s.shape[0]
    slow = np.abs(speed_mps) < threshold_mps
    ok = (p >= 0) & (q < m)
    return ok & slow[np.clip(p, 0, m - 1)] & slow[np.clip(q, 0, m - 1)]


def forward_speed_at(t_s: np.ndarray, wheel: SpeedBlock | None, radar: SpeedBlock | None,
                     gps_vel: GpsVelocityBlock | None, s: PreprocessSettings,
                     receiver: ReceiverModel) -> HeldSpeed | None:
    """The tractor's forward speed at times ``t_s`` (s): the valid radar samples (ground
    speed, no wheel slip; signed from the wheel), else the wheel speed, else the GPS speed
    (unsigned, delayed); None with none. Standstill is judged from the tractor's sensors,
    each below its threshold (the wheel speed is exactly zero at rest, the radar reads its
    noise), else from GPS. See :class:`HeldSpeed`."""
    have_radar = radar is not None and bool(np.any(radar.valid))
    have_wheel = wheel is not None and len(wheel) > 0
    tractor: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if have_radar:
        assert radar is not None
        tractor["radar"] = (radar.t_s[radar.valid], radar.speed_mps[radar.valid])
    if have_wheel:
        assert wheel is not None
        tractor["wheel"] = (wheel.t_s, wheel.speed_mps)
    if tractor:
        name = "radar" if have_radar else "wheel"
        src = tractor[name]
    elif gps_vel is not None and len(gps_vel):
        src, name = (gps_vel.t_s, gps_vel.speed_mps), "gps"
    else:
        return None
    # strictly before: at equal times the IMU sample comes first (MeasurementStream.records)
    held = hold_previous(src[0], src[1], t_s, strict=True)
    known = t_s > src[0][0]
    if name == "gps":
        assert gps_vel is not None
        thr = standstill_threshold_mps(name, s, receiver)
        slow = gps_slow(t_s, src[0] - gps_vel.delay_s, src[1], thr)
        return HeldSpeed(held, known, ~known | ~slow,
                         gps_vel.delay_s + s.gps_standstill_margin_s, name)
    moving = np.zeros(t_s.shape[0], dtype=bool)
    for still_name, (st_t, st_v) in tractor.items():  # still only when both say so
        st_held = held if still_name == name else hold_previous(st_t, st_v, t_s, strict=True)
        thr = standstill_threshold_mps(still_name, s, receiver)
        moving |= (t_s <= st_t[0]) | (np.abs(st_held) >= thr)
    confirm = max(float(s.standstill_confirm_s), 0.0)
    return HeldSpeed(held, known, moving, confirm, name, confirm)


class _RecordingTally(Tally):
    """A tally that also keeps its calls in order, to be replayed on another tally."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, tuple[str, str, int]]] = []

    def add(self, sensor: str, reason: str, n: int = 1) -> None:
        self.calls.append(("add", (sensor, reason, int(n))))
        super().add(sensor, reason, n)

    def note(self, sensor: str, reason: str) -> None:
        self.calls.append(("note", (sensor, reason, 1)))
        super().note(sensor, reason)


def _same(a: object, b: object) -> bool:
    """Inputs equal value for value (arrays element by element, NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        if a is b:
            return True
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(
            a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@dataclass
class BuildMemo:
    """What one :func:`build_stream` of a run leaves for the next build of the same run:
    its IMU block with the block's inputs and the tally calls it made.

    :func:`agrinav.pipeline.prepare_stream` builds a run twice (once to self-calibrate the
    magnetometer, once with that calibration); the IMU block, most of a build's cost, has
    the same inputs both times unless its forward speed comes from the GPS course, whose
    delay the calibration changes. A build with equal inputs (compared value for value)
    takes the block and replays its tally calls, so the stream and its report are the ones
    a fresh build gives.
    """

    inputs: tuple = ()
    block: ImuBlock | None = None
    calls: list[tuple[str, tuple[str, str, int]]] = field(default_factory=list)

    def imu_block(self, tally: Tally, args: tuple, inputs: tuple) -> ImuBlock:
        """:func:`imu_block` of ``args`` (its positional arguments before the tally), whose
        values are ``inputs`` (the same, with any record of arrays as a tuple of them)."""
        if self.block is None or not _same(self.inputs, inputs):
            rec = _RecordingTally()
            self.block = imu_block(*args, rec)
            self.inputs, self.calls = inputs, rec.calls
        for kind, (sensor, reason, n) in self.calls:
            if kind == "add":
                tally.add(sensor, reason, n)
            else:
                tally.note(sensor, reason)
        return self.block


def imu_design_dt_s(t_s: np.ndarray) -> float:
    """The sample period the IMU filters are designed for: the median interval, s."""
    if t_s.shape[0] < 2:
        return 0.01
    return float(np.median(np.diff(t_s)))


def imu_block(t_s: np.ndarray, accel_case_mps2: np.ndarray, gyro_case_radps: np.ndarray,
              euler_case_rad: np.ndarray | None, mount_rpy_rad: np.ndarray,
              vehicle: VehicleConfig, speed: HeldSpeed | None, s: PreprocessSettings,
              tally: Tally, dt_design_s: float | None = None) -> ImuBlock:
    """The IMU block (paper Section V.C) over a whole run.

    Args:
        t_s: (N,) sample times, s.
        accel_case_mps2, gyro_case_radps: (N, 3) specific force (m/s^2) and rates (rad/s),
            IMU case axes.
        euler_case_rad: (N, 3) the unit's own roll, pitch, yaw (rad) or None; rows with NaN
            fall back to the attitude filter.
        mount_rpy_rad: (3,) case mounting (rad), :func:`.imu.mounting_rpy`.
        vehicle: lever arm of the IMU.
        speed: forward speed held at the sample times (:func:`forward_speed_at`) or None.
        dt_design_s: filter design period, s (default: the median interval).
    """
    dt = imu_design_dt_s(t_s) if dt_design_s is None else float(dt_design_s)
    f_t = case_to_tractor(accel_case_mps2, mount_rpy_rad)
    w_raw = case_to_tractor(gyro_case_radps, mount_rpy_rad)
    bias = np.zeros_like(w_raw)
    still = None
    # raw rates lightly smoothed: differentiated below, and the GPS standstill's rate check
    w_sr = lowpass1(s.gyro_tau_s, dt).run(w_raw)
    if speed is None:
        tally.note(IMU, "no speed sensor: gyro and accelerometer bias not removed")
    else:
        moving = speed.moving
        if speed.source == "gps":
            # a GPS speed below its noise is also a skid-steer vehicle turning on the spot
            # or a rover crawling over rocks: their rates are not the gyro's bias
            moving = moving | (np.linalg.norm(w_sr, axis=1) > s.gps_standstill_max_rate_radps)
        still = standstill_mask(t_s, moving, s, speed.confirm_s)
        if not np.any(still):
            tally.note(IMU, "no standstill: gyro and accelerometer bias not removed")
        counts = lagged_still_counts(t_s, still, speed.lag_s)
        bias = gyro_bias_causal(t_s, w_raw, still, int(round(s.standstill_min_s / dt)),
                                speed.lag_s, counts)
    w_t = w_raw - bias
    # light smoothing before differentiating; the raw rates are smoothed and differentiated
    # (the bias is constant, so its derivative is zero): the bias estimate switching on
    # at a standstill is a step that would put a spike of angular acceleration into the
    # lever-arm terms (2.6 m up on a cab roof) and so into the standstill accelerometer mean
    w_s = w_sr - bias
    w_dot = backward_difference(t_s, w_sr)
    f_o = specific_force_at_origin(f_t, w_s, w_dot, vehicle.imu_lever_arm_m)

    have_unit = np.zeros(t_s.shape[0], dtype=bool)
    if euler_case_rad is not None:
        have_unit = np.all(np.isfinite(euler_case_rad), axis=1)
        if s.roll_pitch_source is RollPitchSource.FILTER and speed is not None:
            # the filter compensates the vehicle's acceleration; the unit's angles only
            # before the first speed sample (RollPitchSource)
            if np.any(have_unit & speed.known):
                tally.note(IMU, "euler_rad present: roll/pitch from the attitude filter "
                                "(roll_pitch_source=filter)")
            have_unit &= ~speed.known
    roll = np.zeros(t_s.shape[0])
    pitch = np.zeros(t_s.shape[0])
    if np.any(have_unit):
        # only the rows that use it (with the filter's rule, a few before the first speed)
        rows = np.flatnonzero(have_unit)
        roll[rows], pitch[rows] = tractor_roll_pitch_from_unit(
            np.asarray(euler_case_rad, dtype=float)[rows], mount_rpy_rad)
    if not np.all(have_unit):
        if speed is None:
            tally.note(IMU, "no speed sensor: attitude filter without acceleration "
                            "compensation")
            v = np.zeros(t_s.shape[0])
        else:
            # 0 before the first speed sample, as the streaming path has nothing else
            v = lowpass1(s.speed_tau_s, dt).run(np.where(speed.known, speed.speed_mps, 0.0))
        v_dot = backward_difference(t_s, v)
        g_t = f_o - vehicle_acceleration_tractor(w_s, v, v_dot)
        r_f, p_f = estimate_roll_pitch(w_t, g_t, AttitudeFilterDesign.of(dt, s))
        roll = np.where(have_unit, roll, r_f)
        pitch = np.where(have_unit, pitch, p_f)
        if euler_case_rad is not None and s.roll_pitch_source is RollPitchSource.UNIT:
            tally.add(IMU, "euler_rad missing: roll/pitch from the attitude filter",
                      int(np.sum(~have_unit)))
    gaps = int(np.sum(np.diff(t_s) > s.max_imu_gap_s)) if t_s.shape[0] > 1 else 0
    tally.add(IMU, f"gaps longer than {s.max_imu_gap_s:g} s", gaps)
    a_lvl = accel_level(f_o, roll, pitch, s.gravity_mps2)
    if still is not None and np.any(speed.known):
        # standing still the level acceleration is zero: its mean is the accelerometer
        # bias (plus the gravity leak of a roll/pitch offset), per run, as for the gyro.
        # Horizontally only where the unit's own roll/pitch are used: the attitude filter
        # levels on the accelerometer, so there a constant bias is already absorbed in its
        # tilt (and its settling at the start would be taken for bias); the vertical part
        # it cannot absorb is removed everywhere.
        unit_rows = have_unit & speed.known
        cols = slice(0, 3) if np.any(unit_rows) else slice(2, 3)
        a_bias = np.zeros_like(a_lvl)
        a_bias[:, cols] = gyro_bias_causal(t_s, a_lvl[:, cols], still,
                                           int(round(s.standstill_min_s / dt)), speed.lag_s,
                                           counts)
        a_bias[~unit_rows, :2] = 0.0
        a_lvl = a_lvl - np.where(speed.known[:, None], a_bias, 0.0)
    return ImuBlock(t_s=t_s, accel_tractor_mps2=f_t, gyro_tractor_radps=w_raw,
                    roll_rad=roll, pitch_rad=pitch,
                    accel_level_mps2=a_lvl,
                    yaw_rate_radps=yaw_rate(w_t, roll, pitch), gyro_bias_radps=bias)


def build_stream(run: Run, crs: str | None = None, calibration: Calibration | None = None,
                 receiver: ReceiverModel | None = None,
                 settings: PreprocessSettings | None = None,
                 memo: BuildMemo | None = None) -> MeasurementStream:
    """Preprocess a whole run into the measurement stream both back ends consume.

    Args:
        run: the loaded run (:func:`agrinav.runformat.read_run`).
        crs: the global frame (any projected CRS, e.g. ``EPSG:2393`` YKJ); default the UTM
            zone of the first usable fix.
        calibration: magnetometer / mounting calibration; default the run's metadata record
            ``agrinav.calibration`` when present.
        receiver: the cheap receiver's model; default ``run.vehicle.receiver`` loaded with
            :func:`agrinav.config.load_receiver`.
        settings: preprocessing constants (default :class:`PreprocessSettings`).
        memo: shared by builds of the same run: a later build reuses an earlier one's IMU
            block when its inputs are equal (:class:`BuildMemo`; the stream is the same).

    Raises:
        InputError: the run has no usable GPS fix; an unknown CRS.
        ConfigError: the receiver model or a stored calibration cannot be read.
    """
    s = settings or PreprocessSettings()
    tally = Tally()
    for (topic, reason), n in run.report.skipped.items():
        tally.add(topic, f"skipped when read: {reason}", n)
    if run.report.broken_at:
        tally.note("run file", run.report.broken_at)
    if calibration is None:
        calibration = calibration_from_metadata(run)
    if receiver is None:
        receiver = load_receiver(run.vehicle.receiver)
    cols = {t: clean_columns(run.get(t), req, tally) for t, req in REQUIRED.items()}
    fix = cols[TOPIC_FIX]
    if fix is None:
        raise InputError(f"{run.path}: run has no GPS fixes ({TOPIC_FIX}); positioning needs "
                         f"at least the GPS receiver")
    t0_ns = run.origin_ns  # the file's first message, whichever topics were read
    crs = first_fix_crs(fix.data, crs)
    gps_pos = gps_position_block(fix.t_ns, fix.data, t0_ns, crs, tally)
    if gps_pos is None:
        raise InputError(f"{run.path}: none of the {len(fix)} GPS fixes is usable (all with "
                         f"fix quality 0 or invalid coordinates)")

    def t_of(c: Columns) -> np.ndarray:
        return (np.asarray(c.t_ns, dtype=np.int64) - t0_ns) * 1e-9

    delay = receiver.course_delay_s
    if calibration is not None and calibration.magnetometer is not None:
        delay = calibration.magnetometer.course_delay_s
    vc = cols[TOPIC_VEL]
    gps_vel = None if vc is None else gps_velocity_block(vc.t_ns, vc.data, t0_ns, delay, tally)
    wc = cols[TOPIC_WHEEL]
    wheel = None if wc is None else wheel_block(t_of(wc), wc["speed_mps"])
    rc = cols[TOPIC_RADAR]
    radar = None if rc is None else radar_block(t_of(rc), rc["speed_mps"], wheel, s, tally)
    hc = cols[TOPIC_HITCH]
    hitch = None if hc is None else HitchBlock(t_s=t_of(hc),
                                               angle_rad=np.asarray(hc["angle_rad"], float))
    imu = mag_heading = None
    ic = cols[TOPIC_IMU]
    if ic is not None:
        t_imu = t_of(ic)
        mount = mounting_rpy(run.vehicle, calibration)
        euler = ic.data.get("euler_rad") if ic.has("euler_rad") else None
        held = forward_speed_at(t_imu, wheel, radar, gps_vel, s, receiver)
        if memo is None:
            imu = imu_block(t_imu, ic["accel_mps2"], ic["gyro_radps"], euler, mount,
                            run.vehicle, held, s, tally)
        else:
            args = (t_imu, ic["accel_mps2"], ic["gyro_radps"], euler, mount, run.vehicle,
                    held, s)
            held_values = None if held is None else tuple(getattr(held, f.name)
                                                          for f in fields(held))
            imu = memo.imu_block(tally, args, args[:6] + (held_values, s))
        if ic.has("mag"):
            mag_t = case_to_tractor(np.asarray(ic.data["mag"], dtype=float), mount)
            mag_heading = heading_block(t_imu, mag_t, imu.roll_rad, imu.pitch_rad,
                                        calibration, tally, imu_design_dt_s(t_imu), s)
    for name, block in (("gps velocity", gps_vel), ("imu", imu), ("wheel speed", wheel),
                        ("radar speed", radar), ("hitch angle", hitch)):
        if block is None:
            tally.note(name, "sensor absent: block is None")
    return MeasurementStream(t0_ns=t0_ns, crs=crs, vehicle=run.vehicle, receiver=receiver,
                             imu=imu, gps_pos=gps_pos, gps_vel=gps_vel, wheel=wheel,
                             radar=radar, mag_heading=mag_heading, hitch=hitch,
                             report=tally.report())
