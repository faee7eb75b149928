"""ISOBUS / J1939 CAN logs -> vehicle speeds, through ``python-can``'s log readers
(candump ``-L`` ``.log``, Vector ``.asc`` and ``.blf``).

Parameter groups read (29-bit identifiers; PGN = bits 8-25 of the identifier, the low byte
of a PDU1 PGN being the destination; source address = the low 8 bits):

- ISO 11783-7 **wheel-based speed and distance**, PGN 65096 (0xFE48): bytes 1-2 speed,
  0.001 m/s per bit (0-64.255 m/s); byte 8 bits 1-2 the wheel-based machine direction
  (00 reverse, 01 forward, 10 error, 11 not available) -> ``/vehicle/wheel_speed``, signed
  (+ forward, - reverse).
- ISO 11783-7 **ground-based speed and distance**, PGN 65097 (0xFE49), the radar: the same
  layout -> ``/vehicle/radar_speed`` (unsigned, as the run format keeps the radar).
- J1939 **CCVS1**, PGN 65265 (0xFEF1): bytes 2-3 wheel-based vehicle speed, 1/256 km/h per
  bit (0-250.996 km/h), no direction -> ``/vehicle/wheel_speed`` only when the log has no
  PGN 65096 from the chosen source (a truck-style fallback), unsigned.

Raw values above the valid range are J1939's "error" (0xFE00-0xFEFF) or "not available"
(0xFF00-0xFFFF) and are skipped and counted; so is a direction field saying error; a
direction "not available" keeps the speed unsigned, counted. Several senders of one PGN:
the source address is chosen with ``source_address`` (default: the one that sent most,
noted). Times: the log's timestamps (UNIX s; an ASC file's, from its header date, which
python-can reads as local time).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agrinav.errors import FormatError, InputError
from agrinav.importers.plausible import MAX_T_S, MIN_T_S, TIME_RANGE
from agrinav.importers.report import FileReport, bump, time_order_mask
from agrinav.runformat import Columns

PGN_WHEEL = 65096
PGN_GROUND = 65097
PGN_CCVS1 = 65265
MAX_VALID_16 = 0xFAFF  # J1939 2-byte parameters: valid up to 64255
WHEEL_MPS_PER_BIT = 0.001
CCVS1_KMH_PER_BIT = 1.0 / 256.0
_DIR_REVERSE, _DIR_FORWARD, _DIR_ERROR, _DIR_NA = 0, 1, 2, 3
SUFFIXES = (".log", ".asc", ".blf")
_NAMES = {PGN_WHEEL: "wheel-based speed (PGN 65096)",
          PGN_GROUND: "ground-based speed (PGN 65097)", PGN_CCVS1: "CCVS1 (PGN 65265)"}


def pgn_of(can_id: int) -> int:
    """The PGN of a 29-bit identifier (the destination byte of a PDU1 PGN cleared)."""
    pgn = (int(can_id) >> 8) & 0x3FFFF
    if ((pgn >> 8) & 0xFF) < 240:
        pgn &= 0x3FF00
    return pgn


def can_id_of(pgn: int, source_address: int, priority: int = 3) -> int:
    """The 29-bit identifier of a PDU2 (broadcast) PGN from ``source_address``."""
    return (priority & 0x7) << 26 | (pgn & 0x3FFFF) << 8 | (source_address & 0xFF)


def encode_speed_distance(speed_mps: float, direction: int = _DIR_FORWARD,
                          distance_m: float = 0.0) -> bytes:
    """The 8 data bytes of PGN 65096/65097 (|speed| in 0.001 m/s, distance in 0.001 m,
    direction 0 reverse / 1 forward / 3 not available); the writer side, for tests and
    simulated logs."""
    raw = min(int(round(abs(speed_mps) / WHEEL_MPS_PER_BIT)), MAX_VALID_16)
    dist = int(round(distance_m / 0.001)) & 0xFFFFFFFF
    return (raw.to_bytes(2, "little") + dist.to_bytes(4, "little") + b"\xff"
            + bytes([0xFC | (direction & 0x3)]))


def encode_ccvs1(speed_mps: float) -> bytes:
    """The 8 data bytes of CCVS1 with the wheel-based vehicle speed (others not available)."""
    raw = min(int(round(abs(speed_mps) * 3.6 / CCVS1_KMH_PER_BIT)), MAX_VALID_16)
    return b"\xff" + raw.to_bytes(2, "little") + b"\xff" * 5


@dataclass(frozen=True)
class CanImport:
    """What :func:`read_can_log` read: the speed columns, the report, and per PGN the
    source address used."""

    columns: tuple[Columns, ...]
    report: FileReport
    sources: dict[int, int]


def _frames(path: Path) -> Iterable[tuple[float, int, bool, bytes]]:
    import can

    if path.suffix.lower() == ".asc":
        reader = can.ASCReader(str(path), relative_timestamp=False)
    else:
        reader = can.LogReader(str(path))
    for m in reader:
        if m.is_error_frame or m.is_remote_frame:
            continue
        yield float(m.timestamp), int(m.arbitration_id), bool(m.is_extended_id), bytes(m.data)


def decode_speed_distance(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 8) data bytes of PGN 65096/65097 -> (unsigned speed m/s with NaN where not
    valid, direction code 0-3)."""
    raw = data[:, 0].astype(np.int64) | (data[:, 1].astype(np.int64) << 8)
    speed = np.where(raw <= MAX_VALID_16, raw * WHEEL_MPS_PER_BIT, np.nan)
    return speed, data[:, 7].astype(np.int64) & 0x3


