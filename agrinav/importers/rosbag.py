"""ROS 1 ``.bag`` and ROS 2 bags (sqlite3 or MCAP storage) -> run-format columns, through
``rosbags`` (pure Python; no ROS installation needed).

Message types read, and the run topics they feed (one bag topic per role):

======================  =============================================  =====================
role                    ROS types                                      run topic
======================  =============================================  =====================
``gps``                 ``sensor_msgs/NavSatFix``, ``nmea_msgs/Sentence``  ``/gps/fix`` (NMEA
                                                                       also ``/gps/velocity``)
``reference``           the same                                       ``/reference/fix``
``imu``                 ``sensor_msgs/Imu``                            ``/imu``
``wheel``               ``nav_msgs/Odometry``, ``geometry_msgs/TwistStamped``,
                        ``geometry_msgs/TwistWithCovarianceStamped``   ``/vehicle/wheel_speed``
``radar``               the same three                                 ``/vehicle/radar_speed``
``gps-velocity``        the two Twist types (ENU: x East, y North)     ``/gps/velocity``
======================  =============================================  =====================

A role's topic is found by type when exactly one topic can fill it (one NavSatFix or
Sentence topic -> ``gps``, one Imu -> ``imu``, one Odometry -> ``wheel``); a Twist is never
guessed (it may be a body speed or a receiver's ENU velocity), and anything ambiguous is a
note that names the ``--topic ROLE=TOPIC`` to give. Speeds are the body x component
(``twist.linear.x``, + forward; the radar's made unsigned).

Times: the message header's stamp (UNIX time); a zero stamp falls back to the time the bag
received the message, counted. NMEA sentences keep their own time of day (the date from
the first header stamp unless RMC/ZDA give it). NavSatFix: status -1 (no fix) is skipped
and counted, status 0/1/2 (fix, SBAS, GBAS) becomes GGA quality 1/2/4, the covariance's
diagonal (ENU, m^2, when its type is not "unknown") the sigmas; altitude is the
ellipsoidal height the message defines. Imu: specific force and angular rate in the IMU's
frame (REP 103: x forward, y left, z up, as the run's case axes); its orientation, when
given (covariance[0] != -1, a unit quaternion), as roll/pitch/yaw.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from agrinav.errors import ConfigError, FormatError, InputError
from agrinav.importers.nmea import parse_nmea_lines
from agrinav.importers.plausible import imu_ok, positions_ok, speeds_ok, times_in_range
from agrinav.importers.report import FileReport, bump, time_order_mask
from agrinav.runformat import Columns

NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/TwistStamped"
TWIST_COV = "geometry_msgs/msg/TwistWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
SENTENCE = "nmea_msgs/msg/Sentence"

# nmea_msgs is not in rosbags' bundled stores; bags without embedded definitions need it
SENTENCE_MSG = "std_msgs/Header header\nstring sentence\n"

# NavSatStatus.status -> GGA quality (-1 no fix is skipped)
_NAVSAT_QUALITY = {0: 1, 1: 2, 2: 4}


class BagRole(Enum):
    """What a bag topic stands for in the run."""

    GPS = "gps"
    REFERENCE = "reference"
    IMU = "imu"
    WHEEL = "wheel"
    RADAR = "radar"
    GPS_VELOCITY = "gps-velocity"


_SPEED_TYPES = frozenset({ODOMETRY, TWIST, TWIST_COV})
ROLE_TYPES: dict[BagRole, frozenset[str]] = {
    BagRole.GPS: frozenset({NAVSATFIX, SENTENCE}),
    BagRole.REFERENCE: frozenset({NAVSATFIX, SENTENCE}),
    BagRole.IMU: frozenset({IMU}),
    BagRole.WHEEL: _SPEED_TYPES,
    BagRole.RADAR: _SPEED_TYPES,
    BagRole.GPS_VELOCITY: frozenset({TWIST, TWIST_COV}),
}
# roles filled by type when exactly one topic qualifies
_AUTO: dict[BagRole, frozenset[str]] = {
    BagRole.GPS: frozenset({NAVSATFIX, SENTENCE}),
    BagRole.IMU: frozenset({IMU}),
    BagRole.WHEEL: frozenset({ODOMETRY}),
}
_FIX_TOPIC = {BagRole.GPS: "/gps/fix", BagRole.REFERENCE: "/reference/fix"}
_SPEED_TOPIC = {BagRole.WHEEL: "/vehicle/wheel_speed", BagRole.RADAR: "/vehicle/radar_speed"}


def run_topics_of(role: BagRole, msgtype: str) -> tuple[str, ...]:
    """The run topics a role's bag topic of ``msgtype`` writes."""
    if role in _FIX_TOPIC:
        if msgtype == SENTENCE and role is BagRole.GPS:
            return ("/gps/fix", "/gps/velocity")
        return (_FIX_TOPIC[role],)
    if role is BagRole.IMU:
        return ("/imu",)
    if role is BagRole.GPS_VELOCITY:
        return ("/gps/velocity",)
    return (_SPEED_TOPIC[role],)


