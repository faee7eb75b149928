"""``agrinav identify STATIONARY.(mcap|nmea) -o receiver.json [--order 3] [--crs CRS]``:
a receiver's GPS error model from a stationary capture (paper Section II.B)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agrinav.atomic import write_text_atomic
from agrinav.console import EXIT_OK, summary, warn
from agrinav.errors import InputError
from agrinav.identify import DEFAULT_MAX_GAP_S, DEFAULT_ORDER, Identification, identify_receiver


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "identify", help="identify a receiver's GPS error model from a stationary capture",
        description="Stochastic subspace identification of each horizontal axis's position "
        "error about its long-run mean (1 Hz), written as continuous A, B, C in the "
        "data/receivers/ JSON format.")
    p.add_argument("capture", metavar="STATIONARY", help="stationary capture: a run (.mcap, "
                   "its /gps/fix) or an NMEA 0183 log")
    p.add_argument("-o", "--output", required=True, metavar="receiver.json",
                   help="receiver model file to write")
    p.add_argument("--order", type=int, default=DEFAULT_ORDER,
                   help=f"model order per axis (default {DEFAULT_ORDER})")
    p.add_argument("--crs", default=None,
                   help="projected CRS of the error axes, e.g. EPSG:2393 (default: UTM zone "
                   "of the first fix)")
    p.add_argument("--name", default=None,
                   help="receiver name in the model (default: the output file's stem)")
    p.add_argument("--rows", type=int, default=None,
                   help="Hankel block rows (default: 60, fewer for short captures)")
    p.add_argument("--max-gap", type=float, default=DEFAULT_MAX_GAP_S, metavar="S",
                   help=f"longest outage bridged by interpolation, s (default "
                   f"{DEFAULT_MAX_GAP_S:g}); longer ones cut the series and are counted")
    p.set_defaults(func=_identify)


@dataclass(frozen=True)
class StationaryCapture:
    """Fixes of a stationary capture in a projected frame.

    Attributes:
        t_s: (K,) fix times, s since the first fix.
        pos_en_m: (K, 2) East/North, m; alt_m, hdop, vdop: (K,).
        reference_en_m: (2,) mean RTK reference position when the run has one, m.
        crs: the projected frame; skipped: notes on what the reader skipped.
    """

    t_s: np.ndarray
    pos_en_m: np.ndarray
    alt_m: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    reference_en_m: np.ndarray | None
    crs: str
    skipped: list[str]


def load_stationary(path: str, crs: str | None = None) -> StationaryCapture:
    """Read the fixes of a stationary MCAP run or NMEA log (fix quality 0 dropped, counted).

    Raises:
        InputError: missing file, no usable fixes.
    """
    from agrinav.frames import geodetic_to_enu, resolve_crs
    from agrinav.runformat import read_run

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    ref = None
    notes: list[str] = []
    with open(p, "rb") as fh:
        magic = fh.read(8)
    if magic.startswith(b"\x89MCAP"):
        run = read_run(p, topics=["/gps/fix", "/reference/fix"])
        notes += run.report.lines()
        fix = run.get("/gps/fix")
        if fix is None:
            raise InputError(f"{p}: run has no GPS fixes (/gps/fix)")
        reffix = run.get("/reference/fix")
    else:
        from agrinav.importers.nmea import read_nmea

        fix, _vel, rep = read_nmea(p)
        notes += rep.summary_lines()
        reffix = None
    q = np.asarray(fix.data.get("fix_quality", np.ones(len(fix))))
    good = q != 0
    if int((~good).sum()):
        notes.append(f"skipped {int((~good).sum())} fixes with fix quality 0 (no fix)")
    fix = fix.select(good)
    if len(fix) < 4:
        raise InputError(f"{p}: only {len(fix)} usable GPS fixes; a stationary capture "
                         f"of some minutes (hours for a good model) is needed")
    lat, lon = fix["latitude_deg"], fix["longitude_deg"]
    crs = resolve_crs(crs, float(lat[0]), float(lon[0]))
    enu = geodetic_to_enu(lat, lon, fix["altitude_m"], crs)
    if reffix is not None:
        r = geodetic_to_enu(reffix["latitude_deg"], reffix["longitude_deg"],
                            reffix["altitude_m"], crs)
        ref = np.mean(r[:, :2], axis=0)

    def col(name: str) -> np.ndarray:
        return np.asarray(fix.data[name], dtype=float) if name in fix.data else \
            np.full(len(fix), np.nan)

    t = (fix.t_ns - fix.t_ns[0]) * 1e-9
    return StationaryCapture(t, enu[:, :2], enu[:, 2], col("hdop"), col("vdop"), ref, crs,
                             notes)


def identify_capture(path: str, order: int = DEFAULT_ORDER, crs: str | None = None,
                     name: str | None = None, rows: int | None = None,
                     max_gap_s: float = DEFAULT_MAX_GAP_S) -> Identification:
    """Identify a receiver model from a stationary capture file (MCAP run or NMEA)."""
    cap = load_stationary(path, crs)
    for line in cap.skipped:
        warn(line)
    return identify_receiver(cap.t_s, cap.pos_en_m, order=order,
                             name=name or Path(path).stem, rows=rows, max_gap_s=max_gap_s,
                             alt_m=cap.alt_m, hdop=cap.hdop, vdop=cap.vdop,
                             reference_en_m=cap.reference_en_m,
                             source=f"{Path(path).name} ({cap.crs})")


def write_receiver(path: str | Path, obj: dict) -> None:
    """Write a receiver model JSON atomically (temporary name, then rename)."""
    p = Path(path)
    text = json.dumps(obj, indent=2) + "\n"
    write_text_atomic(p, text)


def _identify(args: argparse.Namespace) -> int:
    if args.order < 1:
        raise InputError(f"--order must be >= 1, got {args.order}")
    res = identify_capture(args.capture, order=args.order, crs=args.crs,
                           name=args.name or Path(args.output).stem, rows=args.rows,
                           max_gap_s=args.max_gap)
    write_receiver(args.output, res.receiver.to_dict())
    summary(res.summary() + f" -> {args.output}")
    return EXIT_OK
