"""Hypothesis strategies: one input generator per reader of ``readers.py``.

Each mixes structure and noise: well-formed records with hostile fields (huge digit runs,
Unicode digits, extreme numbers, empty and missing fields, times out of range), valid
files cut or with bytes overwritten, and plain random text or bytes. Checksums and headers
are made right where they must be for the hostile field to reach the parser.
"""

from __future__ import annotations

import io
import json
import struct

from hypothesis import strategies as st

# ------------------------------------------------------------------------ atoms

_EXTREME_NUMBERS = ["0", "-0", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "NaN",
                    "9" * 25, "9" * 400, "1" * 4400, "1_000", "0x10", "+5", "-5", "1e", ".",
                    "-", "", " ", "١٢", "6012.0000\u00b2", "\u00b9\u00b2", "2147483648",
                    "9223372036854775808", "18446744073709551616", "100000000000000000000"]

numbers = st.one_of(
    st.sampled_from(_EXTREME_NUMBERS),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(min_value=-1e4, max_value=1e4).map(lambda x: f"{x:.4f}"),
)
junk = st.text(max_size=30)
fields = st.one_of(numbers, junk, st.sampled_from(["A", "V", "N", "S", "E", "W", "M", ""]))


def _checksum(body: str) -> str:
    c = 0
    for ch in body.encode("ascii", "replace"):
        c ^= ch
    return f"{c:02X}"


# ------------------------------------------------------------------------ NMEA

_NMEA_TEMPLATES = {
    "GGA": ["{t}", "6012.{f}", "N", "02448.{f}", "E", "1", "08", "1.0", "40.0", "M", "18.0",
            "M", "", ""],
    "RMC": ["{t}", "A", "6012.{f}", "N", "02448.{f}", "E", "1.5", "90.0", "150525", "", "",
            "A"],
    "VTG": ["90.0", "T", "", "M", "1.5", "N", "2.8", "K", "A"],
    "GSA": ["A", "3", "01", "02", "03", "", "", "", "", "", "", "", "", "", "1.8", "1.0",
            "1.5"],
    "GST": ["{t}", "1.0", "1.0", "1.0", "0.0", "1.0", "1.0", "2.0"],
    "ZDA": ["{t}", "15", "05", "2025", "00", "00"],
}


@st.composite
def nmea_sentence(draw: st.DrawFn) -> str:
    kind = draw(st.sampled_from(sorted(_NMEA_TEMPLATES)))
    vals = list(_NMEA_TEMPLATES[kind])
    sec = draw(st.integers(0, 59))
    for i, v in enumerate(vals):
        vals[i] = v.replace("{t}", f"1200{sec:02d}.00").replace("{f}", "0000")
    for _ in range(draw(st.integers(0, 3))):  # hostile fields
        vals[draw(st.integers(0, len(vals) - 1))] = draw(fields)
    if draw(st.booleans()):
        vals = vals[:draw(st.integers(0, len(vals)))] + draw(st.lists(fields, max_size=3))
    talker = draw(st.sampled_from(["GP", "GN", "GL", "G\u00b2", "", "GPX"]))
    body = ",".join([talker + kind, *vals])
    star = draw(st.sampled_from(["right", "right", "right", "wrong", "none"]))
    if star == "right":
        return f"${body}*{_checksum(body)}"
    return f"${body}*00" if star == "wrong" else f"${body}"


nmea_text = st.one_of(
    st.lists(nmea_sentence(), max_size=25).map("\n".join),
    st.lists(st.one_of(nmea_sentence(), junk), max_size=10).map("\r\n".join),
    st.text(max_size=300),
)


# ------------------------------------------------------------------------ RTKLIB

_POS_HEAD = ("%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)"
             "   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio   vn(m/s)   ve(m/s)"
             "   vu(m/s)")


