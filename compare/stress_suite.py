"""The stress suite (issue 11.7): simulated runs that disagree with the filters' models, a
Monte Carlo over seeds, every back end scored as in the paper suite.

Each drive is an ``agrinav simulate`` call with ``--stress all`` (:mod:`agrinav.sim.stress`:
a receiver of white noise + random walk + multipath jumps without course delay, IMU bias
instability, scale factor and misalignment, an unknown mounting, an IMU clock offset), each
seed drawing the effects' magnitudes: a car on hilly streets without speed sensors (10 Hz
and 1 Hz receivers, and a 30 s outage) and the paper's tractor on parallel swaths.

Acceptance (issue 11, :func:`compare.acceptance.check_backends` with
:data:`STRESS_TARGETS`), on every run: every back end ran (no crash, no traceback); its
absolute and relative CEP95 are at most the raw receiver's; the share of epochs inside its
reported 95 % ellipse is within 90-99 %; in the 30 s outage fg drifts at most 10 m and the
constrained EKF tuning 20 m; and every reset is reported: the back end's integrity events
(``Trajectory.events``) are listed, and a position step that the estimate's own velocity
does not explain (more than :data:`compare.acceptance.JUMP_M`), with no event within
:data:`compare.acceptance.JUMP_EVENT_WINDOW_S` and not where fixes return after an outage,
counts as an unreported reset.

One suite: its drive table, runner and report belong together (the shared spread and
acceptance live in :mod:`compare.suite` and :mod:`compare.acceptance`).
"""

from __future__ import annotations

import html as _html
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from agrinav.atomic import write_bytes_atomic
from agrinav.console import Progress
from agrinav.errors import AgrinavError, InputError
from agrinav.pipeline.names import BACKENDS
from agrinav.sim.scenarios import Scenario
from agrinav.sim.stress import Effect, StressEffects, draw_effects
from compare import metrics as m
from compare.acceptance import (
    CONSTRAINED_EKF,
    COVERAGE_RANGE_PCT,
    JUMP_EVENT_WINDOW_S,
    JUMP_M,
    BackendCheck,
    Targets,
    check_backends,
)
from compare.report import ensure_dir, html_page, html_table, md_table, metrics_dict, write_report
from compare.runner import Comparison, compare_run
from compare.suite import Spread

STRESS = "stress"
"""The ``--scenarios`` name of the whole stress suite."""
DEFAULT_DURATION_S = 600.0
SEED_BASE = 10_000
"""Stress drive i uses simulator seeds SEED_BASE + 1000 i + k (apart from the paper's)."""


@dataclass(frozen=True)
class StressDrive:
    """One drive of the stress suite: what ``agrinav simulate`` is asked for.

    Attributes:
        name: drive name (``--scenarios`` accepts it).
        scenario: the simulator scenario.
        gps_rate_hz: cheap receiver rate, Hz.
        outage_s: length of one GPS outage in the middle of the run, s (0: none).
        seeds_of: the drive whose seeds it reuses (so that the rate or the outage is the
            only difference), or '' for its own.
        effects: the stress effects.
    """

    name: str
    scenario: Scenario
    gps_rate_hz: float
    outage_s: float = 0.0
    seeds_of: str = ""
    effects: tuple[Effect, ...] = tuple(Effect)

    def outages(self, duration_s: float) -> tuple[tuple[float, float], ...]:
        """The outage windows (start s, length s) of a run of ``duration_s`` s."""
        if self.outage_s <= 0.0:
            return ()
        return ((round(max(0.0, 0.5 * (duration_s - self.outage_s)), 3), self.outage_s),)

    def command(self, duration_s: float, seed: int, path: str = "RUN.mcap") -> str:
        """The ``agrinav simulate`` command that writes the same run."""
        out = (f"agrinav simulate {self.scenario.value} -o {path} --duration {duration_s:g} "
               f"--seed {seed} --gps-rate {self.gps_rate_hz:g} --stress "
               + (",".join(e.value for e in self.effects)
                  if set(self.effects) != set(Effect) else "all"))
        for start, length in self.outages(duration_s):
            out += f" --outage {start:g}:{length:g}"
        return out


STRESS_DRIVES: tuple[StressDrive, ...] = (
    StressDrive("car-streets", Scenario.CAR_STREETS, 10.0),
    StressDrive("car-streets-1hz", Scenario.CAR_STREETS, 1.0, seeds_of="car-streets"),
    StressDrive("car-streets-outage", Scenario.CAR_STREETS, 10.0, 30.0,
                seeds_of="car-streets"),
    StressDrive("field-stress", Scenario.PARALLEL_II, 1.0),
)


