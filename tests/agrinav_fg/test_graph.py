"""The graph builder's GPS noise: the white horizontal sigma scales with the fix's HDOP
(issue 11.3)."""

from __future__ import annotations

import gtsam
import numpy as np

from agrinav.config import VehicleConfig, load_receiver
from agrinav.stream import GpsPositionRecord
from agrinav_fg.config import FgConfig
from agrinav_fg.graph import MIN_HDOP_FACTOR, GraphBuilder
from agrinav_fg.keys import C, X


def _fix(hdop: float) -> GpsPositionRecord:
    return GpsPositionRecord(0.0, np.array([0.5, 0.0, 0.0]), hdop, 1.5, 1, 0.0,
                             np.full(2, np.nan))


def _error(graph: GraphBuilder, hdop: float) -> float:
    """The factor's error with the antenna 0.5 m from the fix (inside the Huber threshold)."""
    f = graph.gps_position_factor(0, _fix(hdop))
    vals = gtsam.Values()
    vals.insert(X(0), gtsam.Pose3(gtsam.Rot3(), -graph.l_ant))
    vals.insert(C(0), np.zeros(graph.colored.dim))
    return float(f.error(vals))


def test_the_white_sigma_scales_with_hdop():
    rec = load_receiver("haicom-hi204e")
    graph = GraphBuilder(FgConfig(), VehicleConfig(), rec)
    mid = 0.5 * sum(rec.hdop_range)
    e_mid = _error(graph, mid)
    np.testing.assert_allclose(_error(graph, 2.0 * mid), e_mid / 4.0, rtol=1e-9)
    # no HDOP (NaN, or 0 from a source without one): the model's sigma
    np.testing.assert_allclose(_error(graph, float("nan")), e_mid, rtol=1e-9)
    np.testing.assert_allclose(_error(graph, 0.0), e_mid, rtol=1e-9)
    # a far smaller HDOP trusts the fix at most 1 / MIN_HDOP_FACTOR times more
    np.testing.assert_allclose(_error(graph, 0.01), e_mid / MIN_HDOP_FACTOR ** 2, rtol=1e-9)