@st.composite
def rtklib_row(draw: st.DrawFn) -> str:
    date = draw(st.one_of(
        st.builds(lambda y, m, d: f"{y:04d}/{m:02d}/{d:02d}", st.integers(0, 99999),
                  st.integers(0, 13), st.integers(0, 32)),
        st.just("2025/05/15"), fields))
    clock = draw(st.one_of(
        st.builds(lambda h, m, s: f"{h:02d}:{m:02d}:{s:06.3f}", st.integers(0, 10**12),
                  st.integers(0, 99), st.floats(0, 99.9)),
        st.just("12:00:00.000"), fields))
    if draw(st.booleans()):  # GPS week / time of week
        date = draw(st.one_of(st.integers(-5, 10**21).map(str), fields))
        clock = draw(st.one_of(st.floats(-1e6, 1e7).map(str), fields))
    vals = ["60.2", "24.8", "40.0", "1", "8", "0.01", "0.01", "0.03", "0", "0", "0", "0.0",
            "0.0", "0.1", "0.1", "0.0"]
    for _ in range(draw(st.integers(0, 3))):
        vals[draw(st.integers(0, len(vals) - 1))] = draw(fields)
    return " ".join([date, clock, *vals])


rtklib_text = st.one_of(
    st.lists(rtklib_row(), max_size=12).map(lambda rows: "\n".join([_POS_HEAD, *rows])),
    st.builds(lambda head, rows: "\n".join([head, *rows]),
              st.sampled_from(["%  UTC  latitude(deg) longitude(deg) height(m) Q ns",
                               "% GPST latitude(deg) x", "%", "% JST latitude(deg) a b c"]),
              st.lists(st.text(max_size=80), max_size=5)),
    st.text(max_size=300),
)


# ------------------------------------------------------------------------ CSV

def _csv(head: str, width: int) -> st.SearchStrategy[str]:
    t0 = 1_600_000_000.0
    time_cell = st.one_of(st.integers(0, 50).map(lambda k: f"{t0 + 0.01 * k:.2f}"), numbers)
    row = st.builds(lambda t, rest: ",".join([t, *rest]), time_cell,
                    st.lists(st.one_of(numbers, st.just("0.1")), min_size=width - 2,
                             max_size=width + 1))
    return st.one_of(
        st.lists(row, max_size=20).map(lambda rows: "\n".join([head, *rows])),
        st.lists(row, max_size=10).map("\n".join),  # no header
        st.text(max_size=200),
    )


imu_csv_text = _csv("t_s,ax_mps2,ay_mps2,az_mps2,gx_radps,gy_radps,gz_radps", 7)
speed_csv_text = _csv("t_s,wheel_mps,radar_mps", 3)
gps_csv_text = _csv("t_s,lat_deg,lon_deg,alt_m,hdop,vdop,speed_mps,course_deg", 8)


# ------------------------------------------------------------------------ JSON

json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(10**45), 10**45),
              st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=10)),
    lambda kids: st.one_of(st.lists(kids, max_size=4),
                           st.dictionaries(st.text(max_size=8), kids, max_size=4)),
    max_leaves=20,
)

_VEHICLE = {"name": "t", "wheelbase_m": 2.6, "gps_antenna_m": [1, 0, 3],
            "imu_lever_arm_m": [0.5, 0.3, 2.6], "imu_mounting_rpy_rad": [0, 0, 0],
            "hitch": {"pivot_m": [-1.2, 0, 0.5], "working_distance_m": 4.0},
            "receiver": "generic", "sensors": {}}
_CALIBRATION = {"magnetometer": {"hard_iron": [0, 0, 0], "soft_iron": [[1, 0, 0], [0, 1, 0],
                                                                      [0, 0, 1]],
                                 "heading_offset_rad": 0.0, "course_delay_s": 0.0},
                "mounting": {"roll_rad": 0.0, "pitch_rad": 0.0, "procedure": "static"}}
_RECEIVER = {"name": "r", "driving_noise_scale": 1.0,
             "axes": {"x": {"A": [[-0.1]], "B": [0.1], "C": [1.0]}},
             "hdop_range": [0.8, 2.5], "white_decorrelation_s": 1.0}