def stress_seed(drive: StressDrive, k: int) -> int:
    """The simulator seed of a drive's ``k``-th run (:data:`SEED_BASE`)."""
    names = [d.name for d in STRESS_DRIVES]
    base = drive.seeds_of or drive.name
    return SEED_BASE + 1000 * (names.index(base) if base in names else len(names)) + k


def parse_stress_drives(names: Iterable[str]) -> tuple[StressDrive, ...] | None:
    """The stress drives named (``stress`` = all), None when no name is a stress one;
    InputError when stress names are mixed with others (the paper's drives run apart)."""
    by_name = {d.name: d for d in STRESS_DRIVES}
    flat = [n.strip().lower() for raw in names for n in str(raw).split(",") if n.strip()]
    hits = [n for n in flat if n == STRESS or n in by_name]
    if not hits:
        return None
    if len(hits) != len(flat):
        others = ", ".join(n for n in flat if n not in hits)
        raise InputError(f"--scenarios: the stress drives run apart from the others ({others}); "
                         f"give 'stress' or stress drive names ({', '.join(by_name)}) alone")
    out: list[StressDrive] = []
    for n in hits:
        out.extend(STRESS_DRIVES if n == STRESS else (by_name[n],))
    return tuple(dict.fromkeys(out))


def simulate_stress_drive(drive: StressDrive, path: Path, duration_s: float, seed: int
                          ) -> StressEffects:
    """Simulate one stress run into ``path``; returns the effects drawn for ``seed``."""
    from agrinav.sim import simulate, write_simulation

    fx = draw_effects(seed, drive.effects)
    sim = simulate(drive.scenario, duration_s, seed=seed, outages=drive.outages(duration_s),
                   gps_rate_hz=drive.gps_rate_hz, stress=fx)
    write_simulation(path, sim)
    return fx


# ------------------------------------------------------------------------ checks


@dataclass(frozen=True)
class StressRun:
    """One stress run (a drive and a seed) and its verdict.

    Attributes:
        drive: drive name.
        seed: simulator seed.
        command: the ``agrinav simulate`` command that writes it.
        effects: the drawn magnitudes in one line.
        gps_abs_cep95_m, gps_rel_cep95_m: the raw receiver's CEP95s, m.
        checks: per back end (``gps`` excluded).
        report_dir: its single-run report's folder, relative to the suite's.
        error: why the run could not be simulated or compared ('' when it was).
    """

    drive: str
    seed: int
    command: str
    effects: str
    gps_abs_cep95_m: float | None
    gps_rel_cep95_m: float | None
    checks: tuple[BackendCheck, ...]
    report_dir: str = ""
    error: str = ""

    @property
    def failing(self) -> tuple[str, ...]:
        """The back ends failing the acceptance on this run (``run`` if it did not run)."""
        if self.error:
            return ("run",)
        return tuple(c.name for c in self.checks if not c.passed)

    def check(self, name: str) -> BackendCheck | None:
        return next((c for c in self.checks if c.name == name), None)


STRESS_TARGETS = Targets(
    rel_improvement_pct={},
    drift_limit_m={"fg": 10.0, CONSTRAINED_EKF: 20.0},
    coverage_range_pct=COVERAGE_RANGE_PCT,
)
"""Issue 11 on stress runs: no improvement target (those are the real-IMU runs'), the 30 s
outage drift limits and the honest-uncertainty range."""


def check_run(cmp: Comparison, backends: Iterable[str]) -> tuple[BackendCheck, ...]:
    """The acceptance checks of every back end but ``gps`` on one stress run."""
    return check_backends(cmp, backends, STRESS_TARGETS)


# ------------------------------------------------------------------------ running