def parse_topic_map(specs: Iterable[str]) -> dict[BagRole, str]:
    """``ROLE=TOPIC`` options -> {role: topic}.

    Raises:
        InputError: a spec without ``=``, an unknown role, or a role given twice.
    """
    out: dict[BagRole, str] = {}
    names = ", ".join(r.value for r in BagRole)
    for spec in specs:
        role_s, sep, topic = spec.partition("=")
        if not sep or not topic.strip():
            raise InputError(f"--topic '{spec}': expected ROLE=TOPIC (roles: {names})")
        try:
            role = BagRole(role_s.strip().lower())
        except ValueError:
            raise InputError(f"--topic '{spec}': unknown role '{role_s}' (expected one of "
                             f"{names})") from None
        if role in out:
            raise InputError(f"--topic: role {role.value} given twice")
        out[role] = topic.strip()
    return out


@dataclass(frozen=True)
class BagImport:
    """What :func:`read_bag` read.

    Attributes:
        columns: the run topics, each strictly increasing in time.
        report: skipped records and notes, for the import summary.
        roles: role -> the bag topic it was read from.
    """

    columns: tuple[Columns, ...]
    report: FileReport
    roles: Mapping[BagRole, str] = field(default_factory=dict)


def resolve_roles(types: Mapping[str, str], explicit: Mapping[BagRole, str],
                  notes: dict[str, int]) -> dict[BagRole, str]:
    """Role -> topic: the explicit ones (checked), then by type where unambiguous; what
    stays unused or ambiguous becomes a note.

    Args:
        types: bag topic -> message type.
        explicit: the ``--topic`` map.
        notes: where the notes are counted.

    Raises:
        ConfigError: an explicit topic missing from the bag or of a type its role cannot
            take, or one topic given two roles.
    """
    roles: dict[BagRole, str] = {}
    for role, topic in explicit.items():
        if topic not in types:
            raise ConfigError(f"--topic {role.value}={topic}: no such topic in the bag "
                              f"(topics: {', '.join(sorted(types)) or 'none'})")
        if types[topic] not in ROLE_TYPES[role]:
            want = ", ".join(sorted(ROLE_TYPES[role]))
            raise ConfigError(f"--topic {role.value}={topic}: type {types[topic]} cannot be "
                              f"the {role.value} input (expected {want})")
        roles[role] = topic
    if len(set(roles.values())) < len(roles):
        raise ConfigError("--topic: one bag topic given two roles")
    for role, kinds in _AUTO.items():
        if role in roles:
            continue
        free = sorted(t for t, ty in types.items() if ty in kinds and t not in roles.values())
        if len(free) == 1:
            roles[role] = free[0]
        elif len(free) > 1:
            bump(notes, f"{role.value} not chosen: topics {', '.join(free)} all qualify "
                        f"(give --topic {role.value}=TOPIC)")
    used = set(roles.values())
    for t, ty in sorted(types.items()):
        if t not in used:
            bump(notes, f"topic {t} ({ty}) not used")
    return roles


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(SENTENCE_MSG, SENTENCE))
    return store


def _bag_paths(path: Path) -> list[Path]:
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix != ".bag":
        # a ROS 2 storage file: the bag is its folder (metadata.yaml beside it)
        return [path.parent]
    return [path]


