"""The run format (DESIGN.md, "Log format"): MCAP, JSON messages, one JSON Schema per type.

A run is written in one go from columnar arrays (:func:`write_run`) or message by message
(:class:`RunWriter`, for live logging), always to a temporary name that is renamed when the
file is complete. It is read back whole into columnar numpy arrays per topic
(:func:`read_run`) or iterated as one time-ordered message stream (:func:`iter_messages`).

Readers never crash on bad records: non-finite required values, time going backwards and
duplicated times are skipped and counted per topic; a truncated or corrupt file yields what
was valid plus a note of where it broke.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agrinav.atomic import AtomicFile
from agrinav.config import VehicleConfig
from agrinav.errors import FormatError, InputError
from agrinav.mcap_bulk import write_mcap_bulk

# Field kinds: "number" (float64), "integer" (int64), "string", or an int n = array of n numbers.
FieldSpec = dict[str, Any]

_SCHEMA_FIELDS: dict[str, tuple[FieldSpec, tuple[str, ...], str]] = {
    # name: (fields, required, description)
    "agrinav.GnssFix": (
        {
            "t_ns": "integer",
            "latitude_deg": "number",
            "longitude_deg": "number",
            "altitude_m": "number",
            "hdop": "number",
            "vdop": "number",
            "fix_quality": "integer",
            "satellites": "integer",
            "sigma_east_m": "number",
            "sigma_north_m": "number",
            "sigma_up_m": "number",
            "rtklib_q": "integer",
            "vel_enu_mps": 3,
        },
        ("t_ns", "latitude_deg", "longitude_deg", "altitude_m"),
        "GNSS position fix; altitude ellipsoidal (WGS84), fix_quality is the NMEA GGA code.",
    ),
    "agrinav.GnssVelocity": (
        {"t_ns": "integer", "speed_mps": "number", "course_deg": "number"},
        ("t_ns", "speed_mps", "course_deg"),
        "GNSS speed over ground and course (degrees clockwise from true North).",
    ),
    "agrinav.Imu": (
        {
            "t_ns": "integer",
            "accel_mps2": 3,
            "gyro_radps": 3,
            "mag": 3,
            "euler_rad": 3,
        },
        ("t_ns", "accel_mps2", "gyro_radps"),
        "IMU sample in the case axes (x forward, y left, z up): specific force (+9.81 on z "
        "at rest), angular rate, optional magnetic field (any unit) and optional roll, "
        "pitch, yaw of the unit's internal filter.",
    ),
    "agrinav.Speed": (
        {"t_ns": "integer", "speed_mps": "number"},
        ("t_ns", "speed_mps"),
        "Vehicle speed: wheel-based (signed, + forward) or radar (unsigned).",
    ),
    "agrinav.Angle": (
        {"t_ns": "integer", "angle_rad": "number"},
        ("t_ns", "angle_rad"),
        "An angle, + left (steering angle, drawbar vs tractor x axis).",
    ),
    "agrinav.Truth": (
        {
            "t_ns": "integer",
            "pos_enu_m": 3,
            "vel_enu_mps": 3,
            "acc_enu_mps2": 3,
            "euler_rad": 3,
            "gyro_radps": 3,
            "latitude_deg": "number",
            "longitude_deg": "number",
            "altitude_m": "number",
            "implement_pos_enu_m": 3,
            "implement_latitude_deg": "number",
            "implement_longitude_deg": "number",
            "hitch_angle_rad": "number",
            "gps_error_enu_m": 3,
            "gps_colored_x": 3,
            "gps_colored_y": 3,
        },
        ("t_ns", "pos_enu_m", "vel_enu_mps", "euler_rad"),
        "Simulated truth: tractor origin position/velocity/acceleration in the run's "
        "projected frame (metadata agrinav.sim crs), roll/pitch/yaw (yaw CCW from East), "
        "body rates, implement working point, hitch angle, GPS error components and the "
        "colored-noise states.",
    ),
    "agrinav.EstimateState": (
        {
            "t_ns": "integer",
            "pos_enu_m": 3,
            "vel_enu_mps": 3,
            "heading_rad": "number",
            "sigma_east_m": "number",
            "sigma_north_m": "number",
            "implement_pos_enu_m": 3,
            "dead_reckoning": "integer",
        },
        ("t_ns", "pos_enu_m", "vel_enu_mps", "heading_rad"),
        "An estimator's state: tractor origin in the run's projected frame, heading CCW "
        "from East.",
    ),
}

FOXGLOVE_LOCATION_FIX = "foxglove.LocationFix"

TOPIC_SCHEMAS: dict[str, str] = {
    "/gps/fix": "agrinav.GnssFix",
    "/gps/velocity": "agrinav.GnssVelocity",
    "/imu": "agrinav.Imu",
    "/vehicle/wheel_speed": "agrinav.Speed",
    "/vehicle/radar_speed": "agrinav.Speed",
    "/vehicle/steering_angle": "agrinav.Angle",
    "/vehicle/hitch_angle": "agrinav.Angle",
    "/reference/fix": "agrinav.GnssFix",
    "/sim/truth": "agrinav.Truth",
}

VEHICLE_METADATA = "agrinav.vehicle"


def schema_for_topic(topic: str) -> str:
    """Schema name of a topic, including ``/estimate/<backend>/{fix,state}``."""
    if topic in TOPIC_SCHEMAS:
        return TOPIC_SCHEMAS[topic]
    if topic.startswith("/estimate/") and topic.endswith("/fix"):
        return FOXGLOVE_LOCATION_FIX
    if topic.startswith("/estimate/") and topic.endswith("/state"):
        return "agrinav.EstimateState"
    raise InputError(f"unknown topic '{topic}' (expected one of {sorted(TOPIC_SCHEMAS)})")


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a message type."""
    if name == FOXGLOVE_LOCATION_FIX:
        return _foxglove_location_fix_schema()
    try:
        fields, required, desc = _SCHEMA_FIELDS[name]
    except KeyError:
        raise InputError(f"unknown schema '{name}'") from None
    props: dict[str, Any] = {}
    for key, kind in fields.items():
        if isinstance(kind, int):
            props[key] = {
                "type": "array",
                "items": {"type": "number"},
                "minItems": kind,
                "maxItems": kind,
            }
        else:
            props[key] = {"type": kind}
    props["t_ns"]["description"] = "nanoseconds since the UNIX epoch (UTC)"
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "description": desc,
        "type": "object",
        "properties": props,
        "required": list(required),
    }


