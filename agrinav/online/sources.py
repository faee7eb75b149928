"""Live inputs of the online mode: NMEA and JSON-line sensor streams, and run replay.

Source syntax (``agrinav online SOURCE...``; docs/online.md has examples):

- ``serial:DEVICE[:BAUD]`` (alias ``nmea+serial:``): NMEA 0183 from a serial port (default
  4800 baud, the NMEA standard rate).
- ``nmea+tcp://HOST:PORT``: NMEA from a TCP server (a receiver or an NTRIP/serial bridge);
  we connect as a client and reconnect on our own after the link drops.
- ``nmea+udp://[HOST]:PORT``: NMEA datagrams; we listen on HOST (127.0.0.1 by default).
- ``json+udp://[HOST]:PORT``: sensor messages as JSON lines in UDP datagrams (one or more
  lines per datagram); we listen on HOST (127.0.0.1 by default).
- ``json+serial:DEVICE[:BAUD]``: the same JSON lines from a serial port (default 115200).
- ``replay:RUN.mcap``: a logged run, paced in real time or ``--replay-rate`` times faster.

A JSON line is one object ``{"topic": "/imu", "t_ns": ..., <run-format fields>}``: the
topic is one of :data:`INPUT_TOPICS`, the fields are the run format's (DESIGN.md "Log
format"; e.g. ``accel_mps2`` [3] and ``gyro_radps`` [3] for ``/imu``, ``speed_mps`` for the
speeds). ``t_ns`` (UNIX ns, UTC) may be left out; the message is then stamped on arrival.

NMEA text is decoded by :func:`agrinav.importers.nmea.parse_nmea_lines`, one epoch at a
time: the lines of an epoch are collected until a sentence with a new time of day arrives,
or until the line has been quiet for ``epoch_gap_s`` (receivers send an epoch's sentences
back to back). Malformed lines and messages are counted in :class:`Health` by reason and
ignored; a source never stops on bad input.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from agrinav.console import warn
from agrinav.errors import InputError
from agrinav.online.health import Health
from agrinav.runformat import json_schema, read_run, schema_for_topic

INPUT_TOPICS: tuple[str, ...] = (
    "/imu",
    "/gps/fix",
    "/gps/velocity",
    "/vehicle/wheel_speed",
    "/vehicle/radar_speed",
    "/vehicle/steering_angle",
    "/vehicle/hitch_angle",
)
MAX_LINE_BYTES = 4096
NMEA_DEFAULT_BAUD = 4800
JSON_DEFAULT_BAUD = 115200
DEFAULT_LISTEN_HOST = "127.0.0.1"


class SourceKind(Enum):
    NMEA_SERIAL = "serial"
    NMEA_TCP = "nmea+tcp"
    NMEA_UDP = "nmea+udp"
    JSON_UDP = "json+udp"
    JSON_SERIAL = "json+serial"
    REPLAY = "replay"


@dataclass(frozen=True)
class SourceSpec:
    """One parsed SOURCE argument. ``host``/``port`` for network sources, ``device``/``baud``
    for serial ones, ``path`` for replay; ``text`` is the argument as given."""

    kind: SourceKind
    text: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    path: str = ""

    @property
    def live(self) -> bool:
        return self.kind is not SourceKind.REPLAY


@dataclass(frozen=True)
class InputMessage:
    """One sensor message on its way to the estimator.

    Attributes:
        topic: run-format topic.
        t_ns: measurement time, UNIX ns (UTC).
        fields: run-format fields (numbers as float/int, vectors as float64 arrays).
        recv_ns: arrival time on ``time.perf_counter_ns``'s clock (for latency).
        source: the SOURCE text it came from.
    """

    topic: str
    t_ns: int
    fields: Mapping[str, Any]
    recv_ns: int
    source: str


Emit = Callable[[InputMessage], None]

_NET = re.compile(r"^(?P<host>\[[^\]]*\]|[^:/]*):(?P<port>\d+)$")


def _host_port(rest: str, text: str, default_host: str) -> tuple[str, int]:
    m = _NET.match(rest)
    if not m:
        raise InputError(f"source '{text}': expected HOST:PORT after '//'")
    host = m.group("host").strip("[]") or default_host
    port = int(m.group("port"))
    if not 0 <= port <= 65535:
        raise InputError(f"source '{text}': port {port} out of range 0-65535")
    return host, port


def _device_baud(rest: str, text: str, default_baud: int) -> tuple[str, int]:
    device, baud = rest, default_baud
    head, sep, tail = rest.rpartition(":")
    if sep and tail.isdigit():
        device, baud = head, int(tail)
    if not device:
        raise InputError(f"source '{text}': expected a serial device, e.g. serial:/dev/ttyUSB0")
    if baud <= 0:
        raise InputError(f"source '{text}': baud rate must be > 0")
    return device, baud


def parse_source(text: str) -> SourceSpec:
    """Parse one SOURCE argument (syntax in the module docstring).

    Raises:
        InputError: unknown scheme or malformed address.
    """
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise InputError(f"source '{text}': expected SCHEME:ADDRESS (serial:, nmea+tcp://, "
                         "nmea+udp://, json+udp://, json+serial:, replay:)")
    if scheme in ("serial", "nmea+serial"):
        dev, baud = _device_baud(rest, text, NMEA_DEFAULT_BAUD)
        return SourceSpec(SourceKind.NMEA_SERIAL, text, device=dev, baud=baud)
    if scheme == "json+serial":
        dev, baud = _device_baud(rest, text, JSON_DEFAULT_BAUD)
        return SourceSpec(SourceKind.JSON_SERIAL, text, device=dev, baud=baud)
    if scheme == "replay":
        if not rest:
            raise InputError(f"source '{text}': expected replay:RUN.mcap")
        return SourceSpec(SourceKind.REPLAY, text, path=rest)
    kinds = {"nmea+tcp": SourceKind.NMEA_TCP, "nmea+udp": SourceKind.NMEA_UDP,
             "json+udp": SourceKind.JSON_UDP}
    if scheme in kinds:
        if not rest.startswith("//"):
            raise InputError(f"source '{text}': expected {scheme}://HOST:PORT")
        host, port = _host_port(rest[2:], text, DEFAULT_LISTEN_HOST)
        if scheme == "nmea+tcp" and port == 0:
            raise InputError(f"source '{text}': a TCP server's port must be > 0")
        return SourceSpec(kinds[scheme], text, host=host, port=port)
    raise InputError(f"source '{text}': unknown scheme '{scheme}' (expected serial, "
                     "nmea+tcp, nmea+udp, json+udp, json+serial or replay)")


# ----------------------------------------------------------------------- line decoding


class LineFramer:
    """Splits a byte stream into text lines (LF, CR LF or CR); a line longer than
    :data:`MAX_LINE_BYTES` is thrown away and counted."""

    def __init__(self, health: Health, label: str) -> None:
        self._buf = b""
        self._health = health
        self._label = label

    def feed(self, data: bytes) -> list[str]:
        buf = self._buf + data
        parts = re.split(rb"\r\n|\n|\r", buf)
        self._buf = parts.pop()
        if len(self._buf) > MAX_LINE_BYTES:
            self._health.malformed(f"{self._label}: line longer than {MAX_LINE_BYTES} bytes")
            self._buf = b""
        out = []
        for p in parts:
            if len(p) > MAX_LINE_BYTES:
                self._health.malformed(f"{self._label}: line longer than {MAX_LINE_BYTES} "
                                       "bytes")
            elif p.strip():
                out.append(p.decode("ascii", "replace"))
        return out


@dataclass(frozen=True)
class _FieldRule:
    kind: str  # "number", "integer" or "array"
    size: int
    required: bool


def _rules(topic: str) -> dict[str, _FieldRule]:
    schema = json_schema(schema_for_topic(topic))
    req = set(schema["required"])
    out = {}
    for name, prop in schema["properties"].items():
        if name == "t_ns":
            continue
        if prop["type"] == "array":
            out[name] = _FieldRule("array", int(prop["maxItems"]), name in req)
        else:
            out[name] = _FieldRule(prop["type"], 0, name in req)
    return out


_RULES: dict[str, dict[str, _FieldRule]] = {t: _rules(t) for t in INPUT_TOPICS}


def _finite_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def validate_fields(topic: str, obj: Mapping[str, Any]) -> tuple[dict[str, Any] | None, str]:
    """Check a message's fields against the run format's schema of ``topic``.

    Returns ``(fields, "")`` with vectors as float64 arrays, or ``(None, reason)``. Fields
    not in the schema are ignored; an optional field that is present must be valid too.
    """
    rules = _RULES.get(topic)
    if rules is None:
        return None, f"unknown topic '{topic}'"
    out: dict[str, Any] = {}
    for name, rule in rules.items():
        v = obj.get(name)
        if v is None:
            if rule.required:
                return None, f"{topic}: missing '{name}'"
            continue
        if rule.kind == "array":
            if (not isinstance(v, list) or len(v) != rule.size
                    or not all(_finite_number(x) for x in v)):
                return None, f"{topic}: '{name}' must be {rule.size} finite numbers"
            out[name] = np.array(v, dtype=np.float64)
        elif rule.kind == "integer":
            if not isinstance(v, int) or isinstance(v, bool):
                return None, f"{topic}: '{name}' must be an integer"
            out[name] = int(v)
        else:
            if not _finite_number(v):
                return None, f"{topic}: '{name}' must be a finite number"
            out[name] = float(v)
    return out, ""


def decode_json_line(line: str, health: Health, source: str,
                     recv_ns: int | None = None) -> InputMessage | None:
    """One JSON line -> an :class:`InputMessage`, or None (counted in ``health``)."""
    recv = time.perf_counter_ns() if recv_ns is None else recv_ns
    try:
        obj = json.loads(line)
    except (json.JSONDecodeError, ValueError):
        health.malformed(f"{source}: not a JSON object")
        return None
    if not isinstance(obj, dict):
        health.malformed(f"{source}: not a JSON object")
        return None
    topic = obj.get("topic")
    if not isinstance(topic, str):
        health.malformed(f"{source}: no 'topic'")
        return None
    t_ns = obj.get("t_ns")
    if t_ns is None:
        t_ns = time.time_ns()
    elif not isinstance(t_ns, int) or isinstance(t_ns, bool) or t_ns <= 0:
        health.malformed(f"{source}: 't_ns' must be a positive integer (UNIX ns)")
        return None
    fields, reason = validate_fields(topic, obj)
    if fields is None:
        health.malformed(f"{source}: {reason}")
        return None
    return InputMessage(topic, int(t_ns), fields, recv, source)


_TIMED = ("GGA", "RMC", "GST", "ZDA", "GLL")
_DAY_NS = 86_400 * 1_000_000_000


def _time_key(line: str) -> str | None:
    """The time-of-day field of a timed sentence (the epoch key), else None. Only the
    grouping key is read here; decoding is left to the importer's decoder."""
    s = line.lstrip()
    if len(s) < 7 or s[0] not in "$!" or s[3:6] not in _TIMED:
        return None
    parts = s.split(",", 2)
    return parts[1] if len(parts) > 1 else None


