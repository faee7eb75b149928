"""A tolerant MCAP scanner: schemas, channels, raw payloads with their log times, and
metadata of a file, stopping at the first unreadable record with a note of where (the
``mcap`` package's reader raises instead)."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agrinav.errors import FormatError, InputError

_REC_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, then a message record's head
# A chunk's decompressed size is bounded before it is decompressed: JSON runs compress
# about 5-10x, so a larger declared ratio is a corrupt (or hostile) length field.
MAX_CHUNK_BYTES = 256 << 20
MAX_CHUNK_RATIO = 200
_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class _Scan:
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)
    payloads: dict[int, list[bytes]] = field(default_factory=dict)
    log_times: dict[int, list[int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    broken: str = ""
    # A decompressed chunk waits for the message indexes that follow it in the file.
    pending_chunk: bytes | None = None
    pending_at: int = 0
    pending_index: list[tuple[int, np.ndarray]] = field(default_factory=list)
    want: frozenset[str] | None = None  # topics to extract (None: all)
    # the first log time of each channel whose messages were not extracted (not wanted)
    unread_first_ns: dict[int, int] = field(default_factory=dict)
    channel_meta: dict[int, dict[str, str]] = field(default_factory=dict)


_PAYLOAD_HEAD = np.frombuffer(b'{"t_ns":', dtype=np.uint8)


def _message_starts(u8: np.ndarray) -> np.ndarray:
    """Candidate message-record offsets in a chunk without message indexes.

    Every run-format payload starts with ``{"t_ns":`` 31 bytes after its record's start;
    the caller accepts the candidates only if the records they imply tile the chunk
    exactly, so a false match falls back to walking the records one by one.
    """
    n = u8.size - _PAYLOAD_HEAD.size + 1
    if n <= 31:
        return np.zeros(0, dtype=np.int64)
    # the first byte over the whole chunk, the others only where the first matched
    cand = np.flatnonzero(u8[:n] == _PAYLOAD_HEAD[0])
    for k in range(1, _PAYLOAD_HEAD.size):
        cand = cand[u8[cand + k] == _PAYLOAD_HEAD[k]]
    return cand.astype(np.int64) - 31


def _flush_chunk(scan: _Scan) -> None:
    """Extract the pending chunk's messages: through its message indexes when they cover
    the whole chunk (vectorized), else by walking its records."""
    data, at, index = scan.pending_chunk, scan.pending_at, scan.pending_index
    scan.pending_chunk, scan.pending_index = None, []
    if data is None:
        return
    offs = cids = times = None
    u8 = np.frombuffer(data, dtype=np.uint8)
    # (n, 2) rows of (log time, offset); plain u8 columns, not a structured dtype, whose
    # field access is slow on a chunk's few thousand entries
    entries = np.concatenate([e for _, e in index]) if index else None
    # an index pointing outside the chunk is not used (the records are walked instead)
    if entries is not None and entries.size and int(entries[:, 1].max()) < u8.size:
        cids = np.repeat(np.array([c for c, _ in index], dtype=np.int64),
                         [e.shape[0] for _, e in index])
        order = np.argsort(entries[:, 1], kind="stable")
        offs = entries[order, 1].astype(np.int64)
        cids, times = cids[order], entries[order, 0]
    else:
        if entries is not None and entries.size:
            scan.broken = scan.broken or (f"chunk at byte {at} has a message index pointing "
                                          "outside it; read its records instead")
        offs = _message_starts(u8)
    if offs is not None and offs.size and offs[-1] + 31 <= u8.size and np.all(u8[offs] == 0x05):
        lengths = u8[offs[:, None] + np.arange(1, 9)].copy().view("<u8")[:, 0].astype(np.int64)
        chans = u8[offs[:, None] + np.arange(9, 11)].copy().view("<u2")[:, 0].astype(np.int64)
        ends = offs + 9 + lengths
        # The records must tile the chunk exactly, one after the other.
        if offs[0] == 0 and ends[-1] == u8.size and np.array_equal(ends[:-1], offs[1:]) and (
                cids is None or np.array_equal(chans, cids)):
            if times is None:
                times = u8[offs[:, None] + np.arange(15, 23)].copy().view("<u8")[:, 0]
            starts = offs + 31
            for cid in np.unique(chans).tolist():
                ch = scan.channels.get(cid)
                mine = chans == cid
                if scan.want is not None and ch is not None and ch[0] not in scan.want:
                    first = int(times[mine].min())
                    scan.unread_first_ns[cid] = min(first, scan.unread_first_ns.get(cid, first))
                    continue
                scan.payloads.setdefault(cid, []).extend(
                    [data[a:b] for a, b in zip(starts[mine].tolist(), ends[mine].tolist(),
                                               strict=True)])
                scan.log_times.setdefault(cid, []).extend(times[mine].tolist())
            return
    note = _records(data, 0, len(data), scan, " inside a chunk")
    if note:
        scan.broken = scan.broken or f"chunk at byte {at} holds a {note}; kept what preceded it"


class _Corrupt(ValueError):
    """A length field that points past the end of its record."""


def _length(buf: bytes, pos: int, size: int, end: int) -> int:
    """The ``size``-byte length at ``pos``, checked to fit with its data before ``end``."""
    if pos + size > end:
        raise _Corrupt
    n = int.from_bytes(buf[pos:pos + size], "little")
    if pos + size + n > end:
        raise _Corrupt
    return n


def _string_map(buf: bytes, pos: int, end: int) -> tuple[dict[str, str], int]:
    """An MCAP string->string map at ``pos`` (u32 byte length, then key/value strings),
    inside a record ending at ``end``; returns the map and the position after it."""
    nbytes = _length(buf, pos, 4, end)
    q, stop = pos + 4, pos + 4 + nbytes
    rec: dict[str, str] = {}
    while q < stop:  # each pass consumes at least 8 bytes, or raises
        k, q = _prefixed_str(buf, q, stop)
        v, q = _prefixed_str(buf, q, stop)
        rec[k] = v
    return rec, stop


def _prefixed_str(buf: bytes, pos: int, end: int) -> tuple[str, int]:
    """An MCAP string (u32 byte length, UTF-8) at ``pos``, inside a record ending at
    ``end``; returns it and the position after it."""
    n = _length(buf, pos, 4, end)
    return buf[pos + 4:pos + 4 + n].decode("utf-8", "replace"), pos + 4 + n


def _records(buf: bytes, pos: int, end: int, scan: _Scan, where: str) -> str:
    """Walk MCAP records in ``buf[pos:end]``, filling ``scan``; returns a note if broken."""
    head = _REC_HEAD.unpack_from
    payloads, log_times = scan.payloads, scan.log_times
    while pos < end:
        if pos + 31 <= end:
            op, length, cid, _seq, lt, _pt = head(buf, pos)
            body = pos + 9
            if op == 0x05 and 22 <= length and body + length <= end:  # message: hot path
                try:
                    payloads[cid].append(buf[body + 22:body + length])
                    log_times[cid].append(lt)
                except KeyError:
                    payloads[cid] = [buf[body + 22:body + length]]
                    log_times[cid] = [lt]
                pos = body + length
                continue
        if pos + 9 > end:
            return f"truncated record header at byte {pos}{where}"
        op = buf[pos]
        length = int.from_bytes(buf[pos + 1:pos + 9], "little")
        body = pos + 9
        if body + length > end:
            return f"truncated record (opcode {op:#04x}) at byte {pos}{where}"
        if op == 0x07 and scan.pending_chunk is not None and not where:  # message index
            cid = int.from_bytes(buf[body:body + 2], "little")
            nbytes = int.from_bytes(buf[body + 2:body + 6], "little")
            if 6 + nbytes <= length and nbytes % 16 == 0:
                scan.pending_index.append(
                    (cid, np.frombuffer(buf, dtype="<u8", count=nbytes // 8,
                                        offset=body + 6).reshape(-1, 2)))
            pos = body + length
            continue
        if not where:
            _flush_chunk(scan)
        stop = body + length
        try:
            if op == 0x05 or (op == 0x06 and where):  # a short message; a chunk in a chunk
                raise _Corrupt
            if op == 0x03:  # schema
                _length(buf, body, 2, stop)  # the id fits
                sid = int.from_bytes(buf[body:body + 2], "little")
                scan.schemas[sid], _ = _prefixed_str(buf, body + 2, stop)
            elif op == 0x04:  # channel
                _length(buf, body + 2, 2, stop)  # both ids fit
                cid = int.from_bytes(buf[body:body + 2], "little")
                sid = int.from_bytes(buf[body + 2:body + 4], "little")
                topic, q = _prefixed_str(buf, body + 4, stop)
                _, q = _prefixed_str(buf, q, stop)  # message encoding
                meta, _ = _string_map(buf, q, stop)
                scan.channels[cid] = (topic, scan.schemas.get(sid, ""))
                scan.channel_meta[cid] = meta
            elif op == 0x06:  # chunk
                note = _chunk(buf, body, stop, scan, pos)
                if note:
                    scan.broken = scan.broken or f"chunk at byte {pos} {note}; skipped it"
            elif op == 0x0C:  # metadata
                name, q = _prefixed_str(buf, body, stop)
                scan.metadata[name], _ = _string_map(buf, q, stop)
            elif op == 0x02:  # footer: the data section is over
                return ""
        except (struct.error, IndexError, ValueError):
            return f"corrupt record (opcode {op:#04x}) at byte {pos}{where}"
        pos = body + length
    if where:  # a chunk's records simply end
        return ""
    # the data section ends without its footer: the writer was stopped (a killed session's
    # part, a copy cut at a record boundary); every complete record was read
    return f"cut at byte {end}: the file ends without its MCAP footer"


def _chunk(buf: bytes, pos: int, end: int, scan: _Scan, at: int) -> str:
    """Decompress the chunk record whose body is ``buf[pos:end]`` into ``scan``'s pending
    chunk; returns a note when it cannot be used."""
    if pos + 32 > end:
        return "is truncated"
    usize = int.from_bytes(buf[pos + 16:pos + 24], "little")
    crc = int.from_bytes(buf[pos + 24:pos + 28], "little")
    try:
        comp, q = _prefixed_str(buf, pos + 28, end)
        n = _length(buf, q, 8, end)
    except _Corrupt:
        return "is truncated"
    data = buf[q + 8:q + 8 + n]
    if comp and usize > min(MAX_CHUNK_BYTES, MAX_CHUNK_RATIO * (n + 4096)):
        return (f"declares {usize} bytes uncompressed from {n} (at most "
                f"{MAX_CHUNK_BYTES >> 20} MiB and {MAX_CHUNK_RATIO}x its compressed size "
                "taken)")
    try:
        if comp == "zstd":
            import zstandard

            declared = zstandard.frame_content_size(data)
            if declared > usize:  # -1: not in the frame header, then bounded by usize
                return "does not decompress to its declared size"
            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=usize)
        elif comp != "":
            return f"uses unsupported compression '{comp}'"
    except Exception:  # noqa: BLE001 - any codec failure means a corrupt chunk
        return "does not decompress"
    if len(data) != usize:
        return "does not decompress to its declared size"
    if crc and zlib.crc32(data) != crc:
        return "fails its CRC check"
    scan.pending_chunk, scan.pending_at, scan.pending_index = data, at, []
    return ""


def scan_mcap(path: Path, want: frozenset[str] | None = None) -> _Scan:
    """Read schemas, channels, raw payloads and metadata of an MCAP file; stop at the first
    unreadable record and note where."""
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not buf.startswith(_MAGIC):
        raise FormatError(f"{path}: not an MCAP file (bad magic bytes)")
    scan = _Scan(want=want)
    note = _records(buf, len(_MAGIC), len(buf), scan, "")
    _flush_chunk(scan)
    if note:
        scan.broken = f"{path}: {note}; kept what was readable before it"
    elif scan.broken:
        scan.broken = f"{path}: {scan.broken}"
    return scan
