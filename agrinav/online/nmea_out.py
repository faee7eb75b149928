"""NMEA 0183 output for guidance software: GGA, RMC and VTG sentences with checksums.

Pure functions: an :class:`OutputFix` (one fused position, already in WGS84) becomes the
text of three sentences. What the fields hold:

- GGA: UTC time, latitude/longitude (minutes with 7 decimals, 0.2 mm), the fix quality
  (:class:`GgaQuality`: 6 while dead reckoning through a GPS outage), satellites and HDOP of
  the receiver's last fix, and the height. There is no geoid model on board, so field 9
  holds the *ellipsoidal* height and field 11 (geoid separation) is written as 0.0: a
  reader that adds the two (as the NMEA standard says) gets our ellipsoidal height back.
- RMC: status A (valid) or V, speed over ground in knots, course over ground in degrees
  clockwise from true North, the date, and the NMEA 2.3 mode (A autonomous, D differential,
  E estimated/dead reckoning, N not valid).
- VTG: course (true), speed in knots and km/h, the same mode letter.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from enum import IntEnum

KNOT_MPS = 1852.0 / 3600.0
TALKER = "GP"  # what gpsd and most guidance software accept without configuration


class GgaQuality(IntEnum):
    """GGA fix quality codes written by the online mode."""

    INVALID = 0
    GPS = 1
    DGPS = 2
    DEAD_RECKONING = 6


_MODE_LETTER = {
    GgaQuality.INVALID: "N",
    GgaQuality.GPS: "A",
    GgaQuality.DGPS: "D",
    GgaQuality.DEAD_RECKONING: "E",
}


@dataclass(frozen=True)
class OutputFix:
    """One position to send.

    Attributes:
        t_ns: the estimate's time, UNIX ns (UTC).
        lat_deg, lon_deg: WGS84 latitude and longitude, deg.
        alt_m: ellipsoidal height, m.
        speed_mps: speed over ground, m/s (>= 0).
        course_deg: course over ground, deg clockwise from true North, [0, 360).
        quality: GGA fix quality.
        satellites: satellites of the receiver's last fix (-1 unknown).
        hdop: HDOP of the receiver's last fix (NaN unknown).
    """

    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    speed_mps: float
    course_deg: float
    quality: GgaQuality
    satellites: int = -1
    hdop: float = math.nan


def checksum(body: str) -> str:
    """The two upper-case hex digits of the XOR of ``body`` (text between ``$`` and ``*``)."""
    c = 0
    for b in body.encode("ascii"):
        c ^= b
    return f"{c:02X}"


def sentence(body: str) -> str:
    """``$body*CS`` followed by CR LF."""
    return f"${body}*{checksum(body)}\r\n"


def _utc(t_ns: int) -> _dt.datetime:
    return _dt.datetime(1970, 1, 1) + _dt.timedelta(microseconds=t_ns // 1000)


def _hhmmss(t_ns: int) -> str:
    d = _utc(t_ns)
    cs = (t_ns // 10_000_000) % 100  # hundredths of a second, truncated like receivers do
    return f"{d.hour:02d}{d.minute:02d}{d.second:02d}.{cs:02d}"


def _lat(lat_deg: float) -> str:
    a = abs(lat_deg)
    deg = int(a)
    minutes = (a - deg) * 60.0
    if round(minutes, 7) >= 60.0:  # 59.99999999 would print as 60.0000000
        deg, minutes = deg + 1, 0.0
    return f"{deg:02d}{minutes:010.7f},{'N' if lat_deg >= 0 else 'S'}"


def _lon(lon_deg: float) -> str:
    a = abs(lon_deg)
    deg = int(a)
    minutes = (a - deg) * 60.0
    if round(minutes, 7) >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:03d}{minutes:010.7f},{'E' if lon_deg >= 0 else 'W'}"


def _opt(value: float, fmt: str) -> str:
    return format(value, fmt) if math.isfinite(value) else ""


def gga(fix: OutputFix) -> str:
    """The GGA sentence of ``fix`` (CR LF terminated)."""
    sats = f"{min(fix.satellites, 99):02d}" if fix.satellites >= 0 else ""
    if fix.quality == GgaQuality.INVALID:
        pos = ",,,"
        alt = ",M,,M"
    else:
        pos = f"{_lat(fix.lat_deg)},{_lon(fix.lon_deg)}"
        alt = f"{fix.alt_m:.3f},M,0.0,M"
    body = (f"{TALKER}GGA,{_hhmmss(fix.t_ns)},{pos},{int(fix.quality)},{sats},"
            f"{_opt(fix.hdop, '.1f')},{alt},,")
    return sentence(body)


def rmc(fix: OutputFix) -> str:
    """The RMC sentence of ``fix`` (NMEA 2.3 with the mode letter)."""
    d = _utc(fix.t_ns)
    mode = _MODE_LETTER[fix.quality]
    if fix.quality == GgaQuality.INVALID:
        body = f"{TALKER}RMC,{_hhmmss(fix.t_ns)},V,,,,,,,{d:%d%m%y},,,{mode}"
    else:
        body = (f"{TALKER}RMC,{_hhmmss(fix.t_ns)},A,{_lat(fix.lat_deg)},{_lon(fix.lon_deg)},"
                f"{fix.speed_mps / KNOT_MPS:.4f},{fix.course_deg % 360.0:.2f},{d:%d%m%y},,,"
                f"{mode}")
    return sentence(body)


def vtg(fix: OutputFix) -> str:
    """The VTG sentence of ``fix`` (NMEA 2.3 with the mode letter)."""
    mode = _MODE_LETTER[fix.quality]
    if fix.quality == GgaQuality.INVALID:
        return sentence(f"{TALKER}VTG,,T,,M,,N,,K,{mode}")
    return sentence(f"{TALKER}VTG,{fix.course_deg % 360.0:.2f},T,,M,"
                    f"{fix.speed_mps / KNOT_MPS:.4f},N,{fix.speed_mps * 3.6:.4f},K,{mode}")


def nmea_block(fix: OutputFix) -> bytes:
    """GGA, RMC and VTG of one fix as ASCII bytes, in that order."""
    return (gga(fix) + rmc(fix) + vtg(fix)).encode("ascii")
