"""The window solver's settings and its handling of GTSAM's Python callbacks."""

from __future__ import annotations

import gtsam
import numpy as np

from agrinav_fg.config import FgConfig
from agrinav_fg.keys import X
from agrinav_fg.solver import WindowSolver


def test_custom_factors_see_the_smoothers_own_values_not_a_copy():
    # pybind11 copies a C++ Values without a Python wrapper into every CustomFactor
    # callback (the whole window, per factor and linearization); the solver holds the
    # wrapper of ISAM2's linearization point so that the callbacks get it instead
    solver = WindowSolver(FgConfig(), 0, record=False)
    solver.restart()
    seen = []
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 1.0)

    def err(f, vals, jac):
        seen.append(vals)
        if jac is not None:
            jac[0] = np.eye(6)
        return gtsam.Pose3.Logmap(vals.atPose3(f.keys()[0]))

    for i in range(3):
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.CustomFactor(noise, [X(i)], err))
        if i:
            g.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), gtsam.Pose3(), noise))
        v = gtsam.Values()
        v.insert(X(i), gtsam.Pose3())
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        stamps.insert((X(i), float(i)))
        solver._smoother.update(g, v, stamps)
    assert seen and all(s is solver._theta for s in seen)
    assert solver._theta.size() == 3  # a live view of the smoother's values
    solver.clear()
    assert solver._theta is None
