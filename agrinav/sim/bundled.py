"""The sample runs bundled in ``data/runs/`` and the function that regenerates them.

Regenerate (byte-identical, the simulator is deterministic)::

    .venv/bin/python -m agrinav.sim.bundled            # writes data/runs/*.mcap
    .venv/bin/python -m agrinav.sim.bundled OUT_DIR    # somewhere else

Durations are short so that all of ``data/`` stays under 25 MB.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from agrinav.config import DATA_DIR
from agrinav.sim.run import simulate, write_simulation
from agrinav.sim.scenarios import Scenario


@dataclass(frozen=True)
class BundledRun:
    """One bundled sample run: file stem, scenario, length (s), seed, outages (s, s)."""

    name: str
    scenario: Scenario
    duration_s: float
    seed: int
    outages: tuple[tuple[float, float], ...] = ()


BUNDLED_RUNS: tuple[BundledRun, ...] = (
    BundledRun("parallel-i", Scenario.PARALLEL_I, 300.0, 101),
    BundledRun("parallel-ii", Scenario.PARALLEL_II, 300.0, 102),
    BundledRun("around-field", Scenario.AROUND_FIELD, 240.0, 103),
    BundledRun("random", Scenario.RANDOM, 240.0, 104),
    BundledRun("road", Scenario.ROAD, 240.0, 105),
    BundledRun("stationary", Scenario.STATIONARY, 120.0, 106),
    BundledRun("parallel-ii-outage", Scenario.PARALLEL_II, 300.0, 107, ((120.0, 60.0),)),
)

RUNS_DIR = DATA_DIR / "runs"


def write_bundled(out_dir: str | Path = RUNS_DIR) -> list[Path]:
    """Simulate and write every bundled run into ``out_dir`` (created if missing)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for b in BUNDLED_RUNS:
        sim = simulate(b.scenario, b.duration_s, seed=b.seed, outages=b.outages)
        paths.append(write_simulation(out / f"{b.name}.mcap", sim))
    return paths


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    for p in write_bundled(args[0] if args else RUNS_DIR):
        print(f"{p}  {p.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