def _mutated(base: dict) -> st.SearchStrategy[bytes]:
    @st.composite
    def build(draw: st.DrawFn) -> bytes:
        obj = json.loads(json.dumps(base))
        for _ in range(draw(st.integers(1, 3))):
            node = obj
            keys = list(node)
            key = draw(st.sampled_from(keys))
            while isinstance(node.get(key), dict) and draw(st.booleans()):
                node = node[key]
                if not node:
                    break
                key = draw(st.sampled_from(list(node)))
            node[key] = draw(json_values)
        return json.dumps(obj).encode()
    return build()


def _json_text(base: dict) -> st.SearchStrategy[bytes]:
    return st.one_of(
        _mutated(base),
        json_values.map(lambda v: json.dumps(v).encode()),
        st.integers(1, 200_000).map(lambda n: b"[" * n),
        st.integers(1, 6000).map(lambda n: b'{"wheelbase_m": ' + b"7" * n + b"}"),
        st.binary(max_size=200),
        st.sampled_from([b"NaN", b'{"a": Infinity}', b"\xef\xbb\xbf{}", b"", b"{", b"[]"]),
    )


vehicle_json = _json_text(_VEHICLE)
calibration_json = _json_text(_CALIBRATION)
receiver_json = _json_text(_RECEIVER)


# ------------------------------------------------------------------------ MCAP

_T0 = 1_747_296_000_000_000_000
_TOPICS = [("/gps/fix", "agrinav.GnssFix"), ("/imu", "agrinav.Imu"),
           ("/vehicle/wheel_speed", "agrinav.Speed"), ("/estimate/x/fix",
                                                       "foxglove.LocationFix")]
_GOOD = {
    "/gps/fix": b'{"t_ns":%d,"latitude_deg":60.2,"longitude_deg":24.8,"altitude_m":40.0}',
    "/imu": b'{"t_ns":%d,"accel_mps2":[0.1,0.2,9.8],"gyro_radps":[0.0,0.0,0.1]}',
    "/vehicle/wheel_speed": b'{"t_ns":%d,"speed_mps":1.5}',
    "/estimate/x/fix": b'{"timestamp":{"sec":1747296000,"nsec":%d},"latitude":60.2,'
                       b'"longitude":24.8,"altitude":40.0}',
}


@st.composite
def _mcap_messages(draw: st.DrawFn) -> bytes:
    """A file from the mcap package's writer with hostile payloads, times and metadata."""
    from mcap.writer import CompressionType, IndexType, Writer

    buf = io.BytesIO()
    chunked = draw(st.booleans())
    w = Writer(buf, compression=CompressionType.ZSTD if chunked else CompressionType.NONE,
               use_chunking=chunked,
               index_types=draw(st.sampled_from([IndexType.ALL, IndexType.NONE])))
    w.start()
    if draw(st.booleans()):
        veh = draw(st.one_of(vehicle_json, st.just(json.dumps(_VEHICLE).encode())))
        w.add_metadata("agrinav.vehicle", {"json": veh.decode("utf-8", "replace")})
    cids = {}
    for topic, schema in _TOPICS:
        sid = w.register_schema(schema, "jsonschema", b"{}")
        meta = {}
        if draw(st.integers(0, 3)) == 0:
            meta = {"agrinav.fixed_layout": draw(st.one_of(
                st.just('{"t_ns":0,"speed_mps":4}'), json_values.map(json.dumps)))}
        cids[topic] = w.register_channel(topic, "json", sid, meta)
    n = draw(st.integers(0, 12))
    for i in range(n):
        topic = draw(st.sampled_from([t for t, _ in _TOPICS]))
        t = draw(st.one_of(st.just(_T0 + i * 10**7), st.integers(0, 2**64 - 1)))
        payload = draw(st.one_of(
            st.just(_GOOD[topic] % (t % 10**9)),
            json_values.map(lambda v: json.dumps(v).encode()),
            st.integers(1, 200_000).map(lambda k: b"[" * k),
            st.integers(1, 6000).map(lambda k: b'{"t_ns":1,"speed_mps":' + b"9" * k + b"}"),
            st.binary(max_size=40)))
        w.add_message(cids[topic], t, payload, t, i)
    w.finish()
    return buf.getvalue()


