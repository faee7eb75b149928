"""NMEA writer: checksums, field layout, round trip through the importer's decoder."""

from __future__ import annotations

import datetime
import math

import numpy as np
import pytest

from agrinav.importers.nmea import parse_nmea_lines
from agrinav.online.nmea_out import GgaQuality, OutputFix, checksum, gga, nmea_block, rmc, vtg

T_NS = 1_765_620_000_000_000_000 + 45_670_000_000  # 2025-12-13 10:00:45.67 UTC


def test_checksum_of_the_textbook_gga():
    body = "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
    assert checksum(body) == "47"


@pytest.mark.parametrize("sentence_fn", [gga, rmc, vtg])
def test_every_sentence_carries_a_valid_checksum_and_crlf(sentence_fn):
    s = sentence_fn(OutputFix(T_NS, 60.5, 22.25, 31.0, 1.5, 271.0, GgaQuality.GPS, 9, 0.8))
    assert s.startswith("$GP") and s.endswith("\r\n")
    body, cs = s[1:-2].split("*")
    x = 0
    for ch in body.encode():
        x ^= ch
    assert cs == f"{x:02X}"


def test_gga_fields():
    s = gga(OutputFix(T_NS, -33.5, -70.75, 512.25, 0.0, 0.0, GgaQuality.DEAD_RECKONING, 7, 1.3))
    f = s.split("*")[0].split(",")
    assert f[0] == "$GPGGA" and f[1] == "100045.67"
    assert f[2] == "3330.0000000" and f[3] == "S"
    assert f[4] == "07045.0000000" and f[5] == "W"
    assert f[6] == "6" and f[7] == "07" and f[8] == "1.3"
    assert f[9] == "512.250" and f[11] == "0.0"  # ellipsoidal height, separation 0
    assert len(f) == 15


@pytest.mark.parametrize("lat,lon", [(60.123456789, 24.987654321), (-12.999999999, -0.000001),
                                     (0.5, 179.99999999), (45.0, 7.0)])
@pytest.mark.parametrize("quality", [GgaQuality.GPS, GgaQuality.DGPS,
                                     GgaQuality.DEAD_RECKONING])
def test_round_trip_through_the_importer(lat, lon, quality):
    fixes = [OutputFix(T_NS + k * 100_000_000, lat, lon, 41.5 + k, 3.25, (359.5 + 40 * k) % 360,
                       quality, 11, 0.7) for k in range(3)]
    text = b"".join(nmea_block(f) for f in fixes).decode("ascii")
    fix, vel, report = parse_nmea_lines(text.splitlines())
    assert report.total_skipped == 0 and len(fix) == 3 and len(vel) == 3
    np.testing.assert_array_equal(fix.t_ns, [f.t_ns // 10_000_000 * 10_000_000 for f in fixes])
    # 7 decimals of minutes: better than 0.2 mm
    np.testing.assert_allclose(fix["latitude_deg"], lat, atol=2e-9)
    np.testing.assert_allclose(fix["longitude_deg"], lon, atol=2e-9)
    np.testing.assert_allclose(fix["altitude_m"], [f.alt_m for f in fixes], atol=1e-3)
    assert list(fix["fix_quality"]) == [int(quality)] * 3
    assert list(fix["satellites"]) == [11] * 3
    np.testing.assert_allclose(fix["hdop"], 0.7)
    np.testing.assert_allclose(vel["speed_mps"], 3.25, atol=1e-4)
    np.testing.assert_allclose(vel["course_deg"], [f.course_deg for f in fixes], atol=0.006)


def test_minutes_that_round_to_sixty_carry_into_the_degrees():
    s = gga(OutputFix(T_NS, 10.999999999999, 20.0, 0.0, 0.0, 0.0, GgaQuality.GPS))
    assert ",1100.0000000,N," in s
    fix, _, _ = parse_nmea_lines([s], date=datetime.date(2025, 12, 13))
    assert math.isclose(fix["latitude_deg"][0], 11.0, abs_tol=1e-9)


def test_invalid_fix_has_no_position_and_the_decoder_reports_no_fix():
    block = nmea_block(OutputFix(T_NS, 0.0, 0.0, 0.0, 0.0, 0.0, GgaQuality.INVALID))
    lines = block.decode().splitlines()
    assert lines[0].split(",")[2:7] == ["", "", "", "", "0"]
    assert lines[1].split(",")[2] == "V"
    fix, vel, _ = parse_nmea_lines(lines)
    assert len(fix) == 0 and len(vel) == 0


def test_unknown_hdop_and_satellites_are_empty_fields():
    f = gga(OutputFix(T_NS, 1.0, 1.0, 0.0, 0.0, 0.0, GgaQuality.GPS)).split(",")
    assert f[7] == "" and f[8] == ""