def _foxglove_location_fix_schema() -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": FOXGLOVE_LOCATION_FIX,
        "description": "A navigation satellite fix for any Global Navigation Satellite System",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            },
            "frame_id": {"type": "string"},
            "latitude": {"type": "number"},
            "longitude": {"type": "number"},
            "altitude": {"type": "number"},
            "position_covariance": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": 9,
                "maxItems": 9,
            },
            "position_covariance_type": {"type": "integer", "minimum": 0, "maximum": 3},
        },
        "required": ["timestamp", "latitude", "longitude", "altitude"],
    }


def _fields_of(schema: str) -> tuple[FieldSpec, tuple[str, ...]]:
    if schema == FOXGLOVE_LOCATION_FIX:
        return (
            {
                "timestamp.sec": "integer",
                "timestamp.nsec": "integer",
                "frame_id": "string",
                "latitude": "number",
                "longitude": "number",
                "altitude": "number",
                "position_covariance": 9,
                "position_covariance_type": "integer",
            },
            ("latitude", "longitude", "altitude"),
        )
    fields, required, _ = _SCHEMA_FIELDS[schema]
    return fields, required


@dataclass(frozen=True)
class Columns:
    """All messages of one topic as columns: ``t_ns`` (int64, strictly increasing) and one
    numpy array per field (float64 ``(N,)`` or ``(N, k)``, int64 for integers; NaN or -1
    where an optional field is absent)."""

    topic: str
    t_ns: np.ndarray
    data: Mapping[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "t_ns":
            return self.t_ns
        try:
            return self.data[key]
        except KeyError:
            raise FormatError(f"topic {self.topic}: no field '{key}'") from None

    def __contains__(self, key: str) -> bool:
        return key == "t_ns" or key in self.data

    def has(self, key: str) -> bool:
        """True if the field is present in at least one message."""
        if key not in self.data:
            return False
        a = self.data[key]
        if a.dtype.kind == "f":
            return bool(np.any(np.isfinite(a)))
        return True

    @property
    def t_s(self) -> np.ndarray:
        """Times as float UNIX seconds."""
        return self.t_ns.astype(np.float64) * 1e-9

    @staticmethod
    def from_arrays(topic: str, t_ns: Any, **fields: Any) -> Columns:
        """Columns from arrays; ``t_ns`` int64 nanoseconds, the rest as given."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        data = {}
        for k, v in fields.items():
            if v is None:
                continue
            a = np.asarray(v)
            if a.shape[0] != t.shape[0]:
                raise InputError(f"topic {topic}: field '{k}' has {a.shape[0]} rows, "
                                 f"t_ns has {t.shape[0]}")
            data[k] = a
        return Columns(topic=topic, t_ns=t, data=data)

    def select(self, mask: np.ndarray) -> Columns:
        """Rows where ``mask`` is true."""
        return Columns(self.topic, self.t_ns[mask], {k: v[mask] for k, v in self.data.items()})


@dataclass(frozen=True)
class ReadReport:
    """What a reader skipped or could not read: counts per (topic, reason) and a note on
    where a truncated or corrupt file broke (empty when it was whole)."""

    skipped: Mapping[tuple[str, str], int] = field(default_factory=dict)
    broken_at: str = ""

    @property
    def total_skipped(self) -> int:
        return int(sum(self.skipped.values()))

    def lines(self) -> list[str]:
        out = [f"skipped {n} {topic} messages: {reason}"
               for (topic, reason), n in sorted(self.skipped.items())]
        if self.broken_at:
            out.append(self.broken_at)
        return out


@dataclass(frozen=True)
class Run:
    """A whole run loaded into memory."""

    path: str
    vehicle: VehicleConfig
    topics: Mapping[str, Columns]
    metadata: Mapping[str, Mapping[str, str]]
    report: ReadReport

    def __contains__(self, topic: str) -> bool:
        return topic in self.topics and len(self.topics[topic]) > 0

    def get(self, topic: str) -> Columns | None:
        c = self.topics.get(topic)
        return c if c is not None and len(c) > 0 else None

    def __getitem__(self, topic: str) -> Columns:
        c = self.get(topic)
        if c is None:
            raise FormatError(f"{self.path}: run has no {topic} messages")
        return c

    @property
    def start_ns(self) -> int:
        return min(int(c.t_ns[0]) for c in self.topics.values() if len(c))

    @property
    def end_ns(self) -> int:
        return max(int(c.t_ns[-1]) for c in self.topics.values() if len(c))

    @property
    def duration_s(self) -> float:
        if not any(len(c) for c in self.topics.values()):
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9


# ----------------------------------------------------------------------------- writing


def _encode_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def encode_message(msg: Mapping[str, Any]) -> bytes:
    """One message as compact JSON bytes; non-finite numbers are refused."""
    try:
        return json.dumps(
            {k: _encode_value(v) for k, v in msg.items()}, separators=(",", ":"),
            allow_nan=False,
        ).encode()
    except ValueError:
        raise InputError(f"message has a non-finite value: {dict(msg)!r}") from None


def field_decimals(name: str) -> int:
    """Decimal places a field is written with: finer than any sensor it holds resolves."""
    if "latitude" in name or "longitude" in name or name in ("latitude", "longitude"):
        return 9
    if name in ("hdop", "vdop"):
        return 3
    for suffix, d in (("_mps2", 5), ("_radps", 7), ("_rad", 7), ("_deg", 5), ("_mps", 4),
                      ("_m", 4), ("covariance", 6)):
        if name.endswith(suffix):
            return d
    return 6


DECIMALS_METADATA = "agrinav.fixed_layout"


def _decimals_metadata(cols: Columns) -> dict[str, str]:
    """Channel metadata declaring a fixed layout: every message holds every field, in
    schema order, each number written with exactly the given decimals (what
    :func:`_rows_one_template` writes). The reader then parses the numbers as scaled
    integers without re-checking the layout. Empty when a field is a string or any row
    leaves an optional field out."""
    spec, _ = _fields_of(schema_for_topic(cols.topic))
    dec = {"t_ns": 0}
    for k, a in cols.data.items():
        if spec[k] == "string" or not np.all(np.isfinite(np.asarray(a, dtype=np.float64))):
            return {}
        dec[k] = 0 if spec[k] == "integer" else field_decimals(k)
    return {DECIMALS_METADATA: json.dumps(dec)}


def _rows_one_template(cols: Columns, names: list[str], spec: FieldSpec) -> list[bytes] | None:
    """All rows through one %-template over one number matrix, when every field is numeric
    and present in every row (the common case); None otherwise."""
    heads, blocks = [], []
    for k in names:
        kind = spec[k]
        if kind == "string":
            return None
        a = np.asarray(cols.data[k], dtype=np.float64)
        if not np.all(np.isfinite(a)):
            return None
        if kind == "integer":
            heads.append(f'"{k}":%d')
        else:
            f = f"%.{field_decimals(k)}f"
            heads.append(f'"{k}":' + (f if a.ndim == 1 else "[" + ",".join([f] * a.shape[1]) + "]"))
        blocks.append(a.reshape(len(cols), -1))
    tmpl = "{" + ",".join(['"t_ns":%d', *heads]) + "}"
    rows = np.hstack(blocks).tolist() if blocks else [[] for _ in range(len(cols))]
    return [(tmpl % (t, *r)).encode() for t, r in zip(cols.t_ns.tolist(), rows, strict=True)]


def _column_rows(cols: Columns) -> list[bytes]:
    """Encode every row of ``cols`` as JSON with fixed decimals per field; an optional
    field that is NaN in a row is left out of that row."""
    schema = schema_for_topic(cols.topic)
    spec, required = _fields_of(schema)
    for k in cols.data:
        if k not in spec:
            raise InputError(f"topic {cols.topic}: field '{k}' is not in schema {schema}")
    for k in required:
        if k != "t_ns" and k not in cols.data:
            raise InputError(f"topic {cols.topic}: required field '{k}' missing")
    names = [k for k in spec if k in cols.data]
    fast = _rows_one_template(cols, names, spec)
    if fast is not None:
        return fast
    n = len(cols)
    parts: list[tuple[str, list[str] | list[Any], np.ndarray | None]] = []
    for k in names:
        a = cols.data[k]
        kind = spec[k]
        if kind == "integer":
            parts.append((f'"{k}":%d', np.asarray(a, dtype=np.int64).tolist(), None))
            continue
        if kind == "string":
            parts.append((f'"{k}":%s', [json.dumps(str(x)) for x in a], None))
            continue
        a = np.asarray(a, dtype=np.float64)
        fin = np.isfinite(a) if a.ndim == 1 else np.all(np.isfinite(a), axis=1)
        if k in required and not np.all(fin):
            bad = int(np.argmin(fin))
            raise InputError(f"topic {cols.topic}: field '{k}' is not finite at row {bad}")
        d = field_decimals(k)
        if a.ndim == 1:
            fmt = f"%.{d}f"
            vals = [fmt % x for x in np.where(fin, a, 0.0).tolist()]
        else:
            fmt = "[" + ",".join([f"%.{d}f"] * a.shape[1]) + "]"
            vals = [fmt % tuple(r) for r in np.where(fin[:, None], a, 0.0).tolist()]
        parts.append((f'"{k}":%s', vals, None if np.all(fin) else fin))
    tlist = cols.t_ns.tolist()
    if all(m is None for _, _, m in parts):
        tmpl = "{" + ",".join(['"t_ns":%d'] + [h for h, _, _ in parts]) + "}"
        return [(tmpl % row).encode() for row in zip(tlist, *[v for _, v, _ in parts],
                                                        strict=True)]
    out = []
    for i in range(n):
        items = ['"t_ns":%d' % tlist[i]]
        for h, vals, m in parts:
            if m is None or m[i]:
                items.append(h % vals[i])
        out.append(("{" + ",".join(items) + "}").encode())
    return out


def _run_metadata(vehicle: VehicleConfig | None,
                  metadata: Mapping[str, Mapping[str, str]] | None) -> dict[str, dict[str, str]]:
    meta = {VEHICLE_METADATA: {"json": json.dumps((vehicle or VehicleConfig()).to_dict())}}
    for name, rec in (metadata or {}).items():
        meta[name] = {str(k): str(v) for k, v in rec.items()}
    return meta


class RunWriter:
    """Writes a run message by message to ``path`` (via a temporary file, renamed on
    :meth:`close`). Use as a context manager; an exception inside discards the file."""

    def __init__(
        self,
        path: str | Path,
        vehicle: VehicleConfig | None = None,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        chunk_size: int = 1024 * 1024,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._out = AtomicFile(self.path)
        self._fh = self._out.fh
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="agrinav")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self._closed = False
        for name, rec in _run_metadata(vehicle, metadata).items():
            self._writer.add_metadata(name, rec)

    def channel(self, topic: str) -> int:
        """Channel id of ``topic``, registering schema and channel on first use."""
        cid = self._channels.get(topic)
        if cid is None:
            schema = schema_for_topic(topic)
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._writer.register_schema(
                    schema, "jsonschema", json.dumps(json_schema(schema)).encode()
                )
                self._schemas[schema] = sid
            cid = self._writer.register_channel(topic, "json", sid)
            self._channels[topic] = cid
        return cid

    def write(self, topic: str, t_ns: int, msg: Mapping[str, Any] | bytes) -> None:
        """Append one message; ``msg`` is a dict (encoded here) or JSON bytes."""
        data = msg if isinstance(msg, bytes) else encode_message(msg)
        self._writer.add_message(self.channel(topic), int(t_ns), data, int(t_ns), self._seq)
        self._seq += 1

    def flush(self, fsync: bool = False) -> None:
        """End the chunk in progress and hand the file to the OS (to the disk with
        ``fsync``): a crash after this keeps everything written so far readable."""
        if self._closed:
            return
        self._writer.flush()
        if fsync:
            os.fsync(self._fh.fileno())

    def add_metadata(self, name: str, record: Mapping[str, str]) -> None:
        """Add a metadata record mid-file (e.g. the CRS once the first fix is known)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in record.items()})

    @property
    def temp_path(self) -> Path:
        """Where the file is being written until :meth:`close` renames it."""
        return self._out.tmp

    def close(self) -> Path:
        """Finish the file and rename it into place; returns the final path."""
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._out.commit()
        return self.path

    def discard(self) -> None:
        """Drop the partial file."""
        if not self._closed:
            self._closed = True
            self._out.discard()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def write_run(
    path: str | Path,
    topics: Iterable[Columns],
    vehicle: VehicleConfig | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
) -> Path:
    """Write whole topics as one run, all messages merged in time order."""
    cols = [c for c in topics if len(c)]
    encoded = []
    for c in cols:
        if np.any(np.diff(c.t_ns) < 0):
            raise InputError(f"topic {c.topic}: t_ns must be non-decreasing to write")
        encoded.append(_column_rows(c))
    schema_names = list(dict.fromkeys(schema_for_topic(c.topic) for c in cols))
    schemas = [(i + 1, name, "jsonschema", json.dumps(json_schema(name)).encode())
               for i, name in enumerate(schema_names)]
    channels = [(i + 1, schema_names.index(schema_for_topic(c.topic)) + 1, c.topic, "json",
                 _decimals_metadata(c)) for i, c in enumerate(cols)]
    # Merge topics in time order (each is sorted); ties keep the order topics were given.
    t_all = np.concatenate([c.t_ns for c in cols]) if cols else np.zeros(0, np.int64)
    cid_all = np.concatenate([np.full(len(c), i + 1) for i, c in enumerate(cols)]) if cols \
        else np.zeros(0, np.int64)
    order = np.lexsort((cid_all, t_all))
    flat = [row for rows in encoded for row in rows]
    payloads = [flat[i] for i in order.tolist()]
    with AtomicFile(path) as out:
        write_mcap_bulk(out.fh, schemas, channels, _run_metadata(vehicle, metadata),
                        cid_all[order], t_all[order], payloads)
    return Path(path)