@dataclass(frozen=True)
class StressResult:
    """What :func:`run_stress_suite` produced."""

    out_dir: Path
    runs: tuple[StressRun, ...]
    drives: tuple[str, ...]
    backends: tuple[str, ...]
    seeds: int
    duration_s: float
    sigma_s: float
    report_html: Path
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def all_ran(self) -> bool:
        """Every run simulated and compared, and every back end ran on it."""
        return all(not r.error and all(c.ran for c in r.checks) for r in self.runs)

    @property
    def accepted(self) -> bool:
        return bool(self.runs) and not any(r.failing for r in self.runs)

    def acceptance_failures(self) -> list[str]:
        """``drive seed N: back end: why`` for every failure on every run (empty: met)."""
        out = []
        for r in self.runs:
            if r.error:
                out.append(f"{r.drive} seed {r.seed}: could not be run ({r.error})")
            out += [f"{r.drive} seed {r.seed}: {c.name}: {'; '.join(c.failures)}"
                    for c in r.checks if c.failures]
        return out

    def summary_line(self) -> str:
        n_fail = sum(1 for r in self.runs if r.failing)
        verdict = ("acceptance met" if self.accepted else
                   f"acceptance NOT met on {n_fail} of {len(self.runs)} runs")
        return (f"stress suite: {len(self.drives)} drives x {self.seeds} seeds "
                f"({self.duration_s:g} s, sigma {self.sigma_s:g} s): {verdict}; report "
                f"{self.report_html}")


