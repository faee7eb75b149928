"""``agrinav batch``: ``compare`` on many runs, in parallel, resumable, one fleet report.

A thin parser over :func:`compare.fleet.run_batch` with the executors of
:mod:`compare.fleet.executors`. Plugged into ``agrinav`` through the ``agrinav.commands``
entry point (:mod:`compare.commands`).
"""

from __future__ import annotations

import argparse
import hashlib

from agrinav.console import EXIT_FAILED, EXIT_OK, summary, warn
from agrinav.errors import InputError
from compare.commands.compare import _positive, add_scoring_arguments, backend_list


def register(subparsers: argparse._SubParsersAction) -> None:
    from compare.fleet.executors import LOCAL_CLUSTER, default_workers

    p = subparsers.add_parser(
        "batch",
        help="compare every run of a fleet (parallel, resumable, Dask) into one report",
        description="Run 'agrinav compare' with the same options on every run (files, "
        "folders searched for *.mcap, globs), in parallel: one folder per run in DIR plus "
        "DIR/fleet.md, a self-contained DIR/fleet.html and DIR/fleet.json (every run worst "
        "first, the distribution per back end, totals). Each run's result is cached under "
        "the content hash of its file, the options and the package version: the same "
        "command again (after Ctrl-C, a kill or a lost machine) does only what is missing.",
    )
    p.add_argument("runs", nargs="+", metavar="RUN", help="run files, folders or globs")
    add_scoring_arguments(
        p, calibration_help="calibration JSON for every run (default: each run's stored one, "
        "else its magnetometer is calibrated on the run itself)",
        crs_help="global frame, any projected CRS (default: the UTM zone of each run's first "
        "fix)")
    p.add_argument("--workers", type=int, default=default_workers(), metavar="N",
                   help="processes on this machine (default: the core count, "
                   f"{default_workers()} here)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="send the tasks to a running dask.distributed scheduler (the runs "
                   "and DIR on a path every worker sees, or --upload); "
                   f"'{LOCAL_CLUSTER}' starts a dask LocalCluster of --workers workers")
    p.add_argument("--upload", action="store_true",
                   help="with --scheduler: send each run to its worker as bytes and get its "
                   "folder back (no shared file system needed)")
    p.add_argument("--force", action="store_true", help="redo every run, cached or not")
    p.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    p.add_argument("--quiet", action="store_true", help="no line per run")
    p.set_defaults(func=handle)


def options_of(args: argparse.Namespace):
    """The :class:`compare.fleet.FleetOptions` of the parsed arguments."""
    from agrinav.config import load_calibration
    from compare.fleet import FleetOptions

    backends = backend_list(args.backends)
    _positive("--sigma", args.sigma)
    _positive("--lag", args.lag)
    cal, cal_sha = None, ""
    if args.calibration is not None:
        cal = load_calibration(args.calibration)
        with open(args.calibration, "rb") as f:
            cal_sha = hashlib.file_digest(f, "sha256").hexdigest()
    names = list(dict.fromkeys(backends))
    if "gps" not in names:
        names.insert(0, "gps")  # compare always runs and scores gps: one key either way
    return FleetOptions(backends=tuple(names), sigma_s=float(args.sigma), lag_s=args.lag,
                        crs=args.crs, calibration=cal, calibration_sha256=cal_sha,
                        figures=not args.no_figures)


def handle(args: argparse.Namespace) -> int:
    from compare.fleet import expand_runs, run_batch
    from compare.fleet.executors import open_executor
    from compare.fleet.records import RunRow

    if args.upload and args.scheduler is None:
        raise InputError("--upload needs --scheduler (local workers read the runs directly)")
    options = options_of(args)
    runs = expand_runs(args.runs)

    def line(row: RunRow) -> None:
        if args.quiet:
            return
        if not row.ok:
            warn(f"{row.name}: FAILED: {row.error}")
        else:
            state = "cached" if row.cached else f"{row.cpu_s:.1f} s CPU"
            bad = "".join(f"; {b.name} failed: {b.error}" for b in row.failed_backends)
            warn(f"{row.name}: {row.duration_s / 60:.1f} min, worst CEP95 "
                 f"{row.worst_cep95_m():.2f} m ({state}){bad}")

    with open_executor(args.workers, args.scheduler) as w:
        res = run_batch(runs, args.out, options, w.executor, w.max_in_flight,
                        upload=args.upload, force=args.force, on_row=line)
    failed = [r for r in res.rows if not r.ok]
    hours = sum(r.duration_s for r in res.rows if r.ok) / 3600.0
    summary(f"batch: {len(res.rows)} runs ({len(res.computed)} computed on {w.description}, "
            f"{len(res.reused)} cached), {len(failed)} failed, {hours:.2f} h of log in "
            f"{res.wall_s:.1f} s; report {res.report_html}")
    return EXIT_OK if res.all_ok else EXIT_FAILED
