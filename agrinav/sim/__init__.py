"""Tractor simulator: the paper's five test drives (plus a parked receiver and a
calibration drive) with its sensor models, written as MCAP runs.

Library entry points: :func:`simulate` and :func:`write_simulation`; the GPS error
generator :func:`agrinav.sim.gps_error.colored_error`.
"""

from agrinav.sim.run import (
    CRS,
    SIM_METADATA,
    START_NS,
    SimTruthParams,
    SimulatedRun,
    parse_outages,
    simulate,
    write_simulation,
)
from agrinav.sim.scenarios import Scenario

__all__ = ["CRS", "SIM_METADATA", "START_NS", "Scenario", "SimTruthParams", "SimulatedRun",
           "parse_outages", "simulate", "write_simulation"]
