"""The measurement stream's streaming view: typed records in time order."""

from __future__ import annotations

import numpy as np

from agrinav.config import VehicleConfig
from agrinav.stream import (
    GpsPositionBlock,
    GpsPositionRecord,
    ImuBlock,
    ImuRecord,
    MeasurementStream,
    SpeedBlock,
    SpeedRecord,
    SpeedSource,
)


def test_records_merge_in_time_order_imu_first_on_ties():
    n = 5
    t_imu = np.arange(n) * 0.5
    z3 = np.zeros((n, 3))
    imu = ImuBlock(t_imu, z3, z3, np.zeros(n), np.zeros(n), z3, np.zeros(n))
    gps = GpsPositionBlock(np.array([1.0, 2.0]), np.ones((2, 3)), np.ones(2), np.ones(2),
                           np.ones(2, dtype=int), np.zeros(2), np.full((2, 2), np.nan))
    wheel = SpeedBlock(np.array([0.25, 1.0]), np.array([1.0, 2.0]), np.array([True, False]),
                       SpeedSource.WHEEL)
    s = MeasurementStream(0, "EPSG:32635", VehicleConfig(), None,  # type: ignore[arg-type]
                          imu=imu, gps_pos=gps, wheel=wheel)
    recs = list(s.records())
    assert len(recs) == n + 2 + 2
    times = [r.t_s for r in recs]
    assert times == sorted(times)
    at_one = [type(r) for r in recs if r.t_s == 1.0]
    assert at_one == [ImuRecord, GpsPositionRecord, SpeedRecord]
    w = [r for r in recs if isinstance(r, SpeedRecord)]
    assert [r.valid for r in w] == [True, False] and w[0].source is SpeedSource.WHEEL
    assert s.start_s == 0.0 and s.end_s == 2.0