# ----------------------------------------------------------------------------- reading

_REC_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, then a message record's head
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
    channel_meta: dict[int, dict[str, str]] = field(default_factory=dict)


_INDEX_ENTRY = np.dtype([("t", "<u8"), ("offset", "<u8")])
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
    hit = u8[:n] == _PAYLOAD_HEAD[0]
    for k in range(1, _PAYLOAD_HEAD.size):
        hit &= u8[k:n + k] == _PAYLOAD_HEAD[k]
    return np.flatnonzero(hit).astype(np.int64) - 31


def _flush_chunk(scan: _Scan) -> None:
    """Extract the pending chunk's messages: through its message indexes when they cover
    the whole chunk (vectorized), else by walking its records."""
    data, at, index = scan.pending_chunk, scan.pending_at, scan.pending_index
    scan.pending_chunk, scan.pending_index = None, []
    if data is None:
        return
    offs = cids = times = None
    u8 = np.frombuffer(data, dtype=np.uint8)
    if index:
        cids = np.concatenate([np.full(e.size, c, dtype=np.int64) for c, e in index])
        entries = np.concatenate([e for _, e in index])
        order = np.argsort(entries["offset"], kind="stable")
        offs = entries["offset"][order].astype(np.int64)
        cids, times = cids[order], entries["t"][order].astype(np.int64)
    else:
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
                times = times.astype(np.int64)
            starts, ends_l = (offs + 31).tolist(), ends.tolist()
            for cid in np.unique(chans).tolist():
                ch = scan.channels.get(cid)
                if scan.want is not None and ch is not None and ch[0] not in scan.want:
                    continue
                sel = np.flatnonzero(chans == cid).tolist()
                scan.payloads.setdefault(cid, []).extend([data[starts[i]:ends_l[i]] for i in sel])
                scan.log_times.setdefault(cid, []).extend(times[sel].tolist())
            return
    note = _records(data, 0, len(data), scan, " inside a chunk")
    if note:
        scan.broken = scan.broken or f"chunk at byte {at} holds a {note}; kept what preceded it"


