"""What the estimator thread drives: :class:`EstimatorPipeline` (one sensor message in,
the estimates it gave) and the production one, :class:`FusionPipeline`
(:class:`~agrinav.preprocess.streaming.StreamingPreprocessor` -> a streaming back end)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from agrinav.backend import StreamSetup
from agrinav.online.config import OnlineConfig
from agrinav.pipeline import streaming_backend
from agrinav.preprocess.streaming import StreamingPreprocessor
from agrinav.stream import ImuRecord
from agrinav.trajectory import BackendEvent, Estimate

__all__ = ["Attitude", "EstimatorPipeline", "FusionPipeline", "PipelineFactory",
           "fusion_pipeline"]


@dataclass(frozen=True)
class Attitude:
    """The preprocessor's latest tilt and yaw rate (tractor frame, rad and rad/s): what the
    guidance sentences carry beside the estimate."""

    roll_rad: float
    pitch_rad: float
    yaw_rate_radps: float


class EstimatorPipeline(Protocol):
    """What the estimator thread drives: one sensor message in, the estimates it gave."""

    name: str

    def push(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> list[Estimate]: ...

    def new_events(self) -> list[BackendEvent]:
        """The back end's integrity events since the last call (resets, give-ups...)."""
        ...


PipelineFactory = Callable[[StreamSetup, OnlineConfig], EstimatorPipeline]


class FusionPipeline:
    """The production pipeline: StreamingPreprocessor -> a streaming back end
    (:func:`agrinav.pipeline.streaming_backend`)."""

    def __init__(self, setup: StreamSetup, config: OnlineConfig) -> None:
        self.name = config.backend
        self.pre = StreamingPreprocessor(setup.vehicle, setup.receiver, setup.crs,
                                         setup.t0_ns, config.calibration)
        self.est = streaming_backend(config.backend, setup, config.lag_s)
        self.attitude: Attitude | None = None
        self._events_seen = 0

    def push(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> list[Estimate]:
        out = []
        for m in self.pre.push(topic, t_ns, fields):
            if isinstance(m, ImuRecord):
                self.attitude = Attitude(m.roll_rad, m.pitch_rad, m.yaw_rate_radps)
            e = self.est.push(m)
            if e is not None:
                out.append(e)
        return out

    def new_events(self) -> list[BackendEvent]:
        events = self.est.events
        fresh = list(events[self._events_seen:])
        self._events_seen = len(events)
        return fresh


def fusion_pipeline(setup: StreamSetup, config: OnlineConfig) -> EstimatorPipeline:
    return FusionPipeline(setup, config)
