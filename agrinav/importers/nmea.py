"""NMEA 0183 decoder: GGA, RMC, VTG, GSA, GST, ZDA from any talker -> run-format columns.

A pure function on text lines (:func:`parse_nmea_lines`); :func:`read_nmea` is the file
edge. Sentences are grouped into epochs by their time of day (a GGA, RMC, GST or ZDA with a
new time starts a new epoch; GSA and VTG carry no time and join the epoch open when they
arrive), so one epoch gives at most one ``/gps/fix`` and one ``/gps/velocity`` message.

What each field comes from:

- latitude, longitude, fix quality, satellites: GGA (fields 2-7).
- ``altitude_m``: ellipsoidal height = GGA field 9 (MSL altitude) + field 11 (geoid
  separation). A GGA without the separation gives the MSL altitude and is counted in the
  report's notes, since the height is then off by the local geoid undulation.
- ``hdop``: GSA field 16 when the epoch has a GSA, else GGA field 8; ``vdop``: GSA field 17.
  Many receivers send GSA only every few epochs, so the last GSA's VDOP is held for
  ``dop_hold_s`` seconds (as gpsd does); after that an epoch without GSA has no VDOP.
- speed (knots -> m/s) and course (degrees clockwise from true North): RMC, else VTG.
- ``sigma_east_m`` / ``sigma_north_m`` / ``sigma_up_m``: GST longitude / latitude /
  altitude error sigmas, when the receiver sends GST.
- the date: RMC (ddmmyy) or ZDA (dd, mm, yyyy). An epoch without either takes the last
  known date, advanced by a day when the time of day wraps past midnight; epochs before the
  first date in the log are dated back from it. ``date`` fixes the date of a log that never
  gives one.

Nothing is dropped silently: bad checksums, wrong field counts, unparsable numbers,
non-NMEA lines, sentences of types not used here, epochs without a fix, velocities without a
course, and epochs whose time goes backwards or repeats are all counted in
:class:`NmeaReport`.

One cohesive thing: the decoder of one format (sentence checks, epoch grouping, dating).
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agrinav.errors import InputError
from agrinav.importers.plausible import (
    TIME_RANGE,
    positions_ok,
    speeds_ok,
    times_in_range,
    year_ok,
)
from agrinav.importers.report import SkipSummary, time_order_mask
from agrinav.runformat import Columns

KNOT_MPS = 1852.0 / 3600.0
DAY_NS = 86_400 * 1_000_000_000
_HALF_DAY_NS = DAY_NS // 2
_EPOCH_ORDINAL = _dt.date(1970, 1, 1).toordinal()

USED_TYPES = ("GGA", "RMC", "VTG", "GSA", "GST", "ZDA")
MAX_SENTENCE_CHARS = 200  # the standard's 82, with room for receivers that exceed it
DUPLICATED_EPOCH = "duplicated epoch (a second sentence of this type with the same time)"
# Accepted field counts (address field included): versions 2.x to 4.x of the standard.
_FIELD_COUNTS = {
    "GGA": (15, 15),
    "RMC": (12, 14),
    "VTG": (9, 10),
    "GSA": (18, 19),
    "GST": (9, 9),
    "ZDA": (7, 7),
}


@dataclass(frozen=True)
class NmeaReport(SkipSummary):
    """What decoding a log found and what it skipped.

    Attributes:
        source: the file (or a label) the lines came from.
        lines: lines read, comments and blank lines included.
        comments: ``#`` comment and blank lines (not counted as skips).
        sentences: sentences of the used types decoded.
        epochs: epochs assembled (distinct times of day in sequence).
        fixes: ``/gps/fix`` messages produced.
        velocities: ``/gps/velocity`` messages produced.
        skipped: count per reason of lines, sentences or epochs that gave no output.
        ignored_types: valid sentences of types this decoder does not use (GSV, GLL, ...).
        notes: counts of kept records with a caveat (altitude from MSL only).
    """

    source: str
    lines: int
    comments: int
    sentences: int
    epochs: int
    fixes: int
    velocities: int
    skipped: Mapping[str, int] = field(default_factory=dict)
    ignored_types: Mapping[str, int] = field(default_factory=dict)
    notes: Mapping[str, int] = field(default_factory=dict)

    def _extra_summary_lines(self) -> list[str]:
        if not self.ignored_types:
            return []
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.ignored_types.items()))
        return [f"{self.source}: ignored sentence types not used: {kinds}"]


class _Bad(Exception):
    """A sentence that cannot be used; the message is the skip reason."""


@dataclass
class _Epoch:
    tod_ns: int
    date_ordinal: int | None = None
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_msl_m: float = math.nan
    geoid_sep_m: float = math.nan
    fix_quality: int = -1
    satellites: int = -1
    hdop_gga: float = math.nan
    hdop_gsa: float = math.nan
    vdop: float = math.nan
    rmc_valid: bool | None = None
    speed_rmc_mps: float = math.nan
    course_rmc_deg: float = math.nan
    speed_vtg_mps: float = math.nan
    course_vtg_deg: float = math.nan
    vtg_valid: bool | None = None
    sigma_east_m: float = math.nan
    sigma_north_m: float = math.nan
    sigma_up_m: float = math.nan
    has_position_sentence: bool = False
    has_gga: bool = False
    has_gst: bool = False


def nmea_checksum(body: str) -> int:
    """XOR of the characters between ``$`` and ``*`` (the NMEA checksum)."""
    c = 0
    for ch in body.encode("ascii", "replace"):
        c ^= ch
    return c


# Number fields: plain decimals of bounded length (float() would also take "1_0", "nan",
# "1e999" and 4,000-digit integers).
_NUMBER = re.compile(r"[+-]?(?:\d{1,12}(?:\.\d{0,12})?|\.\d{1,12})")
_INTEGER = re.compile(r"[+-]?\d{1,9}")


def _num(s: str) -> float:
    if s == "":
        return math.nan
    if not _NUMBER.fullmatch(s):
        raise _Bad("unparsable number")
    return float(s)


def _int(s: str) -> int:
    if s == "":
        return -1
    if not _INTEGER.fullmatch(s):
        raise _Bad("unparsable number")
    return int(s)


def _tod_ns(s: str) -> int:
    """``hhmmss[.sss]`` -> nanoseconds since midnight."""
    head, _, frac = s.partition(".")
    if len(head) != 6 or not head.isdigit() or (frac and not frac.isdigit()):
        raise _Bad("unparsable time")
    h, m, sec = int(head[:2]), int(head[2:4]), int(head[4:6])
    if h > 23 or m > 59 or sec > 60:
        raise _Bad("unparsable time")
    frac_ns = int((frac + "000000000")[:9]) if frac else 0
    return ((h * 60 + m) * 60 + sec) * 1_000_000_000 + frac_ns


def _angle(value: str, hemi: str, deg_digits: int) -> float:
    """``(d)ddmm.mmmm`` plus hemisphere -> signed degrees."""
    if value == "" or hemi == "":
        return math.nan
    head, dot, frac = value.partition(".")
    if not deg_digits + 2 <= len(head) <= deg_digits + 3 or not head.isdigit() or len(
            frac) > 12 or (frac and not frac.isdigit()):
        raise _Bad("unparsable coordinate")
    deg = int(head[:-2])
    minutes = float(head[-2:] + dot + frac)
    if minutes >= 60.0:
        raise _Bad("unparsable coordinate")
    out = deg + minutes / 60.0
    if hemi in ("S", "W"):
        out = -out
    elif hemi not in ("N", "E"):
        raise _Bad("unparsable hemisphere")
    return out


def _date_ordinal(day: int, month: int, year: int) -> int:
    if not year_ok(year):
        raise _Bad(f"date: {TIME_RANGE}")
    try:
        return _dt.date(year, month, day).toordinal()
    except ValueError:
        raise _Bad("unparsable date") from None


class _Decoder:
    """Line-by-line state machine; a per-line Python loop is inherent to text parsing."""

    def __init__(self, require_checksum: bool) -> None:
        self.require_checksum = require_checksum
        self.lines = 0
        self.comments = 0
        self.sentences = 0
        self.skipped: dict[str, int] = {}
        self.ignored: dict[str, int] = {}
        self.notes: dict[str, int] = {}
        self.epochs: list[_Epoch] = []
        self.cur: _Epoch | None = None

    def skip(self, reason: str, n: int = 1) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + n

    def epoch_at(self, tod_ns: int) -> _Epoch:
        if self.cur is None or self.cur.tod_ns != tod_ns:
            self.cur = _Epoch(tod_ns)
            self.epochs.append(self.cur)
        return self.cur

    def feed(self, raw: str) -> None:
        self.lines += 1
        line = raw.strip()
        if not line or line.startswith("#"):
            self.comments += 1
            return
        if not line.isascii():
            self.skip("non-ASCII characters (NMEA is ASCII)")
            return
        if len(line) > MAX_SENTENCE_CHARS:
            self.skip(f"line longer than {MAX_SENTENCE_CHARS} characters (an NMEA sentence "
                      "has at most 82)")
            return
        start = line.find("$")
        if start < 0:
            self.skip("not an NMEA sentence (no '$')")
            return
        line = line[start:]
        star = line.rfind("*")
        if star < 0:
            if self.require_checksum:
                self.skip("no checksum")
                return
            body = line[1:]
        else:
            body = line[1:star]
            given = line[star + 1:star + 3]
            try:
                ok = int(given, 16) == nmea_checksum(body) and len(given) == 2
            except ValueError:
                ok = False
            if not ok:
                self.skip("bad checksum")
                return
        fields = body.split(",")
        addr = fields[0]
        if len(addr) < 5 or not addr.isalnum():
            self.skip("malformed sentence address")
            return
        kind = addr[-3:] if not addr.startswith("P") else addr
        if kind not in _FIELD_COUNTS:
            self.ignored[kind] = self.ignored.get(kind, 0) + 1
            return
        lo, hi = _FIELD_COUNTS[kind]
        if not lo <= len(fields) <= hi:
            want = f"{lo}" if lo == hi else f"{lo}-{hi}"
            self.skip(f"{kind}: wrong field count (expected {want})")
            return
        try:
            getattr(self, "_" + kind.lower())(fields)
        except _Bad as exc:
            self.skip(f"{kind}: {exc}")
            return
        self.sentences += 1

    # ---- one method per sentence type; each raises _Bad with the skip reason

    def _gga(self, f: list[str]) -> None:
        if f[1] == "":
            raise _Bad("no fix (empty time)")
        tod = _tod_ns(f[1])
        quality = _int(f[6])
        lat = _angle(f[2], f[3], 2)
        lon = _angle(f[4], f[5], 3)
        sats = _int(f[7])
        hdop = _num(f[8])
        alt = _num(f[9])
        sep = _num(f[11])
        ep = self.epoch_at(tod)
        if ep.has_gga:
            raise _Bad(DUPLICATED_EPOCH)
        ep.has_position_sentence = ep.has_gga = True
        if quality <= 0 or not (math.isfinite(lat) and math.isfinite(lon)):
            raise _Bad("no fix (quality 0 or empty position)")
        if not math.isfinite(alt):
            raise _Bad("no altitude")
        ep.lat_deg, ep.lon_deg, ep.alt_msl_m, ep.geoid_sep_m = lat, lon, alt, sep
        ep.fix_quality, ep.satellites, ep.hdop_gga = quality, sats, hdop

    def _rmc(self, f: list[str]) -> None:
        if f[1] == "":
            raise _Bad("no fix (empty time)")
        tod = _tod_ns(f[1])
        ep = self.epoch_at(tod)
        if ep.rmc_valid is not None:
            raise _Bad(DUPLICATED_EPOCH)
        ep.has_position_sentence = True
        if f[9]:
            d = f[9]
            if len(d) != 6 or not d.isdigit():
                raise _Bad("unparsable date")
            yy = int(d[4:6])
            ep.date_ordinal = _date_ordinal(int(d[:2]), int(d[2:4]),
                                            2000 + yy if yy < 80 else 1900 + yy)
        speed = _num(f[7]) * KNOT_MPS
        course = _num(f[8])
        mode = f[12] if len(f) > 12 else ""
        valid = f[2] == "A" and mode != "N"
        ep.rmc_valid = valid
        if not valid:
            raise _Bad("no fix (status V)")
        ep.speed_rmc_mps, ep.course_rmc_deg = speed, course

    def _vtg(self, f: list[str]) -> None:
        if self.cur is None:
            raise _Bad("no epoch time yet")
        course = _num(f[1])
        knots = _num(f[5])
        kmh = _num(f[7])
        speed = knots * KNOT_MPS if math.isfinite(knots) else kmh / 3.6
        mode = f[9] if len(f) > 9 else ""
        ep = self.cur
        if ep.vtg_valid is not None:
            raise _Bad(DUPLICATED_EPOCH)
        ep.vtg_valid = mode != "N"
        if mode == "N":
            raise _Bad("no fix (mode N)")
        ep.speed_vtg_mps, ep.course_vtg_deg = speed, course

    def _gsa(self, f: list[str]) -> None:
        if self.cur is None:
            raise _Bad("no epoch time yet")
        fix_type = _int(f[2])
        hdop = _num(f[16])
        vdop = _num(f[17])
        if fix_type < 2:
            raise _Bad("no fix (fix type 1)")
        self.cur.hdop_gsa, self.cur.vdop = hdop, vdop

    def _gst(self, f: list[str]) -> None:
        if f[1] == "":
            raise _Bad("no time")
        ep = self.epoch_at(_tod_ns(f[1]))
        if ep.has_gst:
            raise _Bad(DUPLICATED_EPOCH)
        ep.has_gst = True
        ep.sigma_north_m = _num(f[6])
        ep.sigma_east_m = _num(f[7])
        ep.sigma_up_m = _num(f[8])

    def _zda(self, f: list[str]) -> None:
        if f[1] == "" or f[2] == "" or f[3] == "" or f[4] == "":
            raise _Bad("no time or date")
        tod = _tod_ns(f[1])
        ordinal = _date_ordinal(_int(f[2]), _int(f[3]), _int(f[4]))
        self.epoch_at(tod).date_ordinal = ordinal


def _date_epochs(epochs: list[_Epoch], default_ordinal: int | None) -> list[int | None]:
    """Date of every epoch: its own, else carried forward (midnight rollover: the time of
    day falling by more than half a day), and before the first known date carried back."""
    out: list[int | None] = [None] * len(epochs)
    cur: int | None = default_ordinal
    cur_tod = epochs[0].tod_ns if epochs else 0
    first_known = None
    for i, ep in enumerate(epochs):
        if ep.date_ordinal is not None:
            cur, cur_tod = ep.date_ordinal, ep.tod_ns
            if first_known is None:
                first_known = i
        elif cur is not None:
            if ep.tod_ns < cur_tod - _HALF_DAY_NS:
                cur += 1
            elif ep.tod_ns > cur_tod + _HALF_DAY_NS:
                cur -= 1  # a late sentence of the previous day
            cur_tod = ep.tod_ns
        out[i] = cur
    if default_ordinal is None and first_known is not None:
        cur = epochs[first_known].date_ordinal
        cur_tod = epochs[first_known].tod_ns
        for i in range(first_known - 1, -1, -1):
            tod = epochs[i].tod_ns
            if tod > cur_tod + _HALF_DAY_NS:
                cur -= 1  # type: ignore[operator]
            elif tod < cur_tod - _HALF_DAY_NS:
                cur += 1  # type: ignore[operator]
            cur_tod = tod
            out[i] = cur
    return out


def parse_nmea_lines(
    lines: Iterable[str],
    source: str = "<nmea>",
    date: _dt.date | None = None,
    require_checksum: bool = True,
    dop_hold_s: float = 10.0,
) -> tuple[Columns, Columns, NmeaReport]:
    """Decode NMEA 0183 text into ``/gps/fix`` and ``/gps/velocity`` columns.

    Args:
        lines: the log's text lines (any line endings; ``#`` lines are comments).
        source: name used in the report (the file name).
        date: UTC date for a log that never sends RMC or ZDA (default: such epochs are
            skipped and counted).
        require_checksum: skip sentences without ``*hh`` (default); when False they are
            accepted unchecked.
        dop_hold_s: how long the last GSA's VDOP stands for epochs without a GSA, s.

    Returns:
        (fix columns, velocity columns, report). Times are UNIX ns (UTC), strictly
        increasing; latitude/longitude in degrees, altitude ellipsoidal in m, speed in m/s,
        course in degrees clockwise from true North.
    """
    dec = _Decoder(require_checksum)
    for line in lines:
        dec.feed(line)
    epochs = dec.epochs
    default = date.toordinal() if date is not None else None
    dates = _date_epochs(epochs, default)

    # epochs with an output and a date, then the time-order rule over all of them at once
    cands: list[tuple[_Epoch, int, bool, float, float]] = []
    skip = dec.skip
    for ep, ordinal in zip(epochs, dates, strict=True):
        has_fix = math.isfinite(ep.lat_deg)
        speed = ep.speed_rmc_mps if ep.rmc_valid else math.nan
        course = ep.course_rmc_deg if ep.rmc_valid else math.nan
        # VTG fills in what RMC left empty, unless the epoch's RMC said "no fix"
        vtg_ok = bool(ep.vtg_valid) and ep.rmc_valid is not False
        if not math.isfinite(speed) and vtg_ok:
            speed = ep.speed_vtg_mps
        if not math.isfinite(course) and vtg_ok:
            course = ep.course_vtg_deg
        if not has_fix and not (math.isfinite(speed) and math.isfinite(course)):
            if not ep.has_position_sentence:
                skip("epoch: no position sentence (only ZDA/GST)")
            continue
        if ordinal is None:
            skip("epoch: no date (no RMC/ZDA in the log; give the date)")
            continue
        cands.append((ep, (ordinal - _EPOCH_ORDINAL) * DAY_NS + ep.tod_ns, has_fix, speed,
                      course))
    epoch_skips: dict[str, int] = {}
    t_all = np.array([c[1] for c in cands], dtype=np.int64)
    kept = times_in_range(t_all, epoch_skips)
    sel = np.flatnonzero(kept)
    kept[sel] = time_order_mask(t_all[sel], epoch_skips)
    fix_ok = np.array([c[2] for c in cands], dtype=bool)
    pos = np.array([(c[0].lat_deg, c[0].lon_deg, c[0].alt_msl_m) for c in cands],
                   dtype=np.float64).reshape(-1, 3)
    fix_ok &= positions_ok(*np.where(kept[:, None] & fix_ok[:, None], pos, 0.0).T, epoch_skips)
    spd = np.array([c[3] for c in cands], dtype=np.float64)
    vel_ok = speeds_ok(np.where(kept, spd, np.nan), epoch_skips, signed=False,
                       what="speed over ground")
    for reason, n in epoch_skips.items():
        skip(f"epoch: {reason}", n)

    fix_rows: list[tuple] = []
    vel_rows: list[tuple[int, float, float]] = []
    hold_ns = int(dop_hold_s * 1e9)
    gsa_t, gsa_vdop = None, math.nan
    for (ep, t_ns, _, speed, course), k, f_ok, v_ok in zip(cands, kept.tolist(),
                                                          fix_ok.tolist(), vel_ok.tolist(),
                                                          strict=True):
        if not k:
            continue
        has_vel = v_ok and math.isfinite(speed) and math.isfinite(course)
        vdop = ep.vdop
        if math.isfinite(vdop):
            gsa_t, gsa_vdop = t_ns, vdop
        elif gsa_t is not None and t_ns - gsa_t <= hold_ns:
            vdop = gsa_vdop
        if f_ok:
            alt = ep.alt_msl_m
            if math.isfinite(ep.geoid_sep_m):
                alt += ep.geoid_sep_m
            else:
                dec.notes["fixes without geoid separation (altitude_m is MSL)"] = (
                    dec.notes.get("fixes without geoid separation (altitude_m is MSL)", 0) + 1)
            hdop = ep.hdop_gsa if math.isfinite(ep.hdop_gsa) else ep.hdop_gga
            fix_rows.append((t_ns, ep.lat_deg, ep.lon_deg, alt, hdop, vdop,
                             ep.fix_quality, ep.satellites, ep.sigma_east_m,
                             ep.sigma_north_m, ep.sigma_up_m))
        elif ep.has_position_sentence and not math.isfinite(ep.lat_deg):
            skip("epoch: velocity without a GGA fix (fix not written)")
        if has_vel:
            vel_rows.append((t_ns, speed, course % 360.0))
        elif math.isfinite(speed) and v_ok:
            skip("epoch: speed without course (velocity not written)")

    fix = fix_columns("/gps/fix", fix_rows)
    vel = Columns.from_arrays(
        "/gps/velocity",
        [r[0] for r in vel_rows],
        speed_mps=np.array([r[1] for r in vel_rows], dtype=np.float64),
        course_deg=np.array([r[2] for r in vel_rows], dtype=np.float64),
    )
    report = NmeaReport(
        source=source, lines=dec.lines, comments=dec.comments, sentences=dec.sentences,
        epochs=len(epochs), fixes=len(fix), velocities=len(vel), skipped=dict(dec.skipped),
        ignored_types=dict(dec.ignored), notes=dict(dec.notes),
    )
    return fix, vel, report


def fix_columns(topic: str, rows: list[tuple]) -> Columns:
    """GnssFix columns from rows (t_ns, lat, lon, alt, hdop, vdop, quality, satellites,
    sigma_east, sigma_north, sigma_up)."""
    a = np.array([r[1:] for r in rows], dtype=np.float64).reshape(len(rows), 10)
    return Columns.from_arrays(
        topic,
        np.array([r[0] for r in rows], dtype=np.int64),
        latitude_deg=a[:, 0], longitude_deg=a[:, 1], altitude_m=a[:, 2],
        hdop=a[:, 3], vdop=a[:, 4],
        fix_quality=a[:, 5].astype(np.int64), satellites=a[:, 6].astype(np.int64),
        sigma_east_m=a[:, 7], sigma_north_m=a[:, 8], sigma_up_m=a[:, 9],
    )


def read_text_lines(path: str | Path) -> list[str]:
    """A text file's lines (UTF-8, a leading byte-order mark dropped); undecodable bytes
    become U+FFFD, so a sentence holding them fails its checksum."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a file")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None
    return text.removeprefix("\ufeff").splitlines()


def read_nmea(
    path: str | Path, date: _dt.date | None = None, require_checksum: bool = True,
    dop_hold_s: float = 10.0,
) -> tuple[Columns, Columns, NmeaReport]:
    """Decode an NMEA 0183 log file; see :func:`parse_nmea_lines`.

    Raises:
        InputError: the file is missing or unreadable.
    """
    return parse_nmea_lines(read_text_lines(path), source=str(path), date=date,
                            require_checksum=require_checksum, dop_hold_s=dop_hold_s)