def _string_map(buf: bytes, pos: int) -> dict[str, str]:
    """An MCAP string->string map at ``pos`` (u32 byte length, then key/value strings)."""
    nbytes = int.from_bytes(buf[pos:pos + 4], "little")
    q, stop = pos + 4, pos + 4 + nbytes
    rec: dict[str, str] = {}
    while q < stop:
        k, q = _prefixed_str(buf, q)
        v, q = _prefixed_str(buf, q)
        rec[k] = v
    return rec


def _prefixed_str(buf: bytes, pos: int) -> tuple[str, int]:
    n = int.from_bytes(buf[pos:pos + 4], "little")
    return buf[pos + 4:pos + 4 + n].decode("utf-8", "replace"), pos + 4 + n


def _records(buf: bytes, pos: int, end: int, scan: _Scan, where: str) -> str:
    """Walk MCAP records in ``buf[pos:end]``, filling ``scan``; returns a note if broken."""
    head = _REC_HEAD.unpack_from
    payloads, log_times = scan.payloads, scan.log_times
    while pos < end:
        if pos + 31 <= end:
            op, length, cid, _seq, lt, _pt = head(buf, pos)
            body = pos + 9
            if op == 0x05 and body + length <= end:  # message: the hot path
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
                    (cid, np.frombuffer(buf, dtype=_INDEX_ENTRY, count=nbytes // 16,
                                        offset=body + 6)))
            pos = body + length
            continue
        if not where:
            _flush_chunk(scan)
        try:
            if op == 0x03:  # schema
                sid = int.from_bytes(buf[body:body + 2], "little")
                scan.schemas[sid], _ = _prefixed_str(buf, body + 2)
            elif op == 0x04:  # channel
                cid = int.from_bytes(buf[body:body + 2], "little")
                sid = int.from_bytes(buf[body + 2:body + 4], "little")
                topic, q = _prefixed_str(buf, body + 4)
                scan.channels[cid] = (topic, scan.schemas.get(sid, ""))
                _, q = _prefixed_str(buf, q)  # message encoding
                scan.channel_meta[cid] = _string_map(buf, q)
            elif op == 0x06:  # chunk
                note = _chunk(buf, body, body + length, scan, pos)
                if note:
                    scan.broken = scan.broken or f"chunk at byte {pos} {note}; skipped it"
            elif op == 0x0C:  # metadata
                name, q = _prefixed_str(buf, body)
                scan.metadata[name] = _string_map(buf, q)
            elif op == 0x02:  # footer: the data section is over
                return ""
        except (struct.error, IndexError, ValueError):
            return f"corrupt record (opcode {op:#04x}) at byte {pos}{where}"
        pos = body + length
    return ""


