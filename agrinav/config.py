"""Typed vehicle, receiver and calibration configurations and their JSON files.

All geometry is in the tractor frame (paper Section IV): origin on the ground under the
centre of the rear axle, x forward, y left, z up, metres. Angles are radians.

One cohesive thing: the typed configuration records and their one JSON reading and writing
(bounded by :func:`agrinav.jsontext.parse_json`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agrinav.errors import ConfigError
from agrinav.jsontext import JsonError, parse_json

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


def _vec(obj: dict[str, Any], key: str, n: int, where: str, default: Any = None) -> tuple:
    val = obj.get(key, default)
    if val is None:
        raise ConfigError(f"{where}: missing '{key}' (expected {n} numbers)")
    if not isinstance(val, list | tuple) or any(isinstance(v, bool) for v in val):
        raise ConfigError(f"{where}: '{key}' must be a list of {n} numbers, got "
                          f"{_json_kind(val)}")
    try:
        out = tuple(float(v) for v in val)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{where}: '{key}' must be a list of {n} numbers, got {val!r}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{where}: '{key}' must be {n} finite numbers, got {val!r}")
    return out


def _num(obj: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    val = obj.get(key, default)
    if val is None:
        raise ConfigError(f"{where}: missing '{key}' (expected a number)")
    if not isinstance(val, int | float) or isinstance(val, bool):
        raise ConfigError(f"{where}: '{key}' must be a number, got {_json_kind(val)}")
    try:
        out = float(val)
    except OverflowError:
        raise ConfigError(f"{where}: '{key}' must be a finite number, got {val!r}") from None
    if not math.isfinite(out):
        raise ConfigError(f"{where}: '{key}' must be finite, got {val!r}")
    return out


def _positive(obj: dict[str, Any], key: str, where: str, default: float) -> float:
    out = _num(obj, key, where, default)
    if out <= 0:
        raise ConfigError(f"{where}: '{key}' must be > 0, got {out}")
    return out


def check_nonnegative_numbers(config: Any) -> None:
    """Raise ConfigError unless every numeric field (or tuple of numbers) of the dataclass
    ``config`` is finite and >= 0; booleans and None are skipped."""
    from dataclasses import fields

    name = type(config).__name__
    for f in fields(config):
        v = getattr(config, f.name)
        if isinstance(v, bool) or v is None:
            continue
        for x in v if isinstance(v, tuple) else (v,):
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) \
                    or x < 0:
                raise ConfigError(f"{name}.{f.name}: expected finite numbers >= 0, got {v!r}")


def read_json(path: str | Path) -> dict[str, Any]:
    """Read a JSON object from ``path`` (bounded: :func:`agrinav.jsontext.parse_json`),
    raising :class:`ConfigError` with the file name."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        obj = parse_json(data.removeprefix(b"\xef\xbb\xbf"))
    except JsonError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{p}: expected a JSON object at the top level, got "
                          f"{_json_kind(obj)}")
    return obj


def _json_kind(v: Any) -> str:
    """What a parsed JSON value is, in JSON's words."""
    if isinstance(v, bool):
        return "true/false"
    if v is None:
        return "null"
    if isinstance(v, int | float):
        return f"the number {v!r}"
    if isinstance(v, str):
        return "a string"
    return "an array" if isinstance(v, list) else "an object"


