"""The small common interface every back end offers (DESIGN.md, "Layout").

Batch: ``run(stream) -> Trajectory`` (its integrity events in ``Trajectory.events``).
Streaming: ``push(measurement)`` returns a new :class:`~agrinav.trajectory.Estimate` when
one is ready (None otherwise), and ``events`` holds its integrity events so far. ``compare`` and the
CLI reach back ends only through these two protocols.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from agrinav.config import ReceiverModel, VehicleConfig
from agrinav.stream import Measurement, MeasurementStream
from agrinav.trajectory import BackendEvent, Estimate, Trajectory


@dataclass(frozen=True)
class StreamSetup:
    """What a streaming back end needs before the first measurement arrives.

    Attributes:
        t0_ns: time origin of the records' ``t_s``, UNIX ns.
        crs: the global frame's CRS.
        vehicle: geometry (lever arms, hitch).
        receiver: the cheap receiver's error model.
    """

    t0_ns: int
    crs: str
    vehicle: VehicleConfig
    receiver: ReceiverModel

    @staticmethod
    def of(stream: MeasurementStream) -> StreamSetup:
        return StreamSetup(stream.t0_ns, stream.crs, stream.vehicle, stream.receiver)


ProgressFn = Callable[[float], None]
"""How far a batch estimate has got: the fraction of its work done, 0 to 1. A batch back
end with a ``progress`` attribute calls it when one is set (by the CLI edge, through
:func:`agrinav.pipeline.run_backend`); it never draws anything itself."""


@runtime_checkable
class BatchEstimator(Protocol):
    name: str

    def run(self, stream: MeasurementStream) -> Trajectory:
        """Estimate the whole run."""
        ...


@runtime_checkable
class StreamingEstimator(Protocol):
    name: str

    @property
    def events(self) -> Sequence[BackendEvent]:
        """Its integrity events so far (resets, inflations, give-ups), in time order; it
        only grows, so a caller reads the entries past the last one it saw."""
        ...

    def push(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (time order); return the newest estimate when one is due."""
        ...

    def latest(self) -> Estimate | None:
        """The newest estimate so far."""
        ...