class NmeaEpochDecoder:
    """Collects NMEA lines per epoch and decodes each complete epoch with the importer's
    :func:`~agrinav.importers.nmea.parse_nmea_lines`.

    A GGA-only receiver never gives the date: the date of the last dated fix is used, else
    today's UTC date; a time of day that wraps past midnight moves it a day on.
    """

    def __init__(self, health: Health, source: str, epoch_gap_s: float = 0.05) -> None:
        self._health = health
        self._source = source
        self._gap_s = epoch_gap_s
        self._lines: list[str] = []
        self._key: str | None = None
        self._last_mono = 0.0
        self._first_recv_ns = 0
        self._date = _dt.datetime.now(_dt.UTC).date()
        self._last_t_ns: int | None = None

    def feed(self, line: str, now_mono: float | None = None) -> list[InputMessage]:
        """Take one line; returns the messages of an epoch it completed (if any)."""
        now = time.monotonic() if now_mono is None else now_mono
        out: list[InputMessage] = []
        key = _time_key(line)
        if key is not None and self._key is not None and key != self._key and self._lines:
            out = self.flush()
        if not self._lines:
            self._first_recv_ns = time.perf_counter_ns()
        if key is not None:
            self._key = key
        self._lines.append(line)
        self._last_mono = now
        if len(self._lines) > 64:  # no time field ever: do not grow without bound
            out += self.flush()
        return out

    def poll(self, now_mono: float | None = None) -> list[InputMessage]:
        """Decode the open epoch when the line has been quiet for the epoch gap."""
        now = time.monotonic() if now_mono is None else now_mono
        if self._lines and now - self._last_mono >= self._gap_s:
            return self.flush()
        return []

    def flush(self) -> list[InputMessage]:
        """Decode the lines collected so far as one epoch."""
        from agrinav.importers.nmea import parse_nmea_lines

        lines, self._lines, self._key = self._lines, [], None
        if not lines:
            return []
        fix, vel, report = parse_nmea_lines(lines, source=self._source, date=self._date)
        for reason, n in report.skipped.items():
            self._health.malformed(f"{self._source}: {reason}", n)
        recv = self._first_recv_ns
        out: list[InputMessage] = []
        for cols in (fix, vel):
            names = list(cols.data)
            for i in range(len(cols)):
                t_ns = self._roll(int(cols.t_ns[i]))
                f: dict[str, Any] = {}
                for k in names:
                    v = cols.data[k][i]
                    if v.dtype.kind == "f":
                        if math.isfinite(float(v)):
                            f[k] = float(v)
                    else:
                        f[k] = int(v)
                out.append(InputMessage(cols.topic, t_ns, f, recv, self._source))
        if out:
            self._date = _dt.datetime.fromtimestamp(out[-1].t_ns * 1e-9, _dt.UTC).date()
        return out

    def _roll(self, t_ns: int) -> int:
        if self._last_t_ns is not None and t_ns < self._last_t_ns - _DAY_NS // 2:
            t_ns += _DAY_NS
        self._last_t_ns = t_ns
        return t_ns


