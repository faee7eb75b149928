"""The paper suite: the paper's five test drives (and a 60 s GPS outage case) simulated
with several seeds, every back end scored on each, and one report whose main table puts our
EKF and smoothers beside the paper's published Table III (mean and spread over seeds).

Acceptance (issue 6): per drive, the EKF's relative improvement within 10 percentage points
of the paper's or better, and the smoother's (``fg``) at least every EKF's. The report says
plainly where a figure falls short and, from the measured figures, why.

One suite: its drive table, runner and report belong together (the shared spread is
:mod:`compare.suite`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agrinav.atomic import write_bytes_atomic
from agrinav.console import Progress
from agrinav.errors import AgrinavError, InputError
from agrinav.pipeline.names import BACKENDS
from compare import metrics as m
from compare.paper import PAPER_TABLE_III
from compare.report import (
    ensure_dir,
    html_page,
    html_table,
    metrics_dict,
    write_report,
)
from compare.runner import Comparison, compare_run
from compare.suite import Spread, spread_json

OUTAGE_DRIVE = "outage-60s"
OUTAGE_SCENARIO = "around-field"
OUTAGE_LENGTH_S = 60.0
DRIVES: tuple[str, ...] = (*PAPER_TABLE_III, OUTAGE_DRIVE)
DEFAULT_DURATION_S = 900.0
ACCEPT_MARGIN_PP = 10.0
"""The EKF's relative improvement may fall short of the paper's by at most this, pp."""
SMOOTHER = "fg"
ACCEPT_EKFS: tuple[str, ...] = ("ekf-tracked", "ekf")
"""The EKF judged against Table III: the first of these that was run. ``ekf-tracked`` is
the named tuning :meth:`agrinav_ekf.EkfConfig.tracked_gyro` (the paper's model with the
yaw-gyro bias tracked and Table I refitted to it); ``ekf`` (the paper's Tables I-II) is
reported beside it, and the smoother is judged against ``ekf``, the paper's baseline."""
EKF_LABELS = {"ekf": "EKF (paper's Tables I-II)",
              "ekf-tracked": "EKF (ekf-tracked: gyro bias tracked, Table I refitted)"}
HEADING_WARN_DEG = 2.0
"""A 95 % heading error above this (deg) is named as a cause of a shortfall."""
ABS_WORSE_PCT = 10.0
"""An absolute improvement below minus this (%) is named as a cause of a shortfall."""


def drive_seed(drive: str, k: int) -> int:
    """The simulator seed of a drive's ``k``-th run. The simulator's GPS error depends on
    the seed alone, so each drive gets its own block of seeds (independent errors across
    drives); the outage case reuses the around-field seeds, so that the outage is the only
    difference from that drive."""
    base = OUTAGE_SCENARIO if drive == OUTAGE_DRIVE else drive
    return 1000 * DRIVES.index(base) + k


def judged_ekf(backends: tuple[str, ...] | list[str]) -> str | None:
    """The EKF name the acceptance is judged on (:data:`ACCEPT_EKFS`), None if none ran."""
    return next((e for e in ACCEPT_EKFS if e in backends), None)


def parse_drives(names: list[str]) -> tuple[str, ...]:
    """Drive names from the CLI (``all`` = every drive); InputError names the choices."""
    out: list[str] = []
    for raw in names:
        for n in (x.strip().lower() for x in raw.split(",")):
            if not n:
                continue
            if n == "all":
                out.extend(DRIVES)
            elif n in DRIVES:
                out.append(n)
            else:
                raise InputError(f"unknown scenario '{n}' (expected all or one of "
                                 f"{', '.join(DRIVES)})")
    if not out:
        raise InputError("--scenarios needs at least one name")
    return tuple(dict.fromkeys(out))


def simulate_drive(drive: str, path: Path, duration_s: float, seed: int) -> Path:
    """Simulate one drive of the suite into ``path`` (an MCAP run) with
    :func:`agrinav.sim.simulate`; the outage case is the around-field drive with one
    60 s outage in its middle."""
    from agrinav.sim import simulate, write_simulation

    if drive == OUTAGE_DRIVE:
        start = max(0.0, 0.5 * duration_s - 0.5 * OUTAGE_LENGTH_S)
        sim = simulate(OUTAGE_SCENARIO, duration_s, seed=seed,
                       outages=((start, OUTAGE_LENGTH_S),))
    else:
        sim = simulate(drive, duration_s, seed=seed)
    return write_simulation(path, sim)


# ------------------------------------------------------------------------ records


@dataclass(frozen=True)
class DriveSummary:
    """One drive over all seeds.

    Attributes:
        drive: drive name.
        paper: the paper's (absolute, relative) improvement %, or None (outage case).
        abs_pct, rel_pct: per estimator, improvement % over seeds.
        abs_cep95_m, rel_cep95_m: per estimator (gps included), CEP95 over seeds, m.
        by_sigma: per estimator, {sigma_s: relative improvement over seeds}.
        heading_95_deg: per estimator, over seeds.
        failures: per estimator, the failure reasons (seed: reason).
        verdicts: plain-language acceptance lines.
        short: True where an acceptance figure falls short.
    """

    drive: str
    paper: tuple[float, float] | None
    abs_pct: dict[str, Spread]
    rel_pct: dict[str, Spread]
    abs_cep95_m: dict[str, Spread]
    rel_cep95_m: dict[str, Spread]
    by_sigma: dict[str, dict[float, Spread]]
    heading_95_deg: dict[str, Spread]
    failures: dict[str, list[str]]
    verdicts: tuple[str, ...] = ()
    short: bool = False
    judged: bool = True


@dataclass(frozen=True)
class SuiteResult:
    """What :func:`run_suite` produced."""

    out_dir: Path
    drives: tuple[DriveSummary, ...]
    backends: tuple[str, ...]
    seeds: int
    duration_s: float
    sigma_s: float
    report_html: Path
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def all_ran(self) -> bool:
        return not any(d.failures for d in self.drives)

    @property
    def accepted(self) -> bool:
        return all(d.judged and not d.short for d in self.drives)

    def acceptance_failures(self) -> list[str]:
        """``drive: verdict`` for every judged drive whose acceptance falls short (the
        verdict lines that say so, else all of the drive's lines); empty when met or not
        judged."""
        out = []
        for d in self.drives:
            if d.judged and d.short:
                lines = [v for v in d.verdicts if falls_short(v)] or list(d.verdicts)
                out += [f"{d.drive}: {v}" for v in lines] or [f"{d.drive}: falls short"]
        return out

    def summary_line(self) -> str:
        parts = []
        name = judged_ekf(self.backends) or "ekf"
        for d in self.drives:
            ekf = d.rel_pct.get(name)
            parts.append(f"{d.drive} {name} rel {ekf.text() if ekf else '–'}%"
                         + (" SHORT" if d.short else ""))
        verdict = ("acceptance met" if self.accepted else "acceptance not judged"
                   if not any(d.judged for d in self.drives) else "acceptance NOT met")
        return (f"suite: {len(self.drives)} drives x {self.seeds} seeds ({self.duration_s:g} "
                f"s, sigma {self.sigma_s:g} s): {'; '.join(parts)}; {verdict}; report "
                f"{self.report_html}")


# ------------------------------------------------------------------------ scoring


def summarize_drive(drive: str, comparisons: list[Comparison], backends: tuple[str, ...]
                    ) -> DriveSummary:
    """Aggregate one drive's per-seed comparisons and judge the acceptance."""
    names = ("gps", *[b for b in backends if b != "gps"])
    abs_pct, rel_pct, abs_c, rel_c, head, sweep = {}, {}, {}, {}, {}, {}
    failures: dict[str, list[str]] = {}
    for n in names:
        scores = [c.scores.get(n) for c in comparisons]
        abs_pct[n] = Spread.of([s.abs_improvement_pct if s else None for s in scores])
        rel_pct[n] = Spread.of([s.rel_improvement_pct if s else None for s in scores])
        abs_c[n] = Spread.of([s.absolute.cep95_m if s and s.absolute else None for s in scores])
        rel_c[n] = Spread.of([s.relative.cep95_m if s and s.relative else None for s in scores])
        head[n] = Spread.of([s.heading_95_deg if s else None for s in scores])
        sig: dict[float, list[float]] = {}
        for s in scores:
            for k, v in (s.rel_improvement_by_sigma if s else ()):
                sig.setdefault(k, []).append(v)
        sweep[n] = {k: Spread.of(v) for k, v in sorted(sig.items())}
        for i, c in enumerate(comparisons):
            r = c.result(n)
            if r is not None and not r.ok:
                failures.setdefault(n, []).append(f"seed {i}: {r.error}")
    summ = DriveSummary(drive, PAPER_TABLE_III.get(drive), abs_pct, rel_pct, abs_c, rel_c,
                        sweep, head, failures)
    verdicts, short = judge(summ, backends)
    judged = judged_ekf(backends) is not None
    if not judged:
        verdicts.insert(0, "acceptance not judged: the EKF was not among the back ends run")
    return DriveSummary(**{**summ.__dict__, "verdicts": tuple(verdicts), "short": short,
                           "judged": judged})


def _why(d: DriveSummary, name: str, target: float | None) -> list[str]:
    """Measured reasons a relative improvement is low (plain language)."""
    why = []
    if name in d.failures:
        why.append(f"{name} failed on {len(d.failures[name])} seed(s): {d.failures[name][0]}")
        return why
    rel = d.rel_pct.get(name)
    sw = d.by_sigma.get(name, {})
    s300 = sw.get(300.0)
    s30 = sw.get(30.0)
    if rel and s300 and s300.n and target is not None and s300.mean >= target > rel.mean:
        why.append(f"at sigma 300 s its relative improvement is {s300.mean:.1f} %: the "
                   f"estimate still follows part of the receiver's slow wander that a 120 s "
                   f"relative path treats as error")
    if rel and s30 and s30.n and s30.mean > rel.mean + 5:
        why.append(f"it does better against a short sigma ({s30.mean:.1f} % at 30 s): it "
                   f"tracks the GPS closely rather than removing its colored error")
    ab = d.abs_pct.get(name)
    if ab and ab.n and ab.mean < -ABS_WORSE_PCT:
        why.append(f"its absolute 95 % circle is larger than raw GPS's ({ab.mean:.1f} %), so "
                   f"the loss is not the relative path's choice of sigma: the estimate "
                   f"wanders off the fixes")
    hd = d.heading_95_deg.get(name)
    if hd and hd.n and hd.mean > HEADING_WARN_DEG:
        why.append(f"its heading error is large (95 % within {hd.mean:.1f} deg): a degree "
                   f"moves the dead reckoning sideways by 1.7 % of the distance driven (10 m "
                   f"a minute at road speed), which the filter cannot tell from the "
                   f"receiver's colored wander")
    if rel and rel.n > 1 and rel.std > ACCEPT_MARGIN_PP:
        why.append(f"the figure spreads by ±{rel.std:.1f} pp over {rel.n} seeds, so one "
                   f"drive's luck weighs heavily")
    if not why:
        why.append("no single measured cause stands out (heading, sigma sweep and absolute "
                   "figures are unremarkable); the shortfall is in the filter's tuning")
    return why


_SHORT_WORDS = ("short", "below", "failed", "not comparable")


def falls_short(verdict: str) -> bool:
    """True for a verdict line that reports a shortfall (marked in the report, printed by
    the CLI)."""
    return any(w in verdict for w in _SHORT_WORDS)


def judge(d: DriveSummary, backends: tuple[str, ...]) -> tuple[list[str], bool]:
    """The acceptance verdict lines of one drive, and whether anything falls short."""
    lines: list[str] = []
    short = False
    judged = judged_ekf(backends)
    if d.paper is not None:
        target = d.paper[1] - ACCEPT_MARGIN_PP
        # the judged EKF first; the paper-tuned one beside it, reported but not judged
        for name in [e for e in ACCEPT_EKFS if e in backends]:
            label = EKF_LABELS[name]
            r = d.rel_pct.get(name)
            tail = "" if name == judged else " (reported beside the judged EKF, not judged)"
            if r is None or r.n == 0:
                short = short or name == judged
                lines.append(f"{label}: no relative figure "
                             f"({'; '.join(_why(d, name, target))}){tail}")
            elif r.mean >= target:
                spare = r.mean - target
                fragile = (f"; but the margin ({spare:.1f} pp) is inside the spread over "
                           f"seeds (±{r.std:.1f} pp): other seeds may fall short"
                           if r.n > 1 and r.std > spare else "")
                lines.append(f"{label} relative improvement {r.text()} % vs the paper's "
                             f"{d.paper[1]:.1f} %: within {ACCEPT_MARGIN_PP:g} pp or better"
                             + (" — met" if name == judged else tail) + fragile)
            else:
                short = short or name == judged
                lines.append(f"{label} relative improvement {r.text()} % falls short of the "
                             f"paper's {d.paper[1]:.1f} % by {d.paper[1] - r.mean:.1f} pp "
                             f"(allowed {ACCEPT_MARGIN_PP:g}){tail}; why: "
                             + "; ".join(_why(d, name, target)))
    # the smoother has to beat every EKF that ran: the paper-tuned one and the named tuning
    for base in [e for e in ACCEPT_EKFS if e in backends] if SMOOTHER in backends else []:
        ekf = d.rel_pct.get(base)
        fg = d.rel_pct.get(SMOOTHER)
        if fg is None or fg.n == 0 or ekf is None or ekf.n == 0:
            short = True
            lines.append(f"smoother ({SMOOTHER}) vs {base}: not comparable ("
                         + "; ".join(_why(d, SMOOTHER if (fg is None or fg.n == 0) else base,
                                          None)) + ")")
        elif fg.mean >= ekf.mean:
            lines.append(f"smoother ({SMOOTHER}) relative improvement {fg.text()} % >= "
                         f"{base}'s {ekf.text()} % — met")
        else:
            short = True
            lines.append(f"smoother ({SMOOTHER}) relative improvement {fg.text()} % is below "
                         f"{base}'s {ekf.text()} % by {ekf.mean - fg.mean:.1f} pp; why: "
                         + "; ".join(_why(d, SMOOTHER, ekf.mean)))
    for n, f in d.failures.items():
        lines.append(f"{n} failed on {len(f)} seed(s): {f[0]}")
    return lines, short


# ------------------------------------------------------------------------ running


def run_suite(drives: tuple[str, ...], out_dir: str | Path,
              backends: list[str] | tuple[str, ...] = BACKENDS, seeds: int = 3,
              duration_s: float = DEFAULT_DURATION_S, sigma_s: float = m.DEFAULT_SIGMA_S,
              lag_s: float | None = None, quiet: bool = False, figures: bool = True,
              simulate: Callable[[str, Path, float, int], Path] | None = None
              ) -> SuiteResult:
    """Simulate, compare and report every drive for ``seeds`` seeds (:func:`drive_seed`).

    Outputs: ``DIR/<drive>/`` holds the first seed's single-run outputs (metrics.json,
    reports, CSVs, estimates.mcap) and the simulated runs ``run-seed<s>.mcap``; other seeds'
    outputs are in ``DIR/<drive>/seed-<s>/``; ``DIR/report.html``, ``report.md`` and ``suite.json``
    hold the side-by-side table.

    Args:
        drives: drive names (:data:`DRIVES`).
        out_dir: output folder.
        backends: back-end names.
        seeds: seeds per drive.
        duration_s: simulated duration per drive, s.
        sigma_s: relative-path sigma, s.
        lag_s: ``fg`` lag, s.
        quiet: no progress bar.
        figures: draw per-drive figures.
        simulate: ``(drive, path, duration_s, seed) -> path``; None: :func:`simulate_drive`.
    """
    simulate = simulate or simulate_drive
    if seeds < 1:
        raise InputError(f"seeds must be at least 1, got {seeds}")
    root = ensure_dir(out_dir)
    backends = tuple(dict.fromkeys(backends))
    summaries: list[DriveSummary] = []
    notes: list[str] = []
    per_seed: dict[str, list[dict]] = {}
    with Progress(len(drives) * seeds, "suite", quiet) as bar:
        k = 0
        for drive in drives:
            ddir = ensure_dir(root / drive)
            comps: list[Comparison] = []
            for k_seed in range(seeds):
                seed = drive_seed(drive, k_seed)
                run_path = ddir / f"run-seed{seed}.mcap"
                try:
                    simulate(drive, run_path, duration_s, seed)
                    cmp = compare_run(run_path, backends, sigma_s, lag_s)
                except AgrinavError as exc:
                    notes.append(f"{drive} seed {seed}: could not be simulated or compared "
                                 f"({exc})")
                    k += 1
                    bar.update(k)
                    continue
                target = ddir if k_seed == 0 else ddir / f"seed-{seed}"
                write_report(cmp, target, figures=figures and k_seed == 0)
                comps.append(cmp)
                per_seed.setdefault(drive, []).append({"seed": seed, **metrics_dict(cmp)})
                k += 1
                bar.update(k)
            summaries.append(summarize_drive(drive, comps, backends) if comps else
                             DriveSummary(drive, PAPER_TABLE_III.get(drive), {}, {}, {}, {},
                                          {}, {}, {"all": ["no seed could be run"]},
                                          ("no seed of this drive could be run",), True))
    res = SuiteResult(root, tuple(summaries), backends, seeds, float(duration_s),
                      float(sigma_s), root / "report.html", tuple(notes))
    write_suite_report(res, per_seed)
    return res


# ------------------------------------------------------------------------ reports

SUITE_ESTIMATORS = ("ekf", "ekf-tracked", "ekf-smooth", "fg", "fg-batch")


def suite_table(res: SuiteResult) -> tuple[list[str], list[list[str]]]:
    """The main table: paper vs ours, improvement % absolute / relative, mean ± sd."""
    ests = [e for e in SUITE_ESTIMATORS if e in res.backends]
    head = ["drive", "paper abs (%)", "paper rel (%)"]
    for e in ests:
        head += [f"{e} abs (%)", f"{e} rel (%)"]
    head += ["gps abs CEP95 (m)", "acceptance"]
    rows = []
    for d in res.drives:
        row = [d.drive, f"{d.paper[0]:.1f}" if d.paper else "–",
               f"{d.paper[1]:.1f}" if d.paper else "–"]
        for e in ests:
            row += [d.abs_pct[e].text() if e in d.abs_pct else "–",
                    d.rel_pct[e].text() if e in d.rel_pct else "–"]
        g = d.abs_cep95_m.get("gps")
        row += [g.text(2) if g else "–",
                "SHORT" if d.short else ("met" if d.judged else "not judged")]
        rows.append(row)
    return head, rows


def _sigma_table(res: SuiteResult) -> tuple[list[str], list[list[str]]]:
    sig = list(m.SIGMA_SWEEP_S)
    head = ["drive", "estimator"] + [f"rel % at sigma {s:g} s" for s in sig]
    rows = []
    for d in res.drives:
        for e in SUITE_ESTIMATORS:
            sw = d.by_sigma.get(e)
            if sw:
                rows.append([d.drive, e] + [sw[s].text() if s in sw else "–" for s in sig])
    return head, rows


def _sigma_figure(res: SuiteResult) -> bytes | None:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    drives = [d for d in res.drives if d.by_sigma]
    if not drives:
        return None
    fig = Figure(figsize=(10, 3.2 * math.ceil(len(drives) / 3)))
    for i, d in enumerate(drives):
        ax = fig.add_subplot(math.ceil(len(drives) / 3), 3, i + 1)
        for e in SUITE_ESTIMATORS:
            sw = d.by_sigma.get(e)
            if sw:
                xs = sorted(sw)
                ax.errorbar(xs, [sw[x].mean for x in xs], yerr=[sw[x].std for x in xs],
                            marker="o", capsize=2, label=e)
        if d.paper:
            ax.axhline(d.paper[1], color="k", ls=":", lw=0.8, label="paper rel")
        ax.axvline(res.sigma_s, color="gray", lw=0.6)
        ax.set_xscale("log")
        ax.set_xticks(list(m.SIGMA_SWEEP_S))
        ax.set_xticklabels([f"{s:g}" for s in m.SIGMA_SWEEP_S])
        ax.minorticks_off()  # log-axis minor labels would crowd the four sigmas
        ax.set_title(d.drive, fontsize=10)
        ax.set_xlabel("sigma (s)", fontsize=8)
        ax.set_ylabel("rel. improvement (%)", fontsize=8)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return buf.getvalue()


def suite_dict(res: SuiteResult, per_seed: dict[str, list[dict]]) -> dict:
    """``suite.json``: the aggregated figures and every seed's metrics."""
    return {
        "drives": {d.drive: {
            "paper_abs_pct": d.paper[0] if d.paper else None,
            "paper_rel_pct": d.paper[1] if d.paper else None,
            "abs_improvement_pct": {k: spread_json(v) for k, v in d.abs_pct.items()},
            "rel_improvement_pct": {k: spread_json(v) for k, v in d.rel_pct.items()},
            "abs_cep95_m": {k: spread_json(v) for k, v in d.abs_cep95_m.items()},
            "rel_cep95_m": {k: spread_json(v) for k, v in d.rel_cep95_m.items()},
            "rel_improvement_pct_by_sigma": {
                k: {f"{s:g}": spread_json(v) for s, v in sw.items()}
                for k, sw in d.by_sigma.items()},
            "acceptance_met": d.judged and not d.short,
            "verdicts": list(d.verdicts),
            "seeds": per_seed.get(d.drive, []),
        } for d in res.drives},
        "seeds": res.seeds,
        "duration_s": res.duration_s,
        "relative_sigma_s": res.sigma_s,
        "backends": list(res.backends),
        "acceptance_met": res.accepted,
        "notes": list(res.notes),
    }


def write_suite_report(res: SuiteResult, per_seed: dict[str, list[dict]]) -> None:
    """``report.html`` (self-contained), ``report.md`` and ``suite.json`` of the suite."""
    import html as _html

    from compare.report import html_figure, md_table

    head, rows = suite_table(res)
    shead, srows = _sigma_table(res)
    intro = (f"{len(res.drives)} simulated drives, {res.seeds} seed(s) each, "
             f"{res.duration_s:g} s per drive, the paper's receiver model (drive i uses "
             f"simulator seeds 1000 i + k, the outage case the around-field seeds). "
             f"Figures are the improvement against raw GPS, 100·(1 − (r_est / r_gps)²), "
             f"absolute and relative "
             f"(relative-path sigma {res.sigma_s:g} s), as mean ± standard deviation over "
             f"seeds. Acceptance: the EKF's ({judged_ekf(res.backends) or 'ekf'}) relative "
             f"improvement within {ACCEPT_MARGIN_PP:g} pp of the paper's or better on every "
             f"drive, and the smoother's ({SMOOTHER}) at least that of every EKF that "
             f"ran. ekf-tracked is the named tuning EkfConfig.tracked_gyro(): the "
             f"paper's model with the yaw gyro's remaining bias tracked from the GPS course "
             f"and Table I's heading and position noise refitted to it; ekf keeps the "
             f"paper's Tables I-II. Each drive's folder holds its single-run report.")
    if res.accepted:
        verdict = "All acceptance figures are met."
    elif not any(d.judged for d in res.drives):
        verdict = "Acceptance not judged: the EKF was not run."
    else:
        verdict = ("Acceptance is NOT met on: "
                   + ", ".join(d.drive for d in res.drives if d.short or not d.judged) + ".")
    md = ["# agrinav suite: our estimators vs the paper's Table III", "", intro, "",
          f"**{verdict}**", "", md_table(head, rows), "", "## Verdicts per drive", ""]
    body = ["<h1>agrinav suite: our estimators vs the paper's Table III</h1>",
            f"<p>{_html.escape(intro)}</p>",
            f'<p class="{"" if res.accepted else "short"}">{_html.escape(verdict)}</p>',
            html_table(head, rows), "<h2>Verdicts per drive</h2>"]
    for d in res.drives:
        md.append(f"- **{d.drive}** ([report]({d.drive}/report.md)):")
        md += [f"  - {v}" for v in d.verdicts]
        body.append(f'<h3><a href="{_html.escape(d.drive)}/report.html">'
                    f"{_html.escape(d.drive)}</a></h3><ul>")
        for v in d.verdicts:
            cls = ' class="short"' if falls_short(v) else ""
            body.append(f"<li{cls}>{_html.escape(v)}</li>")
        body.append(f'</ul><p>Single-run report: <a href="{_html.escape(d.drive)}/report.html">'
                    f"{_html.escape(d.drive)}/report.html</a></p>")
    md += ["", "## Relative improvement against sigma", "", md_table(shead, srows), ""]
    body += ["<h2>Relative improvement against sigma</h2>", html_table(shead, srows)]
    png = _sigma_figure(res)
    if png is not None:
        body.append(html_figure("Relative improvement vs sigma per drive (mean ± sd over "
                                "seeds; dotted: the paper's relative figure)", png))
    if res.notes:
        md += ["## Notes", ""] + [f"- {n}" for n in res.notes]
        body += ["<h2>Notes</h2><ul>"] + [f"<li>{_html.escape(n)}</li>" for n in res.notes]
        body.append("</ul>")
    root = res.out_dir
    write_bytes_atomic(root / "report.md", ("\n".join(md) + "\n").encode())
    write_bytes_atomic(root / "report.html",
                 html_page("agrinav suite vs the paper's Table III", body).encode())
    write_bytes_atomic(root / "suite.json",
                 (json.dumps(suite_dict(res, per_seed), indent=2) + "\n").encode())
