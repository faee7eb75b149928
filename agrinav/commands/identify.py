"""``agrinav identify CAPTURE.(mcap|nmea) -o receiver.json [--order 3] [--crs CRS]``: a
receiver's GPS error model from a stationary capture, or from a run with a reference track
(moving or not: the fixes minus the reference at the antenna), paper Section II.B."""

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
from agrinav.reference_error import ReferenceComparison, is_moving, reference_error


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "identify", help="identify a receiver's GPS error model from a stationary capture or "
        "a run with a reference track",
        description="Stochastic subspace identification of each horizontal axis's position "
        "error (1 Hz), written as continuous A, B, C in the data/receivers/ JSON format. The "
        "error is the fixes minus the run's reference (/reference/fix, the same antenna) "
        "when it has one, moving or not; else the fixes about their long-run mean, which "
        "needs a stationary capture: a moving run without a reference is refused (its "
        "motion and its slow error cannot be told apart).")
    p.add_argument("capture", metavar="CAPTURE", help="a run (.mcap: its /gps/fix, and its "
                   "/reference/fix when present) or a stationary NMEA 0183 log")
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
    p.add_argument("--reference-offset", default="0", metavar="S|auto",
                   help="seconds added to the fixes' times when looking up the reference "
                   "(default 0: the stamps as recorded); 'auto': the offset that fits best "
                   "(always printed for a moving run)")
    p.set_defaults(func=_identify)


@dataclass(frozen=True)
class Capture:
    """Fixes of a capture in a projected frame, and its reference when it has one.

    Attributes:
        t_s: (K,) fix times, s since the first fix.
        pos_enu_m: (K, 3) East/North/Up, m; hdop, vdop: (K,).
        speed_mps: (M,) reported speeds over ground (m/s) or None.
        ref_t_s: (R,) reference times, s since the first fix, or None.
        ref_enu_m: (R, 3) reference antenna positions, m, or None.
        crs: the projected frame; skipped: notes on what the reader skipped.
    """

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    speed_mps: np.ndarray | None
    ref_t_s: np.ndarray | None
    ref_enu_m: np.ndarray | None
    crs: str
    skipped: list[str]


def load_capture(path: str, crs: str | None = None) -> Capture:
    """Read the fixes (fix quality 0 dropped, counted), the speeds and the reference of an
    MCAP run, or the fixes and speeds of an NMEA log.

    Raises:
        InputError: missing file, no usable fixes.
    """
    from agrinav.frames import geodetic_to_enu, resolve_crs
    from agrinav.runformat import read_run

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    notes: list[str] = []
    with open(p, "rb") as fh:
        magic = fh.read(8)
    if magic.startswith(b"\x89MCAP"):
        run = read_run(p, topics=["/gps/fix", "/gps/velocity", "/reference/fix"])
        notes += run.report.lines()
        fix = run.get("/gps/fix")
        if fix is None:
            raise InputError(f"{p}: run has no GPS fixes (/gps/fix)")
        vel = run.get("/gps/velocity")
        reffix = run.get("/reference/fix")
    else:
        from agrinav.importers.nmea import read_nmea

        fix, vel, rep = read_nmea(p)
        notes += rep.summary_lines()
        reffix = None
    q = np.asarray(fix.data.get("fix_quality", np.ones(len(fix))))
    good = q != 0
    if int((~good).sum()):
        notes.append(f"skipped {int((~good).sum())} fixes with fix quality 0 (no fix)")
    fix = fix.select(good)
    if len(fix) < 4:
        raise InputError(f"{p}: only {len(fix)} usable GPS fixes; a stationary capture "
                         f"of some minutes (hours for a good model), or a run with a "
                         f"reference, is needed")
    lat, lon = fix["latitude_deg"], fix["longitude_deg"]
    crs = resolve_crs(crs, float(lat[0]), float(lon[0]))
    enu = geodetic_to_enu(lat, lon, fix["altitude_m"], crs)
    t0 = int(fix.t_ns[0])
    ref_t = ref = None
    if reffix is not None and len(reffix):
        ref = geodetic_to_enu(reffix["latitude_deg"], reffix["longitude_deg"],
                              reffix["altitude_m"], crs)
        ref_t = (reffix.t_ns - t0) * 1e-9

    def col(name: str) -> np.ndarray:
        return np.asarray(fix.data[name], dtype=float) if name in fix.data else \
            np.full(len(fix), np.nan)

    speed = None if vel is None or len(vel) == 0 else np.asarray(vel["speed_mps"], float)
    return Capture((fix.t_ns - t0) * 1e-9, enu, col("hdop"), col("vdop"), speed, ref_t, ref,
                   crs, notes)