_FIELD_VALUES = [0, 1, 0xFF, 0xFFFF, 0xFFFFFFFF, 2**31, 2**63, 2**63 + 1, 2**64 - 1]


@st.composite
def _mcap_corrupted(draw: st.DrawFn) -> bytes:
    """A valid file with length or offset fields overwritten, bytes flipped or cut."""
    data = bytearray(draw(_mcap_messages()))
    for _ in range(draw(st.integers(1, 4))):
        _corrupt(draw, data)
    return bytes(data)


def _corrupt(draw: st.DrawFn, data: bytearray) -> None:
    """One damage to a file in place: a length or offset field overwritten, a byte flipped,
    the file cut, or bytes inserted."""
    what = draw(st.sampled_from(["u32", "u64", "byte", "cut", "insert"]))
    at = draw(st.integers(0, max(len(data) - 1, 0)))
    if what == "u32":
        value = draw(st.sampled_from(_FIELD_VALUES)) & 0xFFFFFFFF
        data[at:at + 4] = struct.pack("<I", value)
    elif what == "u64":
        data[at:at + 8] = struct.pack("<Q", draw(st.sampled_from(_FIELD_VALUES)))
    elif what == "byte" and data:
        data[at] = draw(st.integers(0, 255))
    elif what == "cut":
        del data[at:]
    elif what == "insert":
        data[at:at] = draw(st.binary(max_size=16))


mcap_bytes = st.one_of(_mcap_messages(), _mcap_corrupted(), _mcap_corrupted(),
                       st.binary(max_size=100).map(lambda b: b"\x89MCAP0\r\n" + b))

detect_bytes = st.one_of(nmea_text.map(str.encode), rtklib_text.map(str.encode),
                         gps_csv_text.map(str.encode), st.binary(max_size=200))


# ------------------------------------------------------------------------ CAN logs

_CAN_IDS = [0x0CFE4880, 0x0CFE4980, 0x0CFEF100, 0x18FE48F0, 0x18FE49F0, 0x0CFE48FF, 0x7FF,
            0x1FFFFFFF, 0]


@st.composite
def _candump_line(draw: st.DrawFn) -> str:
    """One candump -L line, ``(t) iface id#data``, with hostile time, id and data."""
    t = draw(st.one_of(st.floats(1.7e9, 1.8e9).map(lambda x: f"{x:.6f}"), numbers))
    cid = draw(st.one_of(st.sampled_from(_CAN_IDS), st.integers(0, 2**40)))
    ident = draw(st.one_of(st.just(f"{cid:08X}"), st.just(f"{cid:X}"), junk))
    data = draw(st.one_of(st.binary(min_size=0, max_size=12).map(bytes.hex),
                          st.just("FFFFFFFFFFFFFFFF"), st.just("R"), st.just("0"), junk))
    sep = draw(st.sampled_from(["#", "##", "#R", ""]))
    return f"({t}) {draw(st.sampled_from(['can0', '', 'vcan1']))} {ident}{sep}{data}"


can_text = st.one_of(
    st.lists(_candump_line(), max_size=30).map("\n".join),
    st.lists(st.one_of(_candump_line(), junk), max_size=30).map("\n".join),
    st.text(max_size=300),
)


