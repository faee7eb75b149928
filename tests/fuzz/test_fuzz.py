"""A seeded fuzz budget in ``make test``: every reader gets generated hostile input and must
either read it (output invariants hold) or refuse it with an AgrinavError. Derandomized,
so the same inputs run every time; ``make fuzz`` runs the long campaign
(``tests/fuzz/campaign.py``)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from readers import run_reader  # noqa: E402 - tests/fuzz is on sys.path (conftest)
from strategies import STRATEGIES  # noqa: E402

# examples per reader: about a minute in all on one core
BUDGET = {"nmea": 300, "rtklib": 300, "imu_csv": 200, "speed_csv": 200, "gps_csv": 200,
          "mcap": 300, "detect": 150, "vehicle_json": 200, "calibration_json": 200,
          "receiver_json": 200, "can_log": 150, "rosbag": 100}


@pytest.mark.parametrize("reader", sorted(STRATEGIES))
def test_reader_refuses_or_reads(reader: str) -> None:
    @settings(max_examples=BUDGET[reader], derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck), print_blob=True)
    @given(STRATEGIES[reader])
    def one(data: str | bytes) -> None:
        run_reader(reader, data)

    one()