# ----------------------------------------------------------------------------- sources


class Source(threading.Thread, ABC):
    """A daemon thread that reads one source and emits messages until ``stop`` is set.
    ``finite`` sources (replay) end on their own; ``finished`` is set when they do."""

    finite = False

    def __init__(self, spec: SourceSpec, emit: Emit, health: Health,
                 stop: threading.Event) -> None:
        super().__init__(name=f"source {spec.text}", daemon=True)
        self.spec = spec
        self.emit = emit
        self.health = health
        self.stop = stop
        self.finished = threading.Event()
        self.error: str = ""

    def run(self) -> None:
        try:
            self.loop()
        finally:
            self.finished.set()

    @abstractmethod
    def loop(self) -> None:
        """Read until ``stop`` is set (or the input ends) and emit what was read."""

    def _deliver(self, msgs: list[InputMessage]) -> None:
        for m in msgs:
            self.health.received(m.topic)
            self.emit(m)


class _LineSource(Source):
    """Shared NMEA/JSON line handling for byte-stream and datagram sources."""

    def __init__(self, spec: SourceSpec, emit: Emit, health: Health,
                 stop: threading.Event) -> None:
        super().__init__(spec, emit, health, stop)
        self.nmea = spec.kind in (SourceKind.NMEA_SERIAL, SourceKind.NMEA_TCP,
                                  SourceKind.NMEA_UDP)
        self.decoder = NmeaEpochDecoder(health, spec.text) if self.nmea else None
        self.framer = LineFramer(health, spec.text)

    def lines(self, lines: list[str]) -> None:
        now = time.monotonic()
        recv = time.perf_counter_ns()
        out: list[InputMessage] = []
        for line in lines:
            if self.decoder is not None:
                out += self.decoder.feed(line, now)
            else:
                m = decode_json_line(line, self.health, self.spec.text, recv)
                if m is not None:
                    out.append(m)
        self._deliver(out)

    def data(self, data: bytes) -> None:
        self.lines(self.framer.feed(data))

    def idle(self) -> None:
        if self.decoder is not None:
            self._deliver(self.decoder.poll())