@st.composite
def _can_binary(draw: st.DrawFn) -> tuple[str, bytes]:
    """An ASC or BLF file from python-can's own writer with hostile frames, then maybe
    corrupted: (suffix, bytes)."""
    import tempfile
    from pathlib import Path

    import can

    suffix = draw(st.sampled_from([".asc", ".blf"]))
    writer = can.ASCWriter if suffix == ".asc" else can.BLFWriter
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"w{suffix}"
        with writer(str(path)) as w:
            for _ in range(draw(st.integers(0, 12))):
                w.on_message_received(can.Message(
                    timestamp=draw(st.floats(0.0, 4e9)),
                    arbitration_id=draw(st.one_of(st.sampled_from(_CAN_IDS[:-3]),
                                                  st.integers(0, 0x1FFFFFFF))),
                    is_extended_id=True, data=draw(st.binary(max_size=8)), channel=0))
        data = bytearray(path.read_bytes())
    if suffix == ".asc":  # the writer's first line is the wall-clock date: fixed here
        data[:data.index(b"\n")] = b"date Thu May 15 08:00:00.000 2025"
    for _ in range(draw(st.integers(0, 3))):
        _corrupt(draw, data)
    return suffix, bytes(data)


can_logs = st.one_of(can_text.map(lambda s: (".log", s.encode("utf-8", "replace"))),
                     _can_binary())


# ------------------------------------------------------------------------ ROS bags

_HOSTILE_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                            st.sampled_from([60.1, 24.9, 95.0, 200.0, 1e300, -1e300]))


@st.composite
def _bag(draw: st.DrawFn) -> tuple[str, bytes]:
    """A ROS 1 bag or the .mcap file of a ROS 2 bag from rosbags' own writers, messages of
    every type agrinav reads with hostile values and stamps, then maybe corrupted:
    (storage, bytes)."""
    import tempfile
    from pathlib import Path

    from support.bags import BagBuilder, write_bag

    from agrinav.importers.rosbag import IMU, NAVSATFIX, ODOMETRY, SENTENCE, TWIST

    storage = draw(st.sampled_from(["ros1", "mcap"]))
    b = BagBuilder()
    t0 = 1_747_296_000 * 10**9
    n = draw(st.integers(0, 6))
    max_ns = (2**31 - 1) * 10**9  # a ROS time's seconds are 32-bit
    stamps = [draw(st.one_of(st.just(t0 + k * 10**8), st.integers(0, max_ns))) for k in range(n)]
    f = _HOSTILE_FLOATS
    msgs = {
        "/fix": (NAVSATFIX, [(t, b.navsatfix(t, draw(f), draw(f), draw(f))) for t in stamps]),
        "/imu": (IMU, [(t, b.imu(t, (draw(f), 0.0, 9.8), (0.0, 0.0, draw(f))))
                       for t in stamps]),
        "/odom": (ODOMETRY, [(t, b.odometry(t, draw(f))) for t in stamps]),
        "/radar": (TWIST, [(t, b.twist(t, (draw(f), 0.0, 0.0))) for t in stamps]),
        "/nmea": (SENTENCE, [(t, b.sentence(t, draw(nmea_sentence()))) for t in stamps]),
    }
    keep = draw(st.sets(st.sampled_from(sorted(msgs)), min_size=1))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / ("w.bag" if storage == "ros1" else "w")
        write_bag(path, storage, {k: v for k, v in msgs.items() if k in keep},
                  recv_delay_ns=draw(st.sampled_from([0, 3_000_000])))
        file = path if storage == "ros1" else next(path.glob("*.mcap"))
        data = bytearray(file.read_bytes())
    for _ in range(draw(st.integers(0, 3))):
        _corrupt(draw, data)
    return storage, bytes(data)


bags = st.one_of(_bag(), _bag(), st.binary(max_size=100).map(
    lambda b: ("ros1", b"#ROSBAG V2.0\n" + b)))

STRATEGIES = {
    "nmea": nmea_text, "rtklib": rtklib_text, "imu_csv": imu_csv_text,
    "speed_csv": speed_csv_text, "gps_csv": gps_csv_text, "mcap": mcap_bytes,
    "detect": detect_bytes, "vehicle_json": vehicle_json,
    "calibration_json": calibration_json, "receiver_json": receiver_json,
    "can_log": can_logs, "rosbag": bags,
}
