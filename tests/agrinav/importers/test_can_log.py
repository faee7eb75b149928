"""ISOBUS / J1939 CAN logs in: candump, Vector ASC and BLF files written by python-can,
read back through ``agrinav import --can`` within the parameters' resolution."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from agrinav.cli import main
from agrinav.errors import FormatError, InputError
from agrinav.importers.can_log import (
    PGN_CCVS1,
    PGN_GROUND,
    PGN_WHEEL,
    can_id_of,
    encode_ccvs1,
    encode_speed_distance,
    pgn_of,
    read_can_log,
)
from agrinav.runformat import read_run

T0_S = 1_747_296_000.0  # 2025-05-15 08:00:00 UTC
WRITERS = {".log": can.CanutilsLogWriter, ".asc": can.ASCWriter, ".blf": can.BLFWriter}


def _write(path, frames):
    """frames: (t_s, can_id, data bytes)."""
    with WRITERS[path.suffix](str(path)) as w:
        for t, cid, data in frames:
            w.on_message_received(can.Message(timestamp=t, arbitration_id=cid,
                                              is_extended_id=True, data=data, channel=0))
    return path


def _tractor_frames(n: int = 50):
    """10 Hz: wheel speed from the TECU (SA 0xF0) forward then reverse, radar (SA 0xF0),
    one 'not available' and one 'error' wheel frame, a second wheel sender (SA 0x80), and
    CCVS1 and unrelated traffic."""
    rng = np.random.default_rng(3)
    wheel = np.round(rng.uniform(0.5, 3.5, n), 3)
    radar = np.round(rng.uniform(0.5, 3.5, n), 3)
    frames = []
    for k in range(n):
        t = T0_S + 0.1 * k
        direction = 1 if k < n // 2 else 0
        data = encode_speed_distance(wheel[k], direction)
        if k == 5:
            data = b"\xff\xff" + data[2:]  # speed not available
        if k == 6:
            data = data[:7] + bytes([0xFC | 2])  # direction error
        frames.append((t, can_id_of(PGN_WHEEL, 0xF0), data))
        frames.append((t + 0.001, can_id_of(PGN_GROUND, 0xF0), encode_speed_distance(radar[k])))
        frames.append((t + 0.002, can_id_of(PGN_CCVS1, 0x00), encode_ccvs1(9.9)))
        frames.append((t + 0.003, can_id_of(61444, 0x00), bytes(8)))  # EEC1: not a speed
        if k % 10 == 0:
            frames.append((t + 0.004, can_id_of(PGN_WHEEL, 0x80), encode_speed_distance(7.0)))
    return frames, wheel, radar


def test_pgn_and_identifier_arithmetic():
    assert pgn_of(0x0CFE4801) == PGN_WHEEL and pgn_of(0x18FEF100) == PGN_CCVS1
    assert pgn_of(0x18EAFF00) == 0xEA00  # PDU1: the destination byte is not the PGN
    assert can_id_of(PGN_GROUND, 0x2A) & 0xFF == 0x2A and pgn_of(can_id_of(PGN_GROUND, 1)) \
        == PGN_GROUND


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_speeds_round_trip_within_resolution(suffix, tmp_path):
    frames, wheel, radar = _tractor_frames()
    log = _write(tmp_path / f"tractor{suffix}", frames)
    out = tmp_path / "r.mcap"
    assert main(["import", "--can", str(log), "-o", str(out), "-q"]) == 0
    run = read_run(out)
    w = run["/vehicle/wheel_speed"]
    sign = np.where(np.arange(50) < 25, 1.0, -1.0)
    want = np.delete(sign * wheel, [5, 6])  # not available, error
    assert len(w) == 48
    np.testing.assert_allclose(w["speed_mps"], want, atol=0.0005 + 1e-9)  # 0.001 m/s/bit
    r = run["/vehicle/radar_speed"]
    np.testing.assert_allclose(r["speed_mps"], radar, atol=0.0005 + 1e-9)
    np.testing.assert_allclose(w.t_s - w.t_s[0], np.delete(np.arange(50) * 0.1, [5, 6]),
                               atol=1e-3)
    assert abs(w.t_ns[0] * 1e-9 - T0_S) < 1e-3 or suffix == ".asc"  # ASC: local-time header
    doc = json.loads(run.metadata["agrinav.import"]["json"])
    skipped = {d["reason"]: d["count"] for d in doc["skipped"]}
    notes = {d["note"]: d["count"] for d in doc["notes"]}
    assert skipped["wheel-based speed (PGN 65096): speed not available or error (raw above "
                   "0xFAFF)"] == 1
    assert skipped["wheel-based speed (PGN 65096): direction says error"] == 1
    assert any("2 senders, source address 240 used" in n for n in notes)
    assert any("CCVS1" in n and "not used" in n for n in notes)


def test_source_address_and_the_ccvs1_fallback(tmp_path):
    frames, _, _ = _tractor_frames()
    log = _write(tmp_path / "t.log", frames)
    got = read_can_log(log, source_address=0x80)
    (w,) = [c for c in got.columns if c.topic == "/vehicle/wheel_speed"]
    assert len(w) == 5 and np.allclose(w["speed_mps"], 7.0)
    assert got.sources == {PGN_WHEEL: 0x80}  # the radar has no sender 0x80
    truck = _write(tmp_path / "truck.log", [(T0_S + 0.02 * k, can_id_of(PGN_CCVS1, 0),
                                            encode_ccvs1(0.25 * k)) for k in range(40)])
    got = read_can_log(truck)
    (w,) = got.columns
    np.testing.assert_allclose(w["speed_mps"], 0.25 * np.arange(40), atol=0.5 / 256 / 3.6)
    assert got.report.notes["CCVS1 (PGN 65265): wheel speed without direction (unsigned)"] \
        == 40


def test_bad_can_logs_are_clear(tmp_path, capsys):
    txt = tmp_path / "x.txt"
    txt.write_text("(1.0) can0 18FE4801#0000000000000000\n")
    with pytest.raises(InputError, match="unknown CAN log type"):
        read_can_log(txt)
    nothing = _write(tmp_path / "other.log", [(T0_S, can_id_of(61444, 0), bytes(8))])
    with pytest.raises(FormatError, match="no wheel- or ground-based speed"):
        read_can_log(nothing)
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"LOGG not really a blf file" * 4)
    assert main(["import", "--can", str(junk), "-o", str(tmp_path / "r.mcap")]) == 2
    assert "no CAN frames in the log" in capsys.readouterr().err
    assert main(["import", "--can", str(nothing), "--can-source", "300", "-o",
                 str(tmp_path / "r.mcap")]) == 2
    assert not (tmp_path / "r.mcap").exists()


def test_damaged_blf_and_implausible_times_found_by_the_fuzz(tmp_path):
    # python-can's BLF reader raises its own errors (header, container, zlib) on a damaged
    # file: each is the one FormatError, never a traceback
    good = _write(tmp_path / "good.blf", _tractor_frames(5)[0]).read_bytes()
    for name, data in (("empty.blf", b""), ("cut.blf", good[:80]),
                       ("bad-zlib.blf", good[:150] + bytes(len(good) - 150))):
        bad = tmp_path / name
        bad.write_bytes(data)
        with pytest.raises(FormatError, match="not a readable CAN log|no CAN frames"):
            read_can_log(bad)
    # a timestamp outside 1980-2100 (a relative clock, a damaged field) is skipped and
    # counted, not turned into an overflowed int64 time
    wheel = (can_id_of(PGN_WHEEL, 0xF0), encode_speed_distance(1.0))
    # (in time order: python-can's candump writer clamps a time going backwards)
    frames = [(3e8, *wheel)] + [(T0_S + 0.1 * k, *wheel) for k in range(5)] + [(5e9, *wheel)]
    got = read_can_log(_write(tmp_path / "times.log", frames))
    assert got.report.skipped["wheel-based speed (PGN 65096): time before 1980 or after 2100"] == 2
    assert len(got.columns[0]) == 5