def _stamp_ns(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _euler_of(q: Any) -> tuple[float, float, float] | None:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if abs(math.sqrt(x * x + y * y + z * z + w * w) - 1.0) > 1e-3:
        return None
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _linear(msg: Any, msgtype: str) -> Any:
    if msgtype == TWIST:
        return msg.twist.linear
    return msg.twist.twist.linear  # Odometry, TwistWithCovarianceStamped


class _Rows:
    """Rows of one role as they are decoded (one message at a time)."""

    def __init__(self) -> None:
        self.t_ns: list[int] = []
        self.values: list[tuple[float, ...]] = []
        self.lines: list[str] = []


def _decode(role: BagRole, msgtype: str, msg: Any, rows: _Rows, skipped: dict[str, int],
            prefix: str) -> bool:
    """One message into ``rows``; False when it is skipped (counted)."""
    if msgtype == SENTENCE:
        rows.lines.append(str(msg.sentence).strip())
        return True
    if msgtype == NAVSATFIX:
        status = int(msg.status.status)
        if status not in _NAVSAT_QUALITY:
            bump(skipped, f"{prefix}no fix (NavSatFix status {status})")
            return False
        lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
        if not (math.isfinite(lat) and math.isfinite(lon)):
            bump(skipped, f"{prefix}non-finite latitude/longitude")
            return False
        cov = np.asarray(msg.position_covariance, dtype=float)
        if int(msg.position_covariance_type) > 0 and cov.size == 9 and np.all(cov[[0, 4, 8]] >= 0):
            sig = np.sqrt(cov[[0, 4, 8]])
        else:
            sig = np.full(3, np.nan)
        rows.values.append((lat, lon, alt if math.isfinite(alt) else math.nan,
                            float(_NAVSAT_QUALITY[status]), *sig.tolist()))
        return True
    if msgtype == IMU:
        a, g = msg.linear_acceleration, msg.angular_velocity
        vals = (float(a.x), float(a.y), float(a.z), float(g.x), float(g.y), float(g.z))
        if not all(math.isfinite(v) for v in vals):
            bump(skipped, f"{prefix}non-finite acceleration or rate")
            return False
        eul = (_euler_of(msg.orientation)
               if float(msg.orientation_covariance[0]) != -1.0 else None)
        rows.values.append(vals + (eul if eul is not None else (math.nan,) * 3))
        return True
    lin = _linear(msg, msgtype)
    if role is BagRole.GPS_VELOCITY:
        ve, vn = float(lin.x), float(lin.y)
        if not (math.isfinite(ve) and math.isfinite(vn)):
            bump(skipped, f"{prefix}non-finite velocity")
            return False
        rows.values.append((math.hypot(ve, vn), math.degrees(math.atan2(ve, vn)) % 360.0))
        return True
    v = float(lin.x)
    if not math.isfinite(v):
        bump(skipped, f"{prefix}non-finite speed")
        return False
    rows.values.append((abs(v) if role is BagRole.RADAR else v,))
    return True


def _plausible(role: BagRole, msgtype: str, t_ns: np.ndarray, v: np.ndarray,
               skipped: dict[str, int]) -> np.ndarray:
    """Rows in physical range (issue 14.2's limits, counted per reason): time 1980-2100,
    positions, IMU magnitudes, speeds (the radar's and the GPS speed unsigned)."""
    ok = times_in_range(t_ns, skipped)
    if msgtype == NAVSATFIX:
        ok &= positions_ok(*np.where(ok[:, None], v[:, :3], 0.0).T, skipped)
    elif msgtype == IMU:
        ok &= imu_ok(np.where(ok[:, None], v[:, 0:3], 0.0), np.where(ok[:, None], v[:, 3:6], 0.0),
                     skipped)
    else:
        ok &= speeds_ok(np.where(ok, v[:, 0], np.nan), skipped, signed=role is BagRole.WHEEL)
    return ok


def _columns(role: BagRole, msgtype: str, rows: _Rows, skipped: dict[str, int],
             notes: dict[str, int], prefix: str, nmea_date: _dt.date | None,
             source: str) -> list[Columns]:
    if msgtype == SENTENCE:
        date = nmea_date
        if date is None and rows.t_ns:
            date = _dt.datetime.fromtimestamp(rows.t_ns[0] * 1e-9, _dt.UTC).date()
        fix, vel, rep = parse_nmea_lines(rows.lines, source=source, date=date)
        for reason, n in rep.skipped.items():
            bump(skipped, f"{prefix}{reason}", n)
        for note, n in rep.notes.items():
            bump(notes, f"{prefix}{note}", n)
        for kind, n in rep.ignored_types.items():
            bump(notes, f"{prefix}{kind} sentences not used", n)
        fix = Columns(_FIX_TOPIC[role], fix.t_ns, fix.data)
        return [fix, vel] if role is BagRole.GPS else [fix]
    width = {NAVSATFIX: 7, IMU: 9}.get(msgtype, 2 if role is BagRole.GPS_VELOCITY else 1)
    t = np.asarray(rows.t_ns, dtype=np.int64)
    v = np.asarray(rows.values, dtype=float).reshape(len(rows.values), width)
    plausible = _plausible(role, msgtype, t, v, skipped)
    t, v = t[plausible], v[plausible]
    order = np.argsort(t, kind="stable")  # bags hold receive order; stamps may differ
    t, v = t[order], v[order]
    keep = time_order_mask(t, skipped, prefix)
    t, v = t[keep], v[keep]
    (topic,) = run_topics_of(role, msgtype)
    if msgtype == NAVSATFIX:
        n = t.size
        return [Columns.from_arrays(
            topic, t, latitude_deg=v[:, 0], longitude_deg=v[:, 1], altitude_m=v[:, 2],
            fix_quality=v[:, 3].astype(np.int64), hdop=np.full(n, np.nan),
            vdop=np.full(n, np.nan), satellites=np.full(n, -1, dtype=np.int64),
            sigma_east_m=v[:, 4], sigma_north_m=v[:, 5], sigma_up_m=v[:, 6])]
    if msgtype == IMU:
        euler = v[:, 6:9] if np.any(np.isfinite(v[:, 6:9])) else None
        return [Columns.from_arrays(topic, t, accel_mps2=v[:, 0:3], gyro_radps=v[:, 3:6],
                                    euler_rad=euler)]
    if role is BagRole.GPS_VELOCITY:
        return [Columns.from_arrays(topic, t, speed_mps=v[:, 0], course_deg=v[:, 1])]
    return [Columns.from_arrays(topic, t, speed_mps=v[:, 0])]


def read_bag(path: str | Path, topics: Mapping[BagRole, str] | None = None,
             nmea_date: _dt.date | None = None) -> BagImport:
    """Read a ROS 1 ``.bag`` or a ROS 2 bag (its folder, or its ``.db3`` / ``.mcap``
    file) into run-format columns (see the module note).

    Args:
        path: the bag.
        topics: role -> bag topic, for roles not to be found by type.
        nmea_date: UTC date for NMEA sentences without RMC/ZDA (default: the date of
            their first header stamp).

    Raises:
        InputError: the bag is missing.
        FormatError: not a readable bag, or nothing usable in it.
        ConfigError: a ``--topic`` the bag does not have or whose type its role cannot take.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    p = Path(path)
    paths = _bag_paths(p)
    skipped: dict[str, int] = {}
    notes: dict[str, int] = {}
    try:
        reader = AnyReader(paths, default_typestore=_typestore())
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as exc:
        raise FormatError(f"{p}: not a readable ROS bag ({exc})") from None
    try:
        types = {c.topic: c.msgtype for c in reader.connections}
        roles = resolve_roles(types, topics or {}, notes)
        if not roles:
            raise FormatError(f"{p}: no topic of a type agrinav reads (types: "
                              f"{', '.join(sorted(set(types.values()))) or 'none'})")
        by_topic = {t: r for r, t in roles.items()}
        rows = {r: _Rows() for r in roles}
        conns = [c for c in reader.connections if c.topic in by_topic]
        total = 0
        for conn, recv_ns, raw in reader.messages(connections=conns):
            total += 1
            role = by_topic[conn.topic]
            prefix = f"{conn.topic}: "
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except (AnyReaderError, ValueError, IndexError, KeyError) as exc:
                bump(skipped, f"{prefix}undecodable message ({type(exc).__name__})")
                continue
            stamp = _stamp_ns(msg)
            if stamp <= 0:
                stamp = int(recv_ns)
                bump(notes, f"{prefix}header stamp zero: the bag's receive time used")
            if _decode(role, conn.msgtype, msg, rows[role], skipped, prefix):
                rows[role].t_ns.append(stamp)
        kind = "rosbag2" if reader.is2 else "rosbag1"
    finally:
        reader.close()
    cols: list[Columns] = []
    for role, topic in roles.items():
        cols += _columns(role, types[topic], rows[role], skipped, notes, f"{topic}: ",
                         nmea_date, f"{p}:{topic}")
    report = FileReport(source=str(p), kind=kind, lines=total,
                        records=sum(len(c) for c in cols), skipped=skipped, notes=notes)
    return BagImport(tuple(cols), report, roles)