def _bind_udp(spec: SourceSpec) -> socket.socket:
    family = socket.AF_INET6 if ":" in spec.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    try:
        sock.bind((spec.host, spec.port))
    except OSError as exc:
        sock.close()
        raise InputError(f"source '{spec.text}': cannot listen on {spec.host}:{spec.port} "
                         f"({exc.strerror or exc})") from None
    sock.settimeout(0.02)
    return sock


class UdpSource(_LineSource):
    """Listens for datagrams of NMEA or JSON lines (each datagram ends its last line)."""

    def __init__(self, spec: SourceSpec, emit: Emit, health: Health,
                 stop: threading.Event) -> None:
        super().__init__(spec, emit, health, stop)
        self.sock = _bind_udp(spec)  # bind now so a bad address fails before starting

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def loop(self) -> None:
        try:
            while not self.stop.is_set():
                try:
                    data = self.sock.recv(65535)
                except TimeoutError:
                    self.idle()
                    continue
                except OSError:
                    break
                self.data(data + b"\n")
                self.idle()
        finally:
            self.sock.close()


class TcpClientSource(_LineSource):
    """Connects to a TCP server sending NMEA; reconnects (0.5 s to 5 s back-off)."""

    def loop(self) -> None:
        backoff = 0.5
        while not self.stop.is_set():
            try:
                sock = socket.create_connection((self.spec.host, self.spec.port), timeout=2.0)
            except OSError as exc:
                self.health.add("reconnects")
                self._note(f"cannot connect ({exc.strerror or exc}); retrying")
                self.stop.wait(backoff)
                backoff = min(2 * backoff, 5.0)
                continue
            backoff = 0.5
            sock.settimeout(0.02)
            try:
                while not self.stop.is_set():
                    try:
                        data = sock.recv(65536)
                    except TimeoutError:
                        self.idle()
                        continue
                    if not data:
                        self._note("server closed the connection; reconnecting")
                        break
                    self.data(data)
                    self.idle()
            except OSError as exc:
                self._note(f"connection lost ({exc.strerror or exc}); reconnecting")
            finally:
                sock.close()
                self.idle()

    _last_note = 0.0

    def _note(self, what: str) -> None:
        now = time.monotonic()
        if now - self._last_note > 10.0:  # at most one note per 10 s per source
            self._last_note = now
            warn(f"agrinav online: {self.spec.text}: {what}")