def _chunk(buf: bytes, pos: int, end: int, scan: _Scan, at: int) -> str:
    usize = int.from_bytes(buf[pos + 16:pos + 24], "little")
    crc = int.from_bytes(buf[pos + 24:pos + 28], "little")
    comp, q = _prefixed_str(buf, pos + 28)
    n = int.from_bytes(buf[q:q + 8], "little")
    data = buf[q + 8:q + 8 + n]
    if q + 8 + n > end:
        return "is truncated"
    try:
        if comp == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(data)
        elif comp != "":
            return f"uses unsupported compression '{comp}'"
    except Exception:  # noqa: BLE001 - any codec failure means a corrupt chunk
        return "does not decompress"
    if crc and zlib.crc32(data) != crc:
        return "fails its CRC check"
    scan.pending_chunk, scan.pending_at, scan.pending_index = data, at, []
    return ""


def _scan(path: Path, want: frozenset[str] | None = None) -> _Scan:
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


def _flatten(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                out[f"{k}.{k2}"] = v2
        else:
            out[k] = v
    return out


def _bump(skipped: dict[tuple[str, str], int], topic: str, reason: str, n: int = 1) -> None:
    skipped[(topic, reason)] = skipped.get((topic, reason), 0) + n


_NUM_CHARS = b"0123456789.-+eE"
_NON_NUMERIC_TO_SPACE = bytes(c if c in b"0123456789.+-" else 32 for c in range(256))
_KEY_DIGITS = re.compile(r"[0-9.+-]+")


def _fast_numeric(blobs: list[bytes], spec: FieldSpec,
                  decimals: Mapping[str, int] | None = None) -> dict[str, np.ndarray] | None:
    """Decode messages that all share one layout of numeric fields in one C pass.

    With ``decimals`` (the writer's declaration that each field is written with exactly
    that many decimals) the numbers are parsed as integers with the point removed and
    scaled, about four times faster than parsing floats; the division is correctly rounded,
    so the values equal a float parse of the text. Returns None when the messages differ in
    layout or hold anything but numbers, and the caller falls back to the JSON parser.
    """
    first = json.loads(blobs[0])
    if not isinstance(first, dict):
        return None
    layout: list[tuple[str, int]] = []
    for k, v in first.items():
        if isinstance(v, bool) or v is None:
            return None
        if isinstance(v, int | float):
            layout.append((k, 0))
        elif isinstance(v, list) and v and all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            layout.append((k, len(v)))
        else:
            return None
    joined = b"\n".join(blobs)
    as_int = decimals is not None and all(k in decimals for k, _ in layout)
    if not as_int:  # no declared fixed layout: every message must share the first's keys
        skeleton = blobs[0].translate(None, _NUM_CHARS)
        if joined.translate(None, _NUM_CHARS) != b"\n".join([skeleton] * len(blobs)):
            return None
    # Key names may hold digits ("accel_mps2"): they become tokens of their own, at the
    # same place in every message, and are dropped below.
    picks: list[tuple[str, int, int]] = []
    width = 0
    for k, w in layout:
        width += len(_KEY_DIGITS.findall(k))
        picks.append((k, width, w))
        width += max(w, 1)
    text = joined.translate(_NON_NUMERIC_TO_SPACE, b"." if as_int else b"")
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")
            flat = np.fromstring(text, dtype=np.int64 if as_int else np.float64,  # noqa: NPY201
                                 sep=" ")
    except (ValueError, DeprecationWarning, OverflowError):
        return None
    if flat.size != width * len(blobs):
        return None
    table = flat.reshape(len(blobs), width)
    out = {}
    for k, c, w in picks:
        col = table[:, c] if w == 0 else table[:, c:c + w]
        if as_int:
            d = int(decimals[k])  # type: ignore[index]
            out[k] = col / 10.0 ** d if d else col.astype(np.float64)
        else:
            out[k] = col.copy()
    return out


def _slow_columns(topic: str, schema: str, blobs: list[bytes], spec: FieldSpec,
                  skipped: dict[tuple[str, str], int]) -> tuple[list[int], dict[str, Any]]:
    """Per-message JSON decoding for mixed layouts; returns kept row indices and columns."""
    msgs: list[dict[str, Any] | None] = []
    for b in blobs:
        try:
            m = json.loads(b)
        except (json.JSONDecodeError, UnicodeDecodeError):
            m = None
        if not isinstance(m, dict):
            _bump(skipped, topic, "not a JSON object")
            m = None
        elif schema == FOXGLOVE_LOCATION_FIX:
            m = _flatten(m)
        msgs.append(m)
    rows = [i for i, m in enumerate(msgs) if m is not None]
    keys = list(spec) if spec else sorted({k for m in msgs if m for k in m})
    cols: dict[str, Any] = {}
    for k in keys:
        if k == "t_ns":
            continue
        kind = spec.get(k, "number")
        vals = [msgs[i].get(k) for i in rows]  # type: ignore[union-attr]
        if kind == "string":
            cols[k] = np.array(["" if v is None else str(v) for v in vals], dtype=object)
        elif isinstance(kind, int):
            arr = np.full((len(rows), kind), np.nan)
            for j, v in enumerate(vals):
                if v is None:
                    continue
                try:
                    r = np.asarray(v, dtype=np.float64)
                except (TypeError, ValueError):
                    continue
                if r.shape == (kind,):
                    arr[j] = r
            cols[k] = arr
        else:
            cols[k] = np.array([_to_float(v) for v in vals], dtype=np.float64)
    return rows, cols


def _decode_topic(topic: str, schema: str, blobs: list[bytes], log_times: list[int],
                  skipped: dict[tuple[str, str], int],
                  decimals: Mapping[str, int] | None = None) -> Columns:
    """Decode JSON payloads of one topic into columns, skipping and counting bad ones.

    ``t_ns`` comes from the record's log time, which the format makes equal to the
    message's ``t_ns`` (Foxglove fixes carry it in ``timestamp``).
    """
    try:
        spec, required = _fields_of(schema)
    except KeyError:
        spec, required = {}, ("t_ns",)
    t = np.asarray(log_times, dtype=np.int64)
    fast = None
    if blobs and schema != FOXGLOVE_LOCATION_FIX:
        try:
            fast = _fast_numeric(blobs, spec, decimals)
        except (json.JSONDecodeError, UnicodeDecodeError):
            fast = None
    if fast is not None:
        rows = np.arange(len(blobs))
        raw: dict[str, Any] = fast
    else:
        rl, raw = _slow_columns(topic, schema, blobs, spec, skipped)
        rows = np.asarray(rl, dtype=np.int64)
    t = t[rows]
    n = rows.size
    good = np.ones(n, dtype=bool)
    data: dict[str, np.ndarray] = {}
    for k, kind in (spec.items() if spec else ((k, "number") for k in raw)):
        if k in ("t_ns", "timestamp.sec", "timestamp.nsec"):
            continue
        if k in raw:
            arr = raw[k]
        elif kind == "string":
            arr = np.array([""] * n, dtype=object)
        else:
            arr = np.full((n, kind) if isinstance(kind, int) else n, np.nan)
        if isinstance(kind, int) and (arr.ndim != 2 or arr.shape[1] != kind):
            arr = np.full((n, kind), np.nan)
        if k in required and kind != "string":
            fin = np.isfinite(arr) if arr.ndim == 1 else np.all(np.isfinite(arr), axis=1)
            bad = good & ~fin
            if np.any(bad):
                _bump(skipped, topic, f"'{k}' missing or not finite", int(bad.sum()))
                good &= fin
        if kind == "integer":
            arr = np.where(np.isfinite(arr), arr, -1).astype(np.int64)
        data[k] = arr
    if schema == FOXGLOVE_LOCATION_FIX and n:
        sec = np.asarray(raw.get("timestamp.sec", np.zeros(n)), dtype=np.float64)
        nsec = np.asarray(raw.get("timestamp.nsec", np.zeros(n)), dtype=np.float64)
        ok = np.isfinite(sec) & np.isfinite(nsec)
        t = np.where(ok, np.nan_to_num(sec).astype(np.int64) * 1_000_000_000
                     + np.nan_to_num(nsec).astype(np.int64), t)
    # time order: drop samples going backwards or repeating a time (counted)
    idx = np.flatnonzero(good)
    if idx.size:
        tt = t[idx]
        running = np.maximum.accumulate(tt)
        back = np.zeros(idx.size, dtype=bool)
        back[1:] = tt[1:] < running[:-1]
        dup = np.zeros(idx.size, dtype=bool)
        dup[1:] = (tt[1:] == running[:-1]) & ~back[1:]
        if np.any(back):
            _bump(skipped, topic, "time going backwards", int(back.sum()))
        if np.any(dup):
            _bump(skipped, topic, "duplicated time", int(dup.sum()))
        idx = idx[~(back | dup)]
    if idx.size == n:  # nothing skipped: keep the arrays as decoded
        return Columns(topic, t, data)
    return Columns(topic, t[idx], {k: v[idx] for k, v in data.items()})


def _declared_decimals(declared: set[str]) -> dict[str, int] | None:
    """The decimals all channels of a topic declare, or None (none, or they disagree)."""
    if len(declared) != 1:
        return None
    text = next(iter(declared))
    if not text:
        return None
    try:
        dec = json.loads(text)
        return {str(k): int(v) for k, v in dec.items() if 0 <= int(v) <= 15}
    except (json.JSONDecodeError, TypeError, ValueError, AttributeError):
        return None


def _to_float(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def read_run(path: str | Path, topics: Iterable[str] | None = None) -> Run:
    """Load a run into columns per topic.

    Args:
        path: the run's MCAP file.
        topics: only these topics (default: all).

    Raises:
        InputError: the file is missing or unreadable.
        FormatError: it is not an MCAP run at all.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected an MCAP run file")
    want = frozenset(topics) if topics is not None else None
    scan = _scan(p, want)
    skipped: dict[tuple[str, str], int] = {}
    by_topic: dict[str, tuple[str, list[bytes], list[int]]] = {}
    decimals: dict[str, set[str]] = {}
    for cid, (topic, schema) in scan.channels.items():
        if want is not None and topic not in want:
            continue
        entry = by_topic.setdefault(topic, (schema, [], []))
        entry[1].extend(scan.payloads.get(cid, []))
        entry[2].extend(scan.log_times.get(cid, []))
        decimals.setdefault(topic, set()).add(
            scan.channel_meta.get(cid, {}).get(DECIMALS_METADATA, ""))
    out = {t: _decode_topic(t, sch, blobs, lts, skipped, _declared_decimals(decimals[t]))
           for t, (sch, blobs, lts) in by_topic.items()}
    metadata = scan.metadata
    vehicle = VehicleConfig()
    if VEHICLE_METADATA in metadata:
        try:
            vehicle = VehicleConfig.from_dict(json.loads(metadata[VEHICLE_METADATA]["json"]),
                                              where=f"{p} metadata {VEHICLE_METADATA}")
        except (KeyError, json.JSONDecodeError):
            raise FormatError(f"{p}: metadata {VEHICLE_METADATA} is not valid JSON") from None
    return Run(str(p), vehicle, out, metadata, ReadReport(skipped, scan.broken))


@dataclass(frozen=True)
class Message:
    """One message of a merged stream: topic, time and its fields (arrays as numpy rows)."""

    topic: str
    t_ns: int
    fields: Mapping[str, Any]


def iter_columns(topics: Mapping[str, Columns] | Iterable[Columns]) -> Iterator[Message]:
    """All rows of several topics as one stream in time order (ties: topic order given)."""
    cols = list(topics.values()) if isinstance(topics, Mapping) else list(topics)
    cols = [c for c in cols if len(c)]
    if not cols:
        return
    t_all = np.concatenate([c.t_ns for c in cols])
    which = np.concatenate([np.full(len(c), i, dtype=np.int32) for i, c in enumerate(cols)])
    row = np.concatenate([np.arange(len(c)) for c in cols])
    order = np.lexsort((which, t_all))
    for j in order:
        c = cols[which[j]]
        r = row[j]
        yield Message(c.topic, int(t_all[j]), {k: v[r] for k, v in c.data.items()})


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[Message]:
    """Iterate a run's messages of all (or the given) topics merged in time order."""
    run = read_run(path, topics)
    yield from iter_columns(run.topics)
