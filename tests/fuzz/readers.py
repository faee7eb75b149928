"""The fuzz targets: every reader of outside input, each fed one generated input.

A target returns normally or raises :class:`~agrinav.errors.AgrinavError` (the CLI's one
line and exit 2); anything else is a defect. On success the output's invariants are checked
too: times strictly increasing and within 1980-2100 for the importers, positions in range.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agrinav.config import Calibration, ReceiverModel, VehicleConfig, read_json
from agrinav.errors import AgrinavError
from agrinav.importers.can_log import read_can_log
from agrinav.importers.csv_bundle import parse_gps_csv, parse_imu_csv, parse_speed_csv
from agrinav.importers.detect import detect_format
from agrinav.importers.nmea import parse_nmea_lines
from agrinav.importers.plausible import MAX_T_S, MIN_T_S
from agrinav.importers.rosbag import read_bag
from agrinav.importers.rtklib import parse_rtklib_lines
from agrinav.runformat import Columns, read_run

_TMP = Path(tempfile.mkdtemp(prefix="agrinav-fuzz-"))


def _check_columns(cols: Columns, imported: bool) -> None:
    t = cols.t_ns
    assert t.dtype == np.int64 and np.all(np.diff(t) > 0), f"{cols.topic}: time order"
    if imported and len(t):
        assert MIN_T_S * 1e9 <= t[0] and t[-1] < MAX_T_S * 1e9, f"{cols.topic}: time range"
    if "latitude_deg" in cols and len(t) and imported:
        assert np.all(np.abs(cols["latitude_deg"]) <= 90), f"{cols.topic}: latitude"
        assert np.all(np.abs(cols["longitude_deg"]) <= 180), f"{cols.topic}: longitude"


def _lines(text: str) -> list[str]:
    return text.splitlines()


def nmea(text: str) -> None:
    fix, vel, _ = parse_nmea_lines(_lines(text))
    _check_columns(fix, True)
    _check_columns(vel, True)


def rtklib(text: str) -> None:
    fix, vel, _ = parse_rtklib_lines(_lines(text), topic="/gps/fix")
    _check_columns(fix, True)
    _check_columns(vel, True)


def imu_csv(text: str) -> None:
    imu, _ = parse_imu_csv(_lines(text))
    _check_columns(imu, True)


def speed_csv(text: str) -> None:
    cols, _ = parse_speed_csv(_lines(text))
    for c in cols:
        _check_columns(c, True)


def gps_csv(text: str) -> None:
    fix, vel, _ = parse_gps_csv(_lines(text))
    _check_columns(fix, True)
    _check_columns(vel, True)


def _file(data: bytes, name: str) -> Path:
    p = _TMP / name
    p.write_bytes(data)
    return p


def mcap(data: bytes) -> None:
    run = read_run(_file(data, "in.mcap"))
    for c in run.topics.values():
        _check_columns(c, False)
    run.report.lines()


def detect(data: bytes) -> None:
    detect_format(_file(data, "in.txt"))


def vehicle_json(data: bytes) -> None:
    VehicleConfig.from_dict(read_json(_file(data, "vehicle.json")))


def calibration_json(data: bytes) -> None:
    Calibration.from_dict(read_json(_file(data, "calibration.json")))


def receiver_json(data: bytes) -> None:
    ReceiverModel.from_dict(read_json(_file(data, "receiver.json")))


def can_log(log: tuple[str, bytes]) -> None:
    suffix, data = log
    imp = read_can_log(_file(data, f"in{suffix}"))
    for c in imp.columns:
        _check_columns(c, True)


def rosbag(bag: tuple[str, bytes]) -> None:
    storage, data = bag
    if storage == "ros1":
        path = _file(data, "in.bag")
    else:  # a ROS 2 bag's .mcap file, read without its metadata.yaml
        path = _file(data, "in.mcap")
    imp = read_bag(path)
    for c in imp.columns:
        _check_columns(c, True)


READERS: dict[str, Callable] = {
    "nmea": nmea, "rtklib": rtklib, "imu_csv": imu_csv, "speed_csv": speed_csv,
    "gps_csv": gps_csv, "mcap": mcap, "detect": detect, "vehicle_json": vehicle_json,
    "calibration_json": calibration_json, "receiver_json": receiver_json,
    "can_log": can_log, "rosbag": rosbag,
}


def run_reader(name: str, data: str | bytes) -> str:
    """Feed one input to a reader: "ok" or "refused" (an AgrinavError); anything else
    propagates."""
    try:
        READERS[name](data)
    except AgrinavError:
        return "refused"
    return "ok"
