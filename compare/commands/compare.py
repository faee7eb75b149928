"""``agrinav compare``: score back ends side by side on one run, or on the simulated suite.

A thin parser over :func:`compare.runner.compare_run` + :func:`compare.report.write_report`
(one run) and the suites of :mod:`compare.suite` (``--scenarios``: the paper's, the real
logs', the stress runs). Plugged into ``agrinav``
through the ``agrinav.commands`` entry point (:mod:`compare.commands`).
"""

from __future__ import annotations

import argparse
import math
from enum import Enum
from pathlib import Path

from agrinav.atomic import output_folder
from agrinav.console import EXIT_FAILED, EXIT_OK, Progress, summary, warn
from agrinav.errors import InputError
from agrinav.pipeline.names import BACKENDS, require_backend
from compare.metrics import DEFAULT_SIGMA_S
from compare.runner import Comparison

DEFAULT_BACKENDS = BACKENDS


def backend_list(values: list[str]) -> list[str]:
    names = [n.strip() for v in values for n in v.split(",") if n.strip()]
    for n in names:
        require_backend(n)
    if not names:
        raise InputError("--backends needs at least one name")
    return names


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive number, got {value:g}")


def add_scoring_arguments(p: argparse.ArgumentParser, calibration_help: str,
                          crs_help: str) -> None:
    """The options every scoring command shares (compare, batch): -o, --backends, --sigma,
    --lag, --calibration and --crs (the last two worded for one run or many)."""
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--backends", nargs="+", default=list(DEFAULT_BACKENDS), metavar="NAME",
                   help=f"back ends to run ({', '.join(BACKENDS)}; default all; gps is "
                   "always scored)")
    p.add_argument("--sigma", type=float, default=DEFAULT_SIGMA_S, metavar="S",
                   help=f"relative-path Gaussian smoothing sigma, s (default "
                   f"{DEFAULT_SIGMA_S:g})")
    p.add_argument("--lag", type=float, default=None, metavar="S",
                   help="fixed-lag window of 'fg', s (default: the smoother's own)")
    p.add_argument("--calibration", metavar="FILE", default=None, help=calibration_help)
    p.add_argument("--crs", default=None, metavar="CRS", help=crs_help)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "compare",
        help="score back ends side by side (absolute/relative CEP95, Table III style)",
        description="Run the chosen back ends on one run through the same front end and "
        "score them against the RTK reference at the GPS antenna: absolute and relative "
        "CEP95, improvement against raw GPS (reduction of the 95% circle's area), RMSE, "
        "max, pass-to-pass; writes DIR/metrics.json, report.md, a self-contained "
        "report.html, <name>.csv per estimator and estimates.mcap. With --scenarios, "
        "simulate the paper's drives and compare against the paper's Table III.",
    )
    p.add_argument("run", nargs="?", metavar="RUN.mcap", help="the run to compare")
    add_scoring_arguments(
        p, calibration_help="calibration JSON (agrinav calibrate); default: the run's stored "
        "one, else the magnetometer is calibrated on the run itself",
        crs_help="global frame, any projected CRS (default: UTM zone of the first fix)")
    p.add_argument("--scenarios", nargs="+", metavar="NAME", default=None,
                   help="instead of RUN: simulate these drives ('all' = parallel-i "
                   "parallel-ii around-field random road outage-60s, the last being "
                   "around-field with a 60 s GPS outage; 'stress' = the stress suite, runs "
                   "whose sensors disagree with the filters (agrinav simulate --stress), "
                   "judged on every back end's abs and rel CEP95 at most the receiver's; "
                   "'real' = the real suite, the logs of ../shared/realdata with their own "
                   "and an emulated HI-204E receiver, with and without a 30 s outage)")
    p.add_argument("--seeds", type=int, default=3, metavar="N",
                   help="with --scenarios: seeds per drive (default 3)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="with --scenarios: simulated duration per drive, s (default 900; "
                   "stress 600)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    backends = backend_list(args.backends)
    _positive("--sigma", args.sigma)
    _positive("--lag", args.lag)
    _positive("--duration", args.duration)
    if args.scenarios is not None:
        if args.run is not None:
            raise InputError("give either RUN.mcap or --scenarios, not both")
        if args.seeds < 1:
            raise InputError(f"--seeds must be at least 1, got {args.seeds}")
        return _suite(args, backends)
    if args.run is None:
        raise InputError("give RUN.mcap or --scenarios")
    return _single(args, backends)


def _single(args: argparse.Namespace, backends: list[str]) -> int:
    from agrinav.config import load_calibration
    from agrinav.pipeline import StreamSettings
    from compare.report import write_report
    from compare.runner import compare_run

    cal = load_calibration(args.calibration) if args.calibration else None
    settings = StreamSettings(calibration=cal, crs=args.crs)
    with output_folder(args.out), Progress(len(backends) + 1, "compare", args.quiet) as bar:
        done = [0]

        def tick(_result: object) -> None:
            done[0] += 1
            bar.update(done[0])

        cmp = compare_run(args.run, backends, args.sigma, args.lag, settings, tick)
        files = write_report(cmp, args.out, figures=not args.no_figures)
    for note in files.notes:
        warn(f"note: {note}")
    summary(single_summary(cmp, files.report_html))
    return EXIT_OK if all(r.ok for r in cmp.results) else EXIT_FAILED


def _pct(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:+.1f}%"


def single_summary(cmp: Comparison, report_html: Path) -> str:
    """The one-line summary of a single-run comparison."""
    parts = []
    for r in cmp.results:
        sc = cmp.scores.get(r.name)
        if not r.ok:
            parts.append(f"{r.name} FAILED")
        elif sc is None or sc.absolute is None:
            parts.append(f"{r.name} ok")
        elif r.name == "gps":
            parts.append(f"gps abs {sc.absolute.cep95_m:.2f} m")
        else:
            parts.append(f"{r.name} abs {_pct(sc.abs_improvement_pct)} rel "
                         f"{_pct(sc.rel_improvement_pct)}")
    return (f"compared {cmp.run} ({cmp.duration_s:.0f} s, sigma {cmp.sigma_s:g} s): "
            f"{', '.join(parts)}; report {report_html}")


class SuiteKind(Enum):
    PAPER = "paper"
    REAL = "real"
    STRESS = "stress"


def suite_of(names: list[str] | tuple[str, ...]) -> SuiteKind:
    """Which suite ``--scenarios NAME...`` asks for; InputError when names of different
    suites are mixed (each suite runs apart)."""
    from compare import real_suite, stress_suite

    flat = [n.strip().lower() for raw in names for n in str(raw).split(",") if n.strip()]
    if not flat:
        raise InputError("--scenarios needs at least one name")
    kinds = set()
    for n in flat:
        if n in real_suite.NAMES:
            kinds.add(SuiteKind.REAL)
        elif stress_suite.parse_stress_drives([n]) is not None:
            kinds.add(SuiteKind.STRESS)
        else:
            kinds.add(SuiteKind.PAPER)  # the paper suite names an unknown one
    if len(kinds) > 1:
        raise InputError(f"--scenarios: {', '.join(sorted(k.value for k in kinds))} "
                         "scenarios run apart; give one suite's names at a time")
    return kinds.pop()


def _suite(args: argparse.Namespace, backends: list[str]) -> int:
    from compare import paper_suite, real_suite, stress_suite

    kind = suite_of(args.scenarios)
    with output_folder(args.out):
        if kind is SuiteKind.STRESS:
            res = stress_suite.run_stress_suite(
                args.out, backends, seeds=args.seeds, duration_s=args.duration or
                stress_suite.DEFAULT_DURATION_S, sigma_s=args.sigma, lag_s=args.lag,
                quiet=args.quiet, figures=not args.no_figures,
                drives=stress_suite.parse_stress_drives(args.scenarios) or ())
        elif kind is SuiteKind.REAL:
            res = real_suite.run_real_suite(
                args.out, backends, sigma_s=args.sigma, lag_s=args.lag, quiet=args.quiet,
                figures=not args.no_figures, logs=real_suite.parse_real_logs(args.scenarios))
        else:
            drives = paper_suite.parse_drives(args.scenarios)
            duration = args.duration if args.duration is not None else \
                paper_suite.DEFAULT_DURATION_S
            res = paper_suite.run_suite(drives, args.out, backends=backends,
                                        seeds=args.seeds, duration_s=duration,
                                        sigma_s=args.sigma, lag_s=args.lag, quiet=args.quiet,
                                        figures=not args.no_figures)
    for note in res.notes:
        warn(f"note: {note}")
    failed = res.acceptance_failures()
    for line in failed:
        warn(f"acceptance NOT met: {line}")
    summary(res.summary_line())
    return EXIT_OK if res.all_ran and not failed else EXIT_FAILED
