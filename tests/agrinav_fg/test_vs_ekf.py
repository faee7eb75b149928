"""On simulated runs of every scenario the smoother's relative CEP95 (sigma 120 s, the
comparison harness's metrics) is at least as good as the EKF's on the same run, with a
margin (measured at seed 3, 180 s: 0.10-0.81 m, parallel-ii the smallest; see the closing
note of issue 5)."""

from __future__ import annotations

import pytest

from agrinav.pipeline import prepare_stream
from agrinav.runformat import ReadReport, Run
from agrinav.sim import simulate
from compare.runner import compare_stream, reference_of

pytestmark = pytest.mark.slow  # five 180 s simulated drives through both back ends

SCENARIOS = ("parallel-i", "parallel-ii", "around-field", "random", "road")
MARGIN_M = 0.03  # fg must be at least this much better (the bar rises with the EKF)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_fg_relative_cep95_at_least_as_good_as_ekf(scenario):
    sim = simulate(scenario, 180.0, seed=3)
    run = Run(f"{scenario}.mcap", sim.vehicle, dict(sim.topics), sim.metadata, ReadReport())
    stream = prepare_stream(run).stream
    comp = compare_stream(stream, reference_of(run, stream), ["ekf", "fg"], scenario,
                          sigma_s=120.0)
    failed = [r for r in comp.results if not r.ok]
    assert not failed, failed
    fg, ekf, gps = (comp.scores[n].relative.cep95_m for n in ("fg", "ekf", "gps"))
    print(f"{scenario}: relative CEP95 fg {fg:.2f} m, ekf {ekf:.2f} m, gps {gps:.2f} m")
    assert fg <= ekf - MARGIN_M
