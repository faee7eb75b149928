"""The CSV input bundle of DESIGN.md: ``imu.csv``, ``speed.csv``, ``gps.csv``.

Each file is comma-separated with one header line of column names (see
``docs/import-formats.md``); ``#`` lines are comments. ``imu.csv`` may also come without a
header, its columns then named by a column map (default ``t_s,ax,ay,az,gx,gy,gz``; ``-``
marks an unused column, columns beyond the map are unused).

Units: the documented names carry them (``ax_mps2``, ``gx_radps``); ``ax_g`` and
``gx_degps`` are read as g and deg/s; a bare ``ax`` / ``gx`` takes the unit given in
:class:`ImuCsvOptions` (default SI). IMU times are UNIX seconds in UTC, or GPS time written
as UNIX seconds by option (converted with the leap-second table). The IMU stays in its case
axes: the mounting rotation of the vehicle JSON is applied later, by preprocessing.

Rows are never dropped silently: a wrong number of columns, an unparsable number, a
non-finite or empty required value, time going backwards or repeating are counted per
reason in the :class:`~agrinav.importers.report.FileReport`.

One module for one format: the three files share the header, unit and row-counting rules
that are spelled out here once.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from agrinav.errors import ConfigError, FormatError
from agrinav.importers.gpstime import gps_to_utc_ns
from agrinav.importers.nmea import read_text_lines
from agrinav.importers.plausible import (
    STANDARD_GRAVITY_MPS2,
    check_accel_unit,
    imu_ok,
    positions_ok,
    speeds_ok,
    unix_seconds_to_ns,
)
from agrinav.importers.report import FileReport, bump, time_order_mask
from agrinav.runformat import Columns


class AccelUnit(Enum):
    MPS2 = "mps2"
    G = "g"


class GyroUnit(Enum):
    RADPS = "radps"
    DEGPS = "degps"


class TimeBase(Enum):
    UTC = "utc"
    GPS = "gps"


class ImuAxes(Enum):
    """The IMU file's axes: ``flu`` (x forward, y left, z up: ours) or ``frd`` (forward,
    right, down: a 180 deg roll away, converted by negating y and z)."""

    FLU = "flu"
    FRD = "frd"


@dataclass(frozen=True)
class ImuCsvOptions:
    """How to read an ``imu.csv``.

    Attributes:
        accel_unit: unit of bare ``ax, ay, az`` columns (None: m/s^2). A column named with
            a unit (``ax_g``) that contradicts it is a ConfigError.
        gyro_unit: unit of bare ``gx, gy, gz`` columns (None: rad/s).
        time_base: ``t_s`` is UTC (default) or GPS time, both as UNIX seconds.
        columns: column map (names as in the header form; ``-`` = unused): names the
            columns by position, replacing a header line's names; None: the header's, or
            ``t_s,ax,ay,az,gx,gy,gz`` for a file without one.
        axes: the file's axes; ``frd`` is converted to ours (y and z negated).
        time_offset_s: added to every ``t_s``, s: an IMU clock that counts from its own
            start (``t_s`` from 0) becomes UNIX time (before the GPS-time conversion).
        own_clock: ``t_s`` is the unit's own clock, put on UNIX time after reading (the
            importer's estimated offset): its range (1980-2100) is not checked here.
    """

    accel_unit: AccelUnit | None = None
    gyro_unit: GyroUnit | None = None
    time_base: TimeBase = TimeBase.UTC
    columns: tuple[str, ...] | None = None
    axes: ImuAxes = ImuAxes.FLU
    time_offset_s: float = 0.0
    own_clock: bool = False


@dataclass(frozen=True)
class GpsCsvOptions:
    """How to read a ``gps.csv`` (cheap receiver or reference).

    Attributes:
        columns: column map (header names; ``-`` = unused), e.g.
            ``t_s,lat_deg,lon_deg,alt_m``, replacing a header line's names. A file without
            a header needs one.
        crs: projected CRS of ``east_m, north_m`` columns (e.g. ``EPSG:32618``, UTM 18N),
            which are then converted to latitude and longitude.
    """

    columns: tuple[str, ...] | None = None
    crs: str | None = None


DEFAULT_IMU_COLUMNS = ("t_s", "ax", "ay", "az", "gx", "gy", "gz")
_TIME_NAMES = ("t_s", "time", "t", "time_s", "timestamp")


@dataclass(frozen=True)
class _Table:
    names: list[str]
    values: np.ndarray  # (N, ncols) float, NaN where empty
    empty: np.ndarray  # (N, ncols) bool: the cell was empty
    lines: int
    header: bool


def _read_table(lines: Iterable[str], source: str, columns: Sequence[str] | None,
                skipped: dict[str, int], default_columns: Sequence[str] | None = None
                ) -> _Table:
    """Parse CSV text into a float table; bad rows are counted in ``skipped``. ``columns``
    (a column map) names the columns by position, over a header line too;
    ``default_columns`` names those of a file without a header when no map is given."""
    text = [ln for ln in lines]
    body = [ln.strip() for ln in text]
    body = [ln for ln in body if ln and not ln.startswith("#")]
    if not body:
        raise FormatError(f"{source}: no data (empty CSV file)")
    first = [t.strip() for t in body[0].split(",")]
    try:
        float(first[0])
        header = False
    except ValueError:
        header = True
    data = body[1:] if header else body
    ncols = len(first)
    if not header and not columns:
        columns = default_columns
    if columns:
        names = list(columns)
        names = (names + ["-"] * ncols)[:ncols] if len(names) <= ncols else names
        if len(names) != ncols:
            raise ConfigError(f"{source}: column map has {len(names)} names, the file has "
                              f"{ncols} columns")
    else:
        names = [t.lower() for t in first] if header else ["-"] * ncols
    values = empty = None
    if data:
        try:
            # Fast path: every row complete and numeric (the common case, C speed).
            values = np.loadtxt(io.StringIO("\n".join(data)), delimiter=",", ndmin=2,
                                dtype=np.float64)
            if values.shape[1] != ncols:
                values = None
        except ValueError:
            values = None
    if values is None:
        rows: list[list[float]] = []
        flags: list[list[bool]] = []
        for ln in data:  # slow path: per row, to count what is wrong with each
            toks = [t.strip() for t in ln.split(",")]
            if len(toks) != ncols:
                bump(skipped, f"wrong column count (expected {ncols})")
                continue
            try:
                rows.append([float(t) if t else math.nan for t in toks])
            except ValueError:
                bump(skipped, "unparsable number")
                continue
            flags.append([t == "" for t in toks])
        values = np.array(rows, dtype=np.float64).reshape(len(rows), ncols)
        empty = np.array(flags, dtype=bool).reshape(len(rows), ncols)
    if empty is None:
        empty = np.zeros(values.shape, dtype=bool)
    return _Table(names, values, empty, len(text), header)


def _col(table: _Table, *names: str) -> int | None:
    for n in names:
        if n in table.names:
            return table.names.index(n)
    return None


def _time_col(table: _Table, source: str) -> int:
    j = _col(table, *_TIME_NAMES)
    if j is None:
        raise FormatError(f"{source}: no time column (expected 't_s', UNIX seconds)")
    return j


def _unused_note(table: _Table, used: set[int], notes: dict[str, int]) -> None:
    unused = [table.names[j] if table.names[j] not in ("", "-") else f"#{j + 1}"
              for j in range(len(table.names)) if j not in used]
    if unused:
        notes[f"unused columns ({', '.join(unused)})"] = len(unused)


def _triple(table: _Table, stem: tuple[str, str, str], units: dict[str, float],
            option: str | None, option_scale: float, source: str) -> tuple[list[int], float]:
    """Column indices and scale to SI of an x/y/z triple named ``stem`` + unit suffix."""
    idx: list[int] = []
    scale: float | None = None
    for s in stem:
        found = None
        for suffix, k in units.items():
            name = f"{s}_{suffix}" if suffix else s
            if name in table.names:
                if suffix and option is not None and suffix != option:
                    raise ConfigError(f"{source}: column '{name}' is in {suffix} but the unit "
                                      f"option says {option}")
                found, sc = table.names.index(name), (k if suffix else option_scale)
                break
        if found is None:
            raise FormatError(f"{source}: missing column '{s}' (expected one of "
                              f"{', '.join(f'{s}_{u}' if u else s for u in units)})")
        if scale is not None and sc != scale:
            raise FormatError(f"{source}: columns {stem} mix units")
        idx.append(found)
        scale = sc
    return idx, float(scale)


def parse_imu_csv(lines: Iterable[str], source: str = "<imu.csv>",
                  options: ImuCsvOptions = ImuCsvOptions()) -> tuple[Columns, FileReport]:
    """``imu.csv`` text -> ``/imu`` columns (case axes, SI units, UTC ns).

    Raises:
        FormatError: no data, or a required column is missing.
        ConfigError: a column's unit contradicts the unit option; a bad column map.
    """
    skipped: dict[str, int] = {}
    notes: dict[str, int] = {}
    table = _read_table(lines, source, options.columns, skipped, DEFAULT_IMU_COLUMNS)
    v = table.values
    jt = _time_col(table, source)
    a_opt = options.accel_unit.value if options.accel_unit else None
    g_opt = options.gyro_unit.value if options.gyro_unit else None
    ja, sa = _triple(table, ("ax", "ay", "az"), {"mps2": 1.0, "g": STANDARD_GRAVITY_MPS2, "": 0},
                     a_opt, STANDARD_GRAVITY_MPS2 if a_opt == "g" else 1.0, source)
    jg, sg = _triple(table, ("gx", "gy", "gz"),
                     {"radps": 1.0, "degps": math.pi / 180.0, "": 0},
                     g_opt, math.pi / 180.0 if g_opt == "degps" else 1.0, source)
    used = {jt, *ja, *jg}
    req = [jt, *ja, *jg]
    fin = np.all(np.isfinite(v[:, req]), axis=1)
    bump(skipped, "empty or non-finite time, acceleration or rate", int(np.sum(~fin)))
    mag = euler = None
    jm = [_col(table, n) for n in ("mx", "my", "mz")]
    if all(j is not None for j in jm):
        used |= set(jm)  # type: ignore[arg-type]
        mag = v[:, jm]
    jr = [_col(table, f"{n}_rad") for n in ("roll", "pitch", "yaw")]
    jd = [_col(table, f"{n}_deg") for n in ("roll", "pitch", "yaw")]
    if all(j is not None for j in jr):
        used |= set(jr)  # type: ignore[arg-type]
        euler = v[:, jr]
    elif all(j is not None for j in jd):
        used |= set(jd)  # type: ignore[arg-type]
        euler = np.radians(v[:, jd])
    _unused_note(table, used, notes)
    if not math.isfinite(options.time_offset_s):
        raise ConfigError(f"{source}: IMU time offset must be finite, got "
                          f"{options.time_offset_s}")
    t, fin = unix_seconds_to_ns(v[:, jt], fin, skipped, source, table.names[jt],
                                options.time_offset_s, check_range=not options.own_clock)
    if options.time_offset_s:
        notes[f"samples shifted by the IMU time offset {options.time_offset_s:+.3f} s"] = \
            int(fin.sum())
    if options.time_base is TimeBase.GPS:
        t = gps_to_utc_ns(t)
        notes["samples converted from GPS time to UTC"] = int(fin.sum())
    accel, gyro = v[:, ja] * sa, v[:, jg] * sg
    check_accel_unit(accel[fin], source, in_g=sa != 1.0)
    fin &= imu_ok(np.where(fin[:, None], accel, 0.0), np.where(fin[:, None], gyro, 0.0),
                  skipped)
    sel = np.flatnonzero(fin)
    keep = sel[time_order_mask(t[sel], skipped)]
    accel, gyro = accel[keep], gyro[keep]
    mag = None if mag is None else mag[keep]
    euler = None if euler is None else euler[keep]
    if options.axes is ImuAxes.FRD:
        flip = np.array([1.0, -1.0, -1.0])
        accel, gyro = accel * flip, gyro * flip
        mag = None if mag is None else mag * flip
        notes["samples converted from forward-right-down to forward-left-up axes (y, z "
              "negated)"] = len(keep)
        if euler is not None:
            # the unit's own angles are in its NED convention; ours derive from the data
            notes["unit attitude columns not used (forward-right-down angles)"] = len(keep)
            euler = None
    imu = Columns.from_arrays("/imu", t[keep], accel_mps2=accel, gyro_radps=gyro, mag=mag,
                              euler_rad=euler)
    return imu, FileReport(source, "imu-csv", table.lines, len(imu), skipped, notes)


def parse_speed_csv(lines: Iterable[str], source: str = "<speed.csv>"
                    ) -> tuple[list[Columns], FileReport]:
    """``speed.csv`` (``t_s,wheel_mps,radar_mps``, either speed column absent or empty in
    a row) -> ``/vehicle/wheel_speed`` and ``/vehicle/radar_speed`` columns.

    Raises:
        FormatError: no data, no time column, or neither speed column.
    """
    skipped: dict[str, int] = {}
    notes: dict[str, int] = {}
    table = _read_table(lines, source, None, skipped, ("t_s", "wheel_mps", "radar_mps"))
    v = table.values
    jt = _time_col(table, source)
    jw, jr = _col(table, "wheel_mps"), _col(table, "radar_mps")
    if jw is None and jr is None:
        raise FormatError(f"{source}: expected a 'wheel_mps' and/or 'radar_mps' column")
    tfin = np.isfinite(v[:, jt])
    bump(skipped, "empty or non-finite time", int(np.sum(~tfin)))
    t, tfin = unix_seconds_to_ns(v[:, jt], tfin, skipped, source, table.names[jt])
    out: list[Columns] = []
    used = {jt}
    for j, topic, name in ((jw, "/vehicle/wheel_speed", "wheel_mps"),
                           (jr, "/vehicle/radar_speed", "radar_mps")):
        if j is None:
            continue
        used.add(j)
        present = tfin & ~table.empty[:, j]
        ok = present & np.isfinite(v[:, j])
        bump(skipped, f"non-finite {name}", int(np.sum(present & ~ok)))
        # the wheel speed is signed (+ forward), the radar's unsigned
        ok &= speeds_ok(np.where(ok, v[:, j], 0.0), skipped, signed=name == "wheel_mps",
                        what=name)
        sel = np.flatnonzero(ok)
        keep = sel[time_order_mask(t[sel], skipped, f"{name}: ")]
        out.append(Columns.from_arrays(topic, t[keep], speed_mps=v[keep, j]))
    _unused_note(table, used, notes)
    return out, FileReport(source, "speed-csv", table.lines, sum(len(c) for c in out),
                           skipped, notes)


def parse_gps_csv(lines: Iterable[str], source: str = "<gps.csv>",
                  topic: str = "/gps/fix", options: GpsCsvOptions = GpsCsvOptions()
                  ) -> tuple[Columns, Columns, FileReport]:
    """``gps.csv`` (``t_s,lat_deg,lon_deg,alt_m,hdop,vdop,speed_mps,course_deg``; optional
    ``fix_quality, satellites, sigma_east_m, sigma_north_m, sigma_up_m``) -> fix columns on
    ``topic`` and ``/gps/velocity`` columns (rows with speed and course; only when ``topic``
    is ``/gps/fix``). Altitude is ellipsoidal (WGS84), course degrees from true North.
    Instead of ``lat_deg, lon_deg``: ``east_m, north_m`` in ``options.crs``. A file without
    a header is read by ``options.columns``.

    Raises:
        FormatError: no data or a required column missing.
        ConfigError: projected columns without a CRS, or a bad column map.
    """
    skipped: dict[str, int] = {}
    notes: dict[str, int] = {}
    table = _read_table(lines, source, options.columns, skipped)
    if not table.header and not options.columns:
        raise FormatError(f"{source}: a gps.csv needs a header line (t_s,lat_deg,lon_deg,...) "
                          "or a column map (--gps-columns / --reference-columns, e.g. "
                          "t_s,lat_deg,lon_deg,alt_m)")
    v = table.values
    jt = _time_col(table, source)
    projected = _col(table, "lat_deg") is None and _col(table, "east_m") is not None
    req = {}
    for name in ("east_m", "north_m", "alt_m") if projected else ("lat_deg", "lon_deg",
                                                                   "alt_m"):
        j = _col(table, name)
        if j is None:
            raise FormatError(f"{source}: missing column '{name}'")
        req[name] = j
    fin = np.all(np.isfinite(v[:, [jt, *req.values()]]), axis=1)
    bump(skipped, "empty or non-finite time, latitude, longitude or altitude",
         int(np.sum(~fin)))
    if projected:
        if not options.crs:
            raise ConfigError(f"{source}: east_m/north_m columns need their CRS "
                              "(--gps-crs / --reference-crs, e.g. EPSG:32618 for UTM 18N)")
        from agrinav.frames import enu_to_geodetic

        rows = np.flatnonzero(fin)
        geo = enu_to_geodetic(v[rows][:, [req["east_m"], req["north_m"], req["alt_m"]]],
                              options.crs)
        n = v.shape[1]
        v = np.column_stack([v, np.full((v.shape[0], 2), np.nan)])
        v[rows, n], v[rows, n + 1] = geo[:, 0], geo[:, 1]
        req = {"lat_deg": n, "lon_deg": n + 1, "alt_m": req["alt_m"], "east_m": req["east_m"],
               "north_m": req["north_m"]}
        notes[f"positions converted from {options.crs} east/north to latitude/longitude"] = \
            int(rows.size)
    t, t_ok = unix_seconds_to_ns(v[:, jt], np.isfinite(v[:, jt]), skipped, source,
                                 table.names[jt])
    fin &= t_ok
    lat, lon, alt = (np.where(fin, v[:, req[k]], 0.0) for k in ("lat_deg", "lon_deg", "alt_m"))
    fin &= positions_ok(lat, lon, alt, skipped)
    sel = np.flatnonzero(fin)
    keep = sel[time_order_mask(t[sel], skipped)]
    used = {jt, *req.values()}

    def opt(name: str, rows: np.ndarray, fill: float = math.nan) -> np.ndarray:
        j = _col(table, name)
        if j is None:
            return np.full(rows.size, fill)
        used.add(j)
        x = v[rows, j]
        return np.where(np.isfinite(x), x, fill)

    fix = Columns.from_arrays(
        topic, t[keep], latitude_deg=v[keep, req["lat_deg"]],
        longitude_deg=v[keep, req["lon_deg"]], altitude_m=v[keep, req["alt_m"]],
        hdop=opt("hdop", keep), vdop=opt("vdop", keep),
        fix_quality=opt("fix_quality", keep, -1).astype(np.int64),
        satellites=opt("satellites", keep, -1).astype(np.int64),
        sigma_east_m=opt("sigma_east_m", keep), sigma_north_m=opt("sigma_north_m", keep),
        sigma_up_m=opt("sigma_up_m", keep),
    )
    js, jc = _col(table, "speed_mps"), _col(table, "course_deg")
    vt = np.zeros(0, dtype=np.int64)
    speed = course = np.zeros(0)
    if js is not None and jc is not None and topic == "/gps/fix":
        used |= {js, jc}
        ok = t_ok & np.isfinite(v[:, js]) & np.isfinite(v[:, jc])
        present = t_ok & ~(table.empty[:, js] & table.empty[:, jc])
        bump(skipped, "velocity: empty or non-finite speed or course",
             int(np.sum(present & ~ok)))
        ok &= speeds_ok(np.where(ok, v[:, js], 0.0), skipped, signed=False,
                        what="velocity: speed over ground")
        sv = np.flatnonzero(ok)
        kv = sv[time_order_mask(t[sv], skipped, "velocity: ")]
        vt, speed, course = t[kv], v[kv, js], v[kv, jc] % 360.0
    vel = Columns.from_arrays("/gps/velocity", vt, speed_mps=speed, course_deg=course)
    _unused_note(table, used, notes)
    return fix, vel, FileReport(source, "gps-csv", table.lines, len(fix) + len(vel),
                                skipped, notes)


def read_imu_csv(path: str | Path, options: ImuCsvOptions = ImuCsvOptions()
                 ) -> tuple[Columns, FileReport]:
    """Read an ``imu.csv``; see :func:`parse_imu_csv`."""
    return parse_imu_csv(read_text_lines(path), str(path), options)


def read_speed_csv(path: str | Path) -> tuple[list[Columns], FileReport]:
    """Read a ``speed.csv``; see :func:`parse_speed_csv`."""
    return parse_speed_csv(read_text_lines(path), str(path))


def read_gps_csv(path: str | Path, topic: str = "/gps/fix",
                 options: GpsCsvOptions = GpsCsvOptions()) -> tuple[Columns, Columns, FileReport]:
    """Read a ``gps.csv``; see :func:`parse_gps_csv`."""
    return parse_gps_csv(read_text_lines(path), str(path), topic, options)
