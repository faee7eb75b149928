"""On simulated runs of every scenario the smoother's relative CEP95 (sigma 120 s, the
comparison harness's metrics) is at least as good as the EKF's on the same run."""

from __future__ import annotations

import pytest

sim_mod = pytest.importorskip("agrinav.sim")
pytest.importorskip("agrinav_ekf")

from agrinav.runformat import ReadReport, Run  # noqa: E402
from compare.runner import compare_stream, prepare_stream, reference_of  # noqa: E402

# Known shortfall (issue 5, open): at the default 1 Hz keyframes the smoother loses to the
# improved EKF on parallel-ii (by ~0.07 m) and on road (by ~1.2 m: a sideways drift of up to
# 5.7 m with the colored-noise states). 2 Hz keyframes win on all five but run below the
# 200x speed target and a smoother reset then becomes indeterminate within the lag. strict:
# the day these pass, the marks must go.
_SHORT = pytest.mark.xfail(strict=True, reason="issue 5: fg not yet >= EKF on this drive at "
                                               "1 Hz keyframes (see the closing note)")
SCENARIOS = ("parallel-i", pytest.param("parallel-ii", marks=_SHORT), "around-field", "random",
             pytest.param("road", marks=_SHORT))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_fg_relative_cep95_at_least_as_good_as_ekf(scenario):
    sim = sim_mod.simulate(scenario, 180.0, seed=3)
    run = Run(f"{scenario}.mcap", sim.vehicle, dict(sim.topics), sim.metadata, ReadReport())
    stream, _ = prepare_stream(run)
    comp = compare_stream(stream, reference_of(run, stream), ["ekf", "fg"], scenario,
                          sigma_s=120.0)
    failed = [r for r in comp.results if not r.ok]
    assert not failed, failed
    fg, ekf, gps = (comp.scores[n].relative.cep95_m for n in ("fg", "ekf", "gps"))
    print(f"{scenario}: relative CEP95 fg {fg:.2f} m, ekf {ekf:.2f} m, gps {gps:.2f} m")
    assert fg <= ekf
