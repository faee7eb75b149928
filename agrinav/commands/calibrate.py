"""``agrinav calibrate magnetometer|mounting RUN.mcap -o CAL.json`` (paper Section III)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from agrinav.config import Calibration, load_calibration
from agrinav.console import EXIT_OK, summary, warn


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate", help="calibrate the magnetometer or the IMU mounting from a run",
        description="Fit a calibration from a run and write it as JSON that import/run "
        "accept (--calibration). If -o names an existing calibration file, the other part "
        "in it is kept.")
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True,
                           parser_class=type(p))
    m = sub.add_parser(
        "magnetometer", help="least-squares fit of the magnetometer heading to GPS course",
        description="Hard and soft iron and the GPS course delay from an arbitrary drive "
        "with enough variation in course (Section III.A).")
    m.add_argument("run", metavar="RUN.mcap", help="run with /imu mag and /gps/velocity")
    m.add_argument("-o", "--output", required=True, metavar="CAL.json",
                   help="calibration file to write (merged if it exists)")
    m.add_argument("--min-speed", type=float, default=1.0, metavar="M_S",
                   help="slowest GPS speed whose course is used, m/s (default 1.0)")
    m.add_argument("--max-turn-rate", type=float, default=0.3, metavar="RAD_S",
                   help="fastest course rate whose samples are used, rad/s (default 0.3)")
    m.add_argument("--max-delay", type=float, default=4.0, metavar="S",
                   help="largest GPS course delay scanned, s (default 4.0)")
    m.add_argument("--inclination-deg", type=float, default=None, metavar="DEG",
                   help="Earth field inclination, deg (default: dipole model at the first "
                   "fix); only matters for tilt compensation on slopes")
    m.set_defaults(func=_magnetometer)
    n = sub.add_parser(
        "mounting", help="IMU installation roll and pitch (static or path procedure)",
        description="Roll and pitch of the IMU case relative to the tractor (Section III.B): "
        "'static' stands still in two opposite headings; 'path' matches opposite-direction "
        "passes over the same ground from GPS.")
    n.add_argument("run", metavar="RUN.mcap", help="run with /imu (path: also /gps/fix)")
    n.add_argument("--procedure", choices=("static", "path"), default="static",
                   help="calibration procedure (default static)")
    n.add_argument("-o", "--output", required=True, metavar="CAL.json",
                   help="calibration file to write (merged if it exists)")
    n.add_argument("--radius", type=float, default=1.0, metavar="M",
                   help="path: two GPS points match within this distance, m (default 1.0)")
    n.add_argument("--min-segment", type=float, default=10.0, metavar="S",
                   help="static: shortest stationary segment used, s (default 10)")
    n.set_defaults(func=_mounting)


def _existing(path: str) -> Calibration | None:
    p = Path(path)
    return load_calibration(p) if p.exists() else None


def _read(path: str):
    from agrinav.runformat import read_run

    run = read_run(path)
    for line in run.report.lines():
        warn(line)
    return run


def _magnetometer(args: argparse.Namespace) -> int:
    from agrinav.calibration.runs import magnetometer_from_run, write_calibration

    existing = _existing(args.output)
    run = _read(args.run)
    inc = None if args.inclination_deg is None else math.radians(args.inclination_deg)
    fit = magnetometer_from_run(run, existing, inclination_rad=inc,
                                min_speed_mps=args.min_speed,
                                max_turn_rate_radps=args.max_turn_rate,
                                delay_range_s=(0.0, args.max_delay))
    write_calibration(args.output, Calibration(magnetometer=fit.calibration))
    c = fit.calibration
    summary(f"magnetometer: course delay {c.course_delay_s:.2f} s, heading residual "
            f"{math.degrees(c.residual_rms_rad):.2f} deg RMS over {fit.n_used} samples "
            f"({fit.n_outliers} outliers dropped) -> {args.output}")
    return EXIT_OK


def _mounting(args: argparse.Namespace) -> int:
    from agrinav.calibration.runs import mounting_from_run, write_calibration

    existing = _existing(args.output)
    run = _read(args.run)
    opts = {"min_segment_s": args.min_segment} if args.procedure == "static" else \
        {"radius_m": args.radius}
    fit = mounting_from_run(run, args.procedure, existing, **opts)
    write_calibration(args.output, Calibration(mounting=fit.calibration))
    c = fit.calibration
    summary(f"mounting ({c.procedure}): roll {math.degrees(c.roll_rad):+.2f} deg, pitch "
            f"{math.degrees(c.pitch_rad):+.2f} deg from {fit.n_pairs} opposite-heading "
            f"pairs -> {args.output}")
    return EXIT_OK