def decode_ccvs1(data: np.ndarray) -> np.ndarray:
    """(N, 8) data bytes of CCVS1 -> wheel-based vehicle speed, m/s (NaN where not valid)."""
    raw = data[:, 1].astype(np.int64) | (data[:, 2].astype(np.int64) << 8)
    return np.where(raw <= MAX_VALID_16, raw * CCVS1_KMH_PER_BIT / 3.6, np.nan)


def _parse_errors() -> tuple[type[BaseException], ...]:
    """What python-can's readers raise on a damaged log (a BLF's header, container or
    zlib stream; a text line's fields)."""
    from can.io.blf import BLFParseError

    return (ValueError, OSError, EOFError, IndexError, KeyError, TypeError, struct.error,
            zlib.error, BLFParseError)


def read_can_log(path: str | Path, source_address: int | None = None) -> CanImport:
    """Read the ISOBUS / J1939 speeds of a CAN log (see the module note).

    Args:
        path: a candump ``-L`` ``.log``, Vector ``.asc`` or ``.blf`` file.
        source_address: the sender to use (0-253); default per PGN the one that sent most.

    Raises:
        InputError: missing file, or a bad ``source_address``.
        FormatError: not a readable CAN log, or no speed parameter group in it.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    if p.suffix.lower() not in SUFFIXES:
        raise InputError(f"{p}: unknown CAN log type '{p.suffix}' (expected .log (candump "
                         "-L), .asc or .blf)")
    if source_address is not None and not 0 <= source_address <= 253:
        raise InputError(f"--can-source {source_address}: a source address is 0-253")
    skipped: dict[str, int] = {}
    notes: dict[str, int] = {}
    rows: dict[int, list[tuple[float, int, bytes]]] = {PGN_WHEEL: [], PGN_GROUND: [],
                                                       PGN_CCVS1: []}
    total = 0
    try:
        for t, can_id, ext, data in _frames(p):  # python-can yields one frame at a time
            total += 1
            if not ext:
                continue
            pgn = pgn_of(can_id)
            if pgn in rows:
                rows[pgn].append((t, can_id & 0xFF, data))
    except _parse_errors() as exc:
        raise FormatError(f"{p}: not a readable CAN log ({type(exc).__name__}: {exc})"
                          ) from None
    if total == 0:
        raise FormatError(f"{p}: no CAN frames in the log")
    chosen: dict[int, int] = {}
    decoded: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for pgn, got in rows.items():
        if not got:
            continue
        name = _NAMES[pgn]
        sa = np.array([g[1] for g in got])
        if source_address is not None:
            use = source_address
        else:
            values, counts = np.unique(sa, return_counts=True)
            use = int(values[np.argmax(counts)])
            if values.size > 1:
                bump(notes, f"{name}: {values.size} senders, source address {use} used "
                            "(choose with --can-source)")
        keep = sa == use
        n_other = int((~keep).sum())
        if source_address is not None:
            bump(notes, f"{name}: frames from other source addresses not used", n_other)
        short = np.array([len(g[2]) < 8 for g in got])
        bump(skipped, f"{name}: fewer than 8 data bytes", int((keep & short).sum()))
        keep &= ~short
        if not keep.any():
            continue
        chosen[pgn] = use
        t_s = np.array([g[0] for g in got])[keep]
        data = np.array([np.frombuffer(g[2][:8], dtype=np.uint8) for g, k
                         in zip(got, keep.tolist(), strict=True) if k])
        decoded[pgn] = (t_s, data)
    cols: list[Columns] = []
    wheel_pgn = PGN_WHEEL if PGN_WHEEL in decoded else PGN_CCVS1 if PGN_CCVS1 in decoded \
        else None
    if PGN_WHEEL in decoded and PGN_CCVS1 in decoded:
        bump(notes, f"{_NAMES[PGN_CCVS1]}: not used (PGN 65096 gives the wheel speed)",
             decoded[PGN_CCVS1][0].size)
    for pgn, topic in ((wheel_pgn, "/vehicle/wheel_speed"), (PGN_GROUND,
                                                             "/vehicle/radar_speed")):
        if pgn is None or pgn not in decoded:
            continue
        name = _NAMES[pgn]
        t_s, data = decoded[pgn]
        if pgn == PGN_CCVS1:
            speed = decode_ccvs1(data)
            direction = np.full(speed.size, _DIR_NA)
        else:
            speed, direction = decode_speed_distance(data)
        bump(skipped, f"{name}: speed not available or error (raw above 0xFAFF)",
             int((~np.isfinite(speed)).sum()))
        err = (direction == _DIR_ERROR) & np.isfinite(speed)
        bump(skipped, f"{name}: direction says error", int(err.sum()))
        speed = np.where(err, np.nan, speed)
        if pgn == PGN_CCVS1:
            bump(notes, f"{name}: wheel speed without direction (unsigned)",
                 int(np.isfinite(speed).sum()))
        elif topic == "/vehicle/wheel_speed":
            speed = np.where(direction == _DIR_REVERSE, -speed, speed)
            bump(notes, f"{name}: direction not available (speed kept unsigned)",
                 int(((direction == _DIR_NA) & np.isfinite(speed)).sum()))
        ok = np.isfinite(speed)
        in_range = (t_s >= MIN_T_S) & (t_s < MAX_T_S)  # also NaN; int64 ns holds them
        bump(skipped, f"{name}: {TIME_RANGE}", int((ok & ~in_range).sum()))
        ok &= in_range
        t_ns = np.rint(t_s[ok] * 1e9).astype(np.int64)
        v = speed[ok]
        order = np.argsort(t_ns, kind="stable")
        t_ns, v = t_ns[order], v[order]
        keep = time_order_mask(t_ns, skipped, f"{name}: ")
        cols.append(Columns.from_arrays(topic, t_ns[keep], speed_mps=v[keep]))
    if not cols:
        raise FormatError(f"{p}: no wheel- or ground-based speed (PGN 65096, 65097 or "
                          f"65265{'' if source_address is None else f' from {source_address}'})"
                          f" among {total} frames")
    report = FileReport(source=str(p), kind="can", lines=total,
                        records=sum(len(c) for c in cols), skipped=skipped, notes=notes)
    return CanImport(tuple(cols), report, chosen)