def run_stress_suite(out_dir: str | Path, backends: list[str] | tuple[str, ...] = BACKENDS,
                     seeds: int = 3, duration_s: float = DEFAULT_DURATION_S,
                     sigma_s: float = m.DEFAULT_SIGMA_S, lag_s: float | None = None,
                     quiet: bool = False, figures: bool = True,
                     drives: tuple[StressDrive, ...] = STRESS_DRIVES,
                     simulate: Callable[[StressDrive, Path, float, int], StressEffects]
                     | None = None) -> StressResult:
    """Simulate, compare and judge every stress drive for ``seeds`` seeds.

    Outputs as the paper suite's: ``DIR/<drive>/`` holds the first seed's single-run report
    and every seed's ``run-seed<s>.mcap``, other seeds' reports in ``seed-<s>/``;
    ``DIR/report.html``, ``report.md`` and ``stress.json`` the tables and verdicts.

    Args:
        out_dir: output folder.
        backends: back-end names (``gps`` is always scored).
        seeds: seeds per drive.
        duration_s: simulated duration per run, s.
        sigma_s: relative-path sigma, s.
        lag_s: ``fg`` lag, s.
        quiet: no progress bar.
        figures: draw the first seed's figures.
        drives: the drives.
        simulate: ``(drive, path, duration_s, seed) -> effects``; None:
            :func:`simulate_stress_drive`.
    """
    simulate = simulate or simulate_stress_drive
    if seeds < 1:
        raise InputError(f"seeds must be at least 1, got {seeds}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise InputError(f"duration must be a positive number of seconds, got {duration_s}")
    root = ensure_dir(out_dir)
    backends = tuple(dict.fromkeys(backends))
    runs: list[StressRun] = []
    notes: list[str] = []
    per_run: list[dict] = []
    with Progress(len(drives) * seeds, "stress", quiet) as bar:
        for drive in drives:
            ddir = ensure_dir(root / drive.name)
            for k in range(seeds):
                seed = stress_seed(drive, k)
                run_path = ddir / f"run-seed{seed}.mcap"
                cmd = drive.command(duration_s, seed, str(run_path))
                try:
                    fx = simulate(drive, run_path, duration_s, seed)
                    cmp = compare_run(run_path, backends, sigma_s, lag_s)
                except AgrinavError as exc:
                    notes.append(f"{drive.name} seed {seed}: could not be simulated or "
                                 f"compared ({exc})")
                    runs.append(StressRun(drive.name, seed, cmd, "", None, None, (),
                                          error=str(exc)))
                    bar.update(len(runs))
                    continue
                rdir = drive.name if k == 0 else f"{drive.name}/seed-{seed}"
                write_report(cmp, root / rdir, figures=figures and k == 0)
                gps = cmp.scores.get("gps")
                run = StressRun(
                    drive.name, seed, cmd, fx.describe(),
                    gps.absolute.cep95_m if gps is not None and gps.absolute else None,
                    gps.relative.cep95_m if gps is not None and gps.relative else None,
                    check_run(cmp, backends), rdir)
                runs.append(run)
                per_run.append({"drive": drive.name, "seed": seed,
                                "stress": fx.to_dict(), **metrics_dict(cmp)})
                bar.update(len(runs))
    res = StressResult(root, tuple(runs), tuple(d.name for d in drives), backends, seeds,
                       float(duration_s), float(sigma_s), root / "report.html", tuple(notes))
    write_stress_report(res, per_run)
    return res


# ------------------------------------------------------------------------ reports


def _m(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.2f}"


def _estimators(res: StressResult) -> list[str]:
    return [b for b in res.backends if b != "gps"]


def run_table(res: StressResult) -> tuple[list[str], list[list[str]]]:
    """One row per run: the receiver's and every back end's abs / rel CEP95 (m), events,
    and the back ends failing the acceptance."""
    ests = _estimators(res)
    head = ["drive", "seed", "gps abs / rel (m)"] + [f"{e} abs / rel (m)" for e in ests] + [
        "events", "failing"]
    rows = []
    for r in res.runs:
        row = [r.drive, str(r.seed), f"{_m(r.gps_abs_cep95_m)} / {_m(r.gps_rel_cep95_m)}"]
        for e in ests:
            c = r.check(e)
            if c is None or c.abs_cep95_m is None:
                row.append("FAILED" if c is not None else "–")
            else:
                mark = "" if c.passed else " ✗"
                row.append(f"{_m(c.abs_cep95_m)} / {_m(c.rel_cep95_m)}{mark}")
        n_ev = {c.name: len(c.events) for c in r.checks if c.events}
        row.append(", ".join(f"{k} {v}" for k, v in n_ev.items()) or "none")
        row.append("did not run" if r.error else (", ".join(r.failing) or "none"))
        rows.append(row)
    return head, rows


def honesty_table(res: StressResult) -> tuple[list[str], list[list[str]]]:
    """One row per run: every back end's coverage of its reported 95 % ellipse (%) and, on
    the outage runs, its largest error inside the outage (m); reported, not judged."""
    ests = _estimators(res)
    head = ["drive", "seed"] + [f"{e} coverage (%) / outage drift (m)" for e in ests]
    rows = []
    lo, hi = COVERAGE_RANGE_PCT
    for r in res.runs:
        row = [r.drive, str(r.seed)]
        for e in ests:
            c = r.check(e)
            if c is None or not c.ran:
                row.append("–")
                continue
            cov = "–" if c.coverage_pct is None else f"{c.coverage_pct:.1f}" + (
                "" if lo <= c.coverage_pct <= hi else " !")
            row.append(cov + ("" if c.drift_m is None else f" / {c.drift_m:.1f}"))
        rows.append(row)
    return head, rows


def drive_table(res: StressResult) -> tuple[list[str], list[list[str]]]:
    """Per drive, mean ± sd over seeds of the abs / rel CEP95 (m) and the pass count."""
    ests = ["gps", *_estimators(res)]
    head = ["drive"] + [f"{e} abs (m)" for e in ests] + [f"{e} rel (m)" for e in ests] + [
        "runs passing"]
    rows = []
    for d in res.drives:
        runs = [r for r in res.runs if r.drive == d]
        a_col, r_col = [], []
        for e in ests:
            if e == "gps":
                a = [r.gps_abs_cep95_m for r in runs]
                b = [r.gps_rel_cep95_m for r in runs]
            else:
                cs = [r.check(e) for r in runs]
                a = [c.abs_cep95_m if c else None for c in cs]
                b = [c.rel_cep95_m if c else None for c in cs]
            a_col.append(Spread.of(a).text(2))
            r_col.append(Spread.of(b).text(2))
        ok = sum(1 for r in runs if not r.failing)
        rows.append([d, *a_col, *r_col, f"{ok} of {len(runs)}"])
    return head, rows


def stress_dict(res: StressResult, per_run: list[dict]) -> dict:
    """``stress.json``: every run's verdict, checks and metrics."""
    return {
        "runs": [{
            "drive": r.drive, "seed": r.seed, "command": r.command, "effects": r.effects,
            "gps_abs_cep95_m": r.gps_abs_cep95_m, "gps_rel_cep95_m": r.gps_rel_cep95_m,
            "failing": list(r.failing), "error": r.error,
            "checks": {c.name: {"abs_cep95_m": c.abs_cep95_m, "rel_cep95_m": c.rel_cep95_m,
                                "passed": c.passed, "failures": list(c.failures),
                                "coverage95_pct": c.coverage_pct, "outage_drift_m": c.drift_m,
                                "events": list(c.events), "unreported": list(c.unreported)}
                       for c in r.checks},
        } for r in res.runs],
        "metrics": per_run,
        "drives": list(res.drives),
        "backends": list(res.backends),
        "seeds": res.seeds,
        "duration_s": res.duration_s,
        "relative_sigma_s": res.sigma_s,
        "jump_m": JUMP_M,
        "acceptance_met": res.accepted,
        "notes": list(res.notes),
    }


def write_stress_report(res: StressResult, per_run: list[dict]) -> None:
    """``report.md``, ``report.html`` (self-contained) and ``stress.json`` of the suite."""
    head, rows = run_table(res)
    dhead, drows = drive_table(res)
    hhead, hrows = honesty_table(res)
    lo, hi = COVERAGE_RANGE_PCT
    drifts = ", ".join(f"{k} {v:g} m" for k, v in STRESS_TARGETS.drift_limit_m.items())
    honesty = (f"Judged: the share of epochs inside each estimate's reported 95 % ellipse "
               f"(issue 11.8: {lo:g}-{hi:g} %; ! marks one outside) and, on the outage "
               f"runs, the largest error inside the outage (issue 11: at most {drifts}).")
    intro = (f"{len(res.drives)} simulated stress drives, {res.seeds} seed(s) each, "
             f"{res.duration_s:g} s per run (drive i uses simulator seeds {SEED_BASE} + "
             f"1000 i + k; the 1 Hz and outage car drives reuse car-streets' seeds). Every "
             f"run has all the stress effects of agrinav.sim.stress, their magnitudes drawn "
             f"from the seed (listed per run below with the command that writes it). CEP95 "
             f"at the antenna against the RTK reference, absolute and relative (sigma "
             f"{res.sigma_s:g} s). Acceptance on every run: every back end ran, its absolute "
             f"and relative CEP95 at most the raw receiver's (gps), coverage and outage drift "
             f"as below, and every reset reported "
             f"(a step of the estimate over {JUMP_M:g} m that its velocity does not explain, "
             f"with no event within {JUMP_EVENT_WINDOW_S:g} s and not where fixes return "
             f"after an outage, is an unreported reset). ✗ marks a back end failing on "
             f"that run.")
    n_fail = sum(1 for r in res.runs if r.failing)
    verdict = ("All acceptance figures are met." if res.accepted else
               f"Acceptance is NOT met on {n_fail} of {len(res.runs)} runs.")
    md = ["# agrinav stress suite: simulated runs that disagree with the filters", "", intro,
          "", f"**{verdict}**", "", "## Every run", "", md_table(head, rows), "",
          "## Per drive (mean ± sd over seeds)", "", md_table(dhead, drows), "",
          "## Honest sigmas and outage drift", "", honesty, "", md_table(hhead, hrows), "",
          "## Runs", ""]
    body = ["<h1>agrinav stress suite: simulated runs that disagree with the filters</h1>",
            f"<p>{_html.escape(intro)}</p>",
            f'<p class="{"" if res.accepted else "short"}">{_html.escape(verdict)}</p>',
            "<h2>Every run</h2>", html_table(head, rows),
            "<h2>Per drive (mean ± sd over seeds)</h2>", html_table(dhead, drows),
            "<h2>Honest sigmas and outage drift</h2>", f"<p>{_html.escape(honesty)}</p>",
            html_table(hhead, hrows), "<h2>Runs</h2>"]
    for r in res.runs:
        where = r.report_dir
        lines = [f"simulate: `{r.command}`", f"effects: {r.effects or '–'}"]
        if r.error:
            lines.append(f"could not be run: {r.error}")
        for c in r.checks:
            lines.append(f"{c.name}: " + ("passes" if c.passed else "; ".join(c.failures))
                         + (f"; events: {'; '.join(c.events)}" if c.events else
                            "; no events"))
        md.append(f"- **{r.drive} seed {r.seed}**"
                  + (f" ([report]({where}/report.md)):" if where else ":"))
        md += [f"  - {x}" for x in lines]
        body.append(f"<h3>{_html.escape(r.drive)} seed {r.seed}</h3><ul>")
        body += [f"<li>{_html.escape(x)}</li>" for x in lines]
        body.append("</ul>" + (f"<p>Single-run report: {_html.escape(where)}/report.html</p>"
                               if where else ""))
    if res.notes:
        md += ["", "## Notes", ""] + [f"- {n}" for n in res.notes]
        body += ["<h2>Notes</h2><ul>"] + [f"<li>{_html.escape(n)}</li>" for n in res.notes]
        body.append("</ul>")
    root = res.out_dir
    write_bytes_atomic(root / "report.md", ("\n".join(md) + "\n").encode())
    write_bytes_atomic(root / "report.html", html_page("agrinav stress suite", body).encode())
    write_bytes_atomic(root / "stress.json",
                       (json.dumps(stress_dict(res, per_run), indent=2) + "\n").encode())