def _section(obj: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    """``obj[key]`` as an object: absent or null gives ``{}``; anything else is an error."""
    val = obj.get(key)
    if val is None:
        return {}
    if not isinstance(val, dict):
        raise ConfigError(f"{where}: '{key}' must be an object, got {_json_kind(val)}")
    return val


def _str(obj: dict[str, Any], key: str, where: str, default: str) -> str:
    val = obj.get(key, default)
    if not isinstance(val, str):
        raise ConfigError(f"{where}: '{key}' must be a string, got {_json_kind(val)}")
    return val


def _object(obj: Any, where: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {_json_kind(obj)}")
    return obj


@dataclass(frozen=True)
class HitchGeometry:
    """Towed implement on a drawbar (paper Section II.A).

    Attributes:
        pivot_m: drawhook pivot in the tractor frame [x, y, z], m (x < 0: behind the axle).
        working_distance_m: distance from the pivot back along the drawbar to the
            implement's working point (the drill's coulters), m.
        working_lateral_m: lateral offset of the working point from the drawbar line, m (+ left).
        axle_distance_m: distance from the pivot back to the implement's own wheel axle, m;
            sets the trailer kinematics of the hitch angle.
    """

    pivot_m: tuple[float, float, float] = (-1.2, 0.0, 0.5)
    working_distance_m: float = 4.0
    working_lateral_m: float = 0.0
    axle_distance_m: float = 4.5


GENERIC_RECEIVER = "generic"
UNKNOWN_VEHICLE = "unknown vehicle"
UNKNOWN_VEHICLE_NOTE = ("an unknown vehicle is stored: zero lever arms, identity IMU "
                        "mounting, no sensors assumed, receiver 'generic'")
NO_RECEIVER_NOTE = "no 'receiver' field: the generic receiver model is stored"


@dataclass(frozen=True)
class VehicleConfig:
    """Tractor geometry and IMU installation.

    The defaults are an unknown vehicle, what a real log without a vehicle JSON gets (and
    what a vehicle JSON's missing fields get): antenna and IMU at the origin, the IMU
    aligned with the vehicle, no simulator sensor models, the generic receiver
    (``data/receivers/generic.json``). The wheelbase and hitch are only used with steering
    and hitch angles. The simulator's tractor is ``data/vehicles/default-tractor.json``
    (:func:`load_vehicle` with ``None``), for simulated runs only.

    Attributes:
        name: vehicle name.
        wheelbase_m: front-to-rear axle distance, m.
        gps_antenna_m: GPS antenna lever arm in the tractor frame, m (eq. 3's r^GPS).
        imu_lever_arm_m: IMU position in the tractor frame, m (eq. 10's r^i).
        imu_mounting_rpy_rad: roll, pitch, yaw of the IMU case relative to the tractor
            frame, rad; a vector v_t in the tractor frame reads R(rpy)^T v_t in the case.
        hitch: towed implement geometry.
        receiver: receiver model: a name (a file in ``data/receivers/``) or a JSON path.
        sensors: simulator sensor parameters (free-form section read by the simulator).
    """

    name: str = UNKNOWN_VEHICLE
    wheelbase_m: float = 2.6
    gps_antenna_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    imu_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    imu_mounting_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hitch: HitchGeometry = field(default_factory=HitchGeometry)
    receiver: str = GENERIC_RECEIVER
    sensors: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    @staticmethod
    def from_dict(obj: dict[str, Any], where: str = "vehicle config") -> VehicleConfig:
        """Build from a parsed vehicle JSON object; raises ConfigError naming ``where``."""
        d = VehicleConfig()
        obj = _object(obj, where)
        h = _section(obj, "hitch", where)
        dh = HitchGeometry()
        hitch = HitchGeometry(
            pivot_m=_vec(h, "pivot_m", 3, where + " hitch", dh.pivot_m),
            working_distance_m=_num(h, "working_distance_m", where, dh.working_distance_m),
            working_lateral_m=_num(h, "working_lateral_m", where, dh.working_lateral_m),
            axle_distance_m=_num(h, "axle_distance_m", where, dh.axle_distance_m),
        )
        wheelbase = _num(obj, "wheelbase_m", where, d.wheelbase_m)
        if wheelbase <= 0:
            raise ConfigError(f"{where}: 'wheelbase_m' must be > 0, got {wheelbase}")
        sensors = _section(obj, "sensors", where)
        return VehicleConfig(
            name=_str(obj, "name", where, d.name),
            wheelbase_m=wheelbase,
            gps_antenna_m=_vec(obj, "gps_antenna_m", 3, where, d.gps_antenna_m),
            imu_lever_arm_m=_vec(obj, "imu_lever_arm_m", 3, where, d.imu_lever_arm_m),
            imu_mounting_rpy_rad=_vec(
                obj, "imu_mounting_rpy_rad", 3, where, d.imu_mounting_rpy_rad
            ),
            hitch=hitch,
            receiver=_str(obj, "receiver", where, d.receiver),
            sensors=sensors,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the format of ``data/vehicles/*.json``)."""
        out = asdict(self)
        out["hitch"] = asdict(self.hitch)
        return out


def load_vehicle(path: str | Path | None = None) -> VehicleConfig:
    """Load a vehicle JSON file; ``None`` gives the bundled default tractor, the
    simulator's vehicle (for simulated runs only: real data without a vehicle JSON is an
    unknown vehicle, ``VehicleConfig()``). Missing fields take the unknown vehicle's values;
    a missing ``receiver`` is the generic receiver (:data:`NO_RECEIVER_NOTE`)."""
    if path is None:
        path = DATA_DIR / "vehicles" / "default-tractor.json"
        if not path.exists():
            return VehicleConfig()
    return VehicleConfig.from_dict(read_json(path), where=str(path))


@dataclass(frozen=True)
class AxisNoiseModel:
    """One horizontal axis of the receiver's colored position error, eq. (1)-(2).

    ``d/dt delta = A delta + B w``, ``error_m = C delta``, with ``w`` unit-variance white
    noise (continuous, unit PSD). ``B`` here already includes the receiver file's
    driving-noise scale (see DESIGN.md, "Note on scale").
    """

    A: np.ndarray  # (n, n), 1/s
    B: np.ndarray  # (n,), state units / sqrt(s)
    C: np.ndarray  # (n,), m per state unit

    @property
    def order(self) -> int:
        return int(self.A.shape[0])

    def stationary_covariance(self) -> np.ndarray:
        """Stationary state covariance P solving ``A P + P A^T + B B^T = 0``."""
        from scipy.linalg import solve_continuous_lyapunov

        return solve_continuous_lyapunov(self.A, -np.outer(self.B, self.B))

    def stationary_sigma_m(self) -> float:
        """Stationary standard deviation of the output error, m."""
        return float(np.sqrt(self.C @ self.stationary_covariance() @ self.C))

    def discretize(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretization over ``dt_s`` seconds: (Phi = exp(A dt), Qd).

        Qd is the integral of exp(A s) B B^T exp(A^T s) over [0, dt], computed with Van
        Loan's block-matrix exponential.
        """
        from scipy.linalg import expm

        n = self.order
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = -self.A
        m[:n, n:] = np.outer(self.B, self.B)
        m[n:, n:] = self.A.T
        em = expm(m * dt_s)
        phi = em[n:, n:].T
        qd = phi @ em[:n, n:]
        return phi, 0.5 * (qd + qd.T)


@dataclass(frozen=True)
class ReceiverModel:
    """A receiver type's error model (``data/receivers/*.json``).

    Attributes:
        name: receiver name.
        x, y: per-axis colored-noise models (East and North), scale applied.
        driving_noise_scale: factor applied to the printed B (see DESIGN.md, scale note).
        white_noise_sigma_m: extra white horizontal noise per axis, m.
        bias_sigma_m: standard deviation of the per-run constant bias per axis, m.
        altitude_sigma_m: altitude error standard deviation (slow), m.
        altitude_tau_s: correlation time of the altitude error, s.
        altitude_bias_sigma_m: per-run altitude bias standard deviation, m.
        course_delay_s: delay of the reported course (and speed), s (0 when a model file does
            not give one: an unknown receiver's course is taken as of the fix time).
        white_decorrelation_s: time over which the white part of successive fixes stays
            correlated, s: fixes closer than this are not independent, so a fusion filter
            inflates their white sigma by
            :func:`agrinav.preprocess.gps.rate_sigma_factor` (1.0: 1 Hz fixes independent).
        speed_sigma_mps: speed noise, m/s.
        course_sigma_deg: course noise at speed, deg.
        hdop_range: (min, max) of the HDOP the receiver reports.
        vdop_range: (min, max) of the VDOP.
        cep95_m: published horizontal 95% radius, m.
        note: free text kept with the model (the scale note).
    """

    name: str
    x: AxisNoiseModel
    y: AxisNoiseModel
    driving_noise_scale: float = 1.0
    white_noise_sigma_m: float = 0.3
    bias_sigma_m: float = 1.5
    altitude_sigma_m: float = 5.0
    altitude_tau_s: float = 300.0
    altitude_bias_sigma_m: float = 5.0
    course_delay_s: float = 0.0
    white_decorrelation_s: float = 1.0
    speed_sigma_mps: float = 0.1
    course_sigma_deg: float = 2.0
    hdop_range: tuple[float, float] = (0.8, 2.5)
    vdop_range: tuple[float, float] = (1.2, 3.5)
    cep95_m: float = 6.7
    note: str = ""

    @staticmethod
    def from_dict(obj: dict[str, Any], where: str = "receiver model") -> ReceiverModel:
        obj = _object(obj, where)
        scale = _num(obj, "driving_noise_scale", where, 1.0)
        axes = obj.get("axes")
        if not isinstance(axes, dict) or "x" not in axes:
            raise ConfigError(f"{where}: expected 'axes' with at least 'x' (A, B, C)")

        def axis(name: str) -> AxisNoiseModel:
            a = axes.get(name, axes["x"])
            if not isinstance(a, dict):
                raise ConfigError(f"{where}: axis '{name}' must be an object with A, B, C, "
                                  f"got {_json_kind(a)}")
            try:
                A = np.asarray(a["A"], dtype=float)
                B = np.asarray(a["B"], dtype=float).reshape(-1) * scale
                C = np.asarray(a["C"], dtype=float).reshape(-1)
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"{where}: axis '{name}' needs numeric A, B, C ({exc})") from None
            n = A.shape[0] if A.ndim == 2 else -1
            if A.shape != (n, n) or B.shape != (n,) or C.shape != (n,) or n < 1:
                raise ConfigError(
                    f"{where}: axis '{name}' expects A n x n, B and C length n; got "
                    f"{A.shape}, {B.shape}, {C.shape}"
                )
            if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C))):
                raise ConfigError(f"{where}: axis '{name}' has non-finite values")
            return AxisNoiseModel(A=A, B=B, C=C)

        d = {k: obj[k] for k in ("hdop_range", "vdop_range") if k in obj}
        return ReceiverModel(
            name=_str(obj, "name", where, "receiver"),
            x=axis("x"),
            y=axis("y"),
            driving_noise_scale=scale,
            white_noise_sigma_m=_num(obj, "white_noise_sigma_m", where, 0.3),
            bias_sigma_m=_num(obj, "bias_sigma_m", where, 1.5),
            altitude_sigma_m=_num(obj, "altitude_sigma_m", where, 5.0),
            altitude_tau_s=_num(obj, "altitude_tau_s", where, 300.0),
            altitude_bias_sigma_m=_num(obj, "altitude_bias_sigma_m", where, 5.0),
            course_delay_s=_num(obj, "course_delay_s", where, 0.0),
            white_decorrelation_s=_positive(obj, "white_decorrelation_s", where, 1.0),
            speed_sigma_mps=_num(obj, "speed_sigma_mps", where, 0.1),
            course_sigma_deg=_num(obj, "course_sigma_deg", where, 2.0),
            hdop_range=_vec(d, "hdop_range", 2, where, (0.8, 2.5)),
            vdop_range=_vec(d, "vdop_range", 2, where, (1.2, 3.5)),
            cep95_m=_num(obj, "cep95_m", where, 6.7),
            note=_str(obj, "note", where, ""),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; B is written unscaled, with the scale beside it."""

        def ax(m: AxisNoiseModel) -> dict[str, Any]:
            return {
                "A": m.A.tolist(),
                "B": (m.B / self.driving_noise_scale).tolist(),
                "C": m.C.tolist(),
            }

        out: dict[str, Any] = {
            k: v for k, v in asdict(self).items() if k not in ("x", "y")
        }
        out["hdop_range"] = list(self.hdop_range)
        out["vdop_range"] = list(self.vdop_range)
        out["axes"] = {"x": ax(self.x), "y": ax(self.y)}
        return out


def load_receiver(name_or_path: str | Path) -> ReceiverModel:
    """Load a receiver model by bundled name (``generic``, ``haicom-hi204e``) or by JSON
    path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = DATA_DIR / "receivers" / f"{name_or_path}.json"
    return ReceiverModel.from_dict(read_json(p), where=str(p))


@dataclass(frozen=True)
class MagCalibration:
    """Magnetometer calibration (paper Section III.A).

    Corrected field ``m_c = soft_iron @ (m_raw - hard_iron)``; heading from ``m_c`` after
    levelling, plus ``heading_offset_rad``. ``course_delay_s`` is the GPS course delay that
    the fit estimated.
    """

    hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)
    soft_iron: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                         (0.0, 0.0, 1.0))
    heading_offset_rad: float = 0.0
    course_delay_s: float = 0.0
    residual_rms_rad: float | None = None


@dataclass(frozen=True)
class MountingCalibration:
    """IMU roll/pitch installation error (paper Section III.B), rad."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    procedure: str = "static"


@dataclass(frozen=True)
class Calibration:
    """What ``agrinav calibrate`` writes and ``import``/``run`` accept (``--calibration``)."""

    magnetometer: MagCalibration | None = None
    mounting: MountingCalibration | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.magnetometer is not None:
            out["magnetometer"] = asdict(self.magnetometer)
        if self.mounting is not None:
            out["mounting"] = asdict(self.mounting)
        return out

    @staticmethod
    def from_dict(obj: dict[str, Any], where: str = "calibration") -> Calibration:
        mag = mnt = None
        obj = _object(obj, where)
        if obj.get("magnetometer") is not None:
            m = _section(obj, "magnetometer", where)
            si = m.get("soft_iron", MagCalibration.soft_iron)
            if not isinstance(si, list | tuple) or len(si) != 3:
                raise ConfigError(f"{where}: 'soft_iron' must be a 3x3 matrix (3 rows)")
            soft = tuple(_vec({f"row {i + 1}": row}, f"row {i + 1}", 3, f"{where} soft_iron")
                         for i, row in enumerate(si))
            mag = MagCalibration(
                hard_iron=_vec(m, "hard_iron", 3, where, (0.0, 0.0, 0.0)),
                soft_iron=soft,
                heading_offset_rad=_num(m, "heading_offset_rad", where, 0.0),
                course_delay_s=_num(m, "course_delay_s", where, 0.0),
                residual_rms_rad=(None if m.get("residual_rms_rad") is None
                                  else _num(m, "residual_rms_rad", where)),
            )
        if obj.get("mounting") is not None:
            m = _section(obj, "mounting", where)
            mnt = MountingCalibration(
                roll_rad=_num(m, "roll_rad", where, 0.0),
                pitch_rad=_num(m, "pitch_rad", where, 0.0),
                procedure=_str(m, "procedure", where, "static"),
            )
        if mag is None and mnt is None:
            raise ConfigError(f"{where}: expected 'magnetometer' and/or 'mounting'")
        return Calibration(magnetometer=mag, mounting=mnt)


def load_calibration(path: str | Path) -> Calibration:
    """Load a calibration JSON written by ``agrinav calibrate``."""
    return Calibration.from_dict(read_json(path), where=str(path))


def merge_calibrations(*cals: Calibration | None) -> Calibration | None:
    """Combine calibration files; later ones override earlier parts."""
    mag = mnt = None
    for c in cals:
        if c is None:
            continue
        mag = c.magnetometer or mag
        mnt = c.mounting or mnt
    if mag is None and mnt is None:
        return None
    return Calibration(magnetometer=mag, mounting=mnt)