class SerialSource(_LineSource):
    """Reads NMEA or JSON lines from a serial port (pyserial); reopens it after errors
    (a USB adapter unplugged and plugged back)."""

    def loop(self) -> None:
        try:
            import serial
        except ImportError:
            self.error = "pyserial is not installed (pip install pyserial)"
            warn(f"agrinav online: {self.spec.text}: {self.error}")
            return
        noted = False
        while not self.stop.is_set():
            try:
                port = serial.Serial(self.spec.device, self.spec.baud, timeout=0.02)
            except (serial.SerialException, OSError, ValueError) as exc:
                self.health.add("reconnects")
                if not noted:
                    warn(f"agrinav online: {self.spec.text}: cannot open ({exc}); retrying")
                    noted = True
                self.stop.wait(1.0)
                continue
            noted = False
            try:
                while not self.stop.is_set():
                    data = port.read(4096)
                    if data:
                        self.data(data)
                    self.idle()
            except (serial.SerialException, OSError) as exc:
                warn(f"agrinav online: {self.spec.text}: read failed ({exc}); reopening")
            finally:
                port.close()


class ReplaySource(Source):
    """Replays a run's input topics in time order, paced at ``rate`` times real time
    (``rate`` 0: as fast as the estimator takes them). The run is read when the source is
    made, so a missing or broken file fails before anything starts."""

    finite = True

    def __init__(self, spec: SourceSpec, emit: Emit, health: Health, stop: threading.Event,
                 rate: float = 1.0) -> None:
        super().__init__(spec, emit, health, stop)
        if rate < 0 or not math.isfinite(rate):
            raise InputError(f"--replay-rate must be >= 0, got {rate}")
        self.rate = rate
        self.run_data = read_run(Path(spec.path), topics=INPUT_TOPICS)
        for line in self.run_data.report.lines():
            warn(f"agrinav online: {spec.text}: {line}")
        cols = [c for t in INPUT_TOPICS if (c := self.run_data.get(t)) is not None]
        if not cols:
            raise InputError(f"{spec.path}: run has none of the input topics "
                             f"({', '.join(INPUT_TOPICS)})")
        self._cols = cols
        # Per topic, once: (field, column, kind, rows where present or None if all are).
        # Building each message's dict is then indexing only.
        self._plan = [self._field_plan(c.data) for c in cols]
        t_all = np.concatenate([c.t_ns for c in cols])
        which = np.concatenate([np.full(len(c), i, dtype=np.int32) for i, c in enumerate(cols)])
        row = np.concatenate([np.arange(len(c)) for c in cols])
        order = np.lexsort((which, t_all))
        self._t = t_all[order]
        self._which = which[order]
        self._row = row[order]

    @staticmethod
    def _field_plan(data: Mapping[str, np.ndarray]) -> list[tuple[str, Any, np.ndarray | None]]:
        plan = []
        for k, v in data.items():
            if v.ndim == 2:
                ok = np.all(np.isfinite(v), axis=1)
                col: Any = v
            elif v.dtype.kind == "f":
                ok = np.isfinite(v)
                col = v.tolist()  # Python floats: no per-message conversion
            elif v.dtype.kind in "iu":
                ok = v >= 0  # -1 marks an absent optional integer in the run format
                col = v.tolist()
            else:
                ok = np.ones(v.shape[0], dtype=bool)
                col = v
            if not np.any(ok):
                continue
            plan.append((k, col, None if np.all(ok) else ok))
        return plan

    def __len__(self) -> int:
        return int(self._t.size)

    def _fields(self, i: int, r: int) -> dict[str, Any]:
        return {k: col[r] for k, col, ok in self._plan[i] if ok is None or ok[r]}

    def loop(self) -> None:
        # One message at a time: pacing is per message by nature.
        t = self._t
        t_first = int(t[0])
        wall0 = time.perf_counter()
        scale = 1e-9 / self.rate if self.rate > 0 else 0.0
        cols = self._cols
        for j in range(t.size):
            if self.stop.is_set():
                return
            if scale:
                wait = wall0 + (int(t[j]) - t_first) * scale - time.perf_counter()
                if wait > 0.0005:
                    time.sleep(wait)
            i = int(self._which[j])
            topic = cols[i].topic
            self.health.received(topic)
            self.emit(InputMessage(topic, int(t[j]), self._fields(i, int(self._row[j])),
                                   time.perf_counter_ns(), self.spec.text))


def make_source(spec: SourceSpec, emit: Emit, health: Health, stop: threading.Event,
                replay_rate: float = 1.0) -> Source:
    """The source thread for ``spec`` (not started). Listening sockets are bound and replay
    files read here, so bad addresses and files fail before any thread starts."""
    if spec.kind in (SourceKind.NMEA_UDP, SourceKind.JSON_UDP):
        return UdpSource(spec, emit, health, stop)
    if spec.kind is SourceKind.NMEA_TCP:
        return TcpClientSource(spec, emit, health, stop)
    if spec.kind in (SourceKind.NMEA_SERIAL, SourceKind.JSON_SERIAL):
        return SerialSource(spec, emit, health, stop)
    return ReplaySource(spec, emit, health, stop, rate=replay_rate)