def parse_offset(text: str) -> float | None:
    """``--reference-offset``: seconds, or None for 'auto'."""
    if text.strip().lower() == "auto":
        return None
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"--reference-offset: expected seconds or 'auto', got '{text}'") \
            from None
    if not np.isfinite(v):
        raise InputError(f"--reference-offset: expected a finite number, got '{text}'")
    return v


def identify_capture(path: str, order: int = DEFAULT_ORDER, crs: str | None = None,
                     name: str | None = None, rows: int | None = None,
                     max_gap_s: float = DEFAULT_MAX_GAP_S, reference_offset_s: float | None
                     = 0.0) -> tuple[Identification, ReferenceComparison | None]:
    """Identify a receiver model from a capture file (MCAP run or NMEA): against its
    reference when it has one (moving or not), else about the mean of a stationary
    capture. Returns the identification and the comparison with the reference (None
    without one).

    Raises:
        InputError: a moving capture without a reference (one line saying why), or what
            :func:`load_capture` and :func:`agrinav.identify.identify_receiver` raise.
    """
    cap = load_capture(path, crs)
    for line in cap.skipped:
        warn(line)
    name = name or Path(path).stem
    source = f"{Path(path).name} ({cap.crs})"
    if cap.ref_t_s is not None and cap.ref_enu_m is not None:
        rerr = reference_error(cap.t_s, cap.pos_enu_m, cap.ref_t_s, cap.ref_enu_m,
                               offset_s=reference_offset_s)
        what = (f"a {'moving' if rerr.moving else 'stationary'} run's fixes minus its "
                f"reference at the antenna"
                + (f" (reference offset {rerr.applied_offset_s:+.2f} s applied)"
                   if rerr.applied_offset_s else ""))
        res = identify_receiver(rerr.t_s, rerr.error_enu_m[:, :2], order=order, name=name,
                                rows=rows, max_gap_s=max_gap_s, alt_m=rerr.error_enu_m[:, 2],
                                hdop=cap.hdop[rerr.used], vdop=cap.vdop[rerr.used],
                                reference_en_m=np.zeros(2), source=source, series=what)
        return res, rerr
    if is_moving(cap.pos_enu_m[:, :2], cap.speed_mps):
        raise InputError(f"{path}: the receiver moves and the run has no reference "
                         f"(/reference/fix): its error cannot be told from its motion; give "
                         f"a stationary capture or a run with a reference track")
    res = identify_receiver(cap.t_s, cap.pos_enu_m[:, :2], order=order, name=name, rows=rows,
                            max_gap_s=max_gap_s, alt_m=cap.pos_enu_m[:, 2], hdop=cap.hdop,
                            vdop=cap.vdop, source=source)
    return res, None


def write_receiver(path: str | Path, obj: dict) -> None:
    """Write a receiver model JSON atomically (temporary name, then rename)."""
    p = Path(path)
    text = json.dumps(obj, indent=2) + "\n"
    write_text_atomic(p, text)


def _identify(args: argparse.Namespace) -> int:
    if args.order < 1:
        raise InputError(f"--order must be >= 1, got {args.order}")
    res, rerr = identify_capture(args.capture, order=args.order, crs=args.crs,
                                 name=args.name or Path(args.output).stem, rows=args.rows,
                                 max_gap_s=args.max_gap,
                                 reference_offset_s=parse_offset(args.reference_offset))
    write_receiver(args.output, res.receiver.to_dict())
    head = f"{rerr.summary()}: " if rerr is not None else ""
    summary(head + res.summary() + f" -> {args.output}")
    return EXIT_OK
