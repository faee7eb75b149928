"""The online service: sources -> preprocessing -> a streaming back end -> NMEA and a log.

Threads (the estimator has one of its own and never waits on output):

- one per source (:mod:`agrinav.online.sources`), putting messages on the input queue
  (live sources never block: a full queue drops the message and counts it);
- the estimator thread: restores time order across sources (:mod:`agrinav.online.reorder`:
  a short hold, ``reorder_s``, lets a GPS fix that arrives after IMU samples of the same
  instant take its place), feeds the pipeline (:mod:`agrinav.online.fusion`) and hands
  its estimates to the :class:`~agrinav.online.publish.Publisher` (NMEA at the output
  rate, the log's estimate topics);
- the output thread (:mod:`agrinav.online.outputs`), the log thread
  (:mod:`agrinav.online.log`) and a status thread printing :meth:`Health.status_line`.

The back end is made when its frame is known: at the first message when ``crs`` is given,
else at the first GPS fix (the UTM zone of that fix); messages before it are held
(up to :data:`PRESTART_MAX`) and then replayed into the estimator. The session's settings
are :class:`~agrinav.online.config.OnlineConfig`.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

from agrinav.backend import StreamSetup
from agrinav.config import load_receiver
from agrinav.errors import AgrinavError, InputError
from agrinav.frames import resolve_crs
from agrinav.online.config import OnlineConfig
from agrinav.online.fusion import EstimatorPipeline, PipelineFactory, fusion_pipeline
from agrinav.online.health import Health, HealthSnapshot
from agrinav.online.log import RotatingRunLog
from agrinav.online.nmea_out import OutputFix
from agrinav.online.outputs import NmeaOutputs
from agrinav.online.publish import DataClock, Publisher
from agrinav.online.reorder import Reorderer
from agrinav.online.sources import InputMessage, Source, make_source
from agrinav.trajectory import Estimate

__all__ = ["OnlineService", "OnlineSummary", "run_online"]

SWITCH_INTERVAL_S = 0.0005  # GIL hand-over while the session runs (Python's default: 5 ms)
PRESTART_MAX = 20_000  # messages held before the frame is known (200 s of 100 Hz IMU)
INPUT_QUEUE_MAX = 100_000


@dataclass(frozen=True)
class OnlineSummary:
    """How a session went: the final health counts and the log parts written."""

    health: HealthSnapshot
    log_parts: tuple[str, ...]
    error: str = ""


_STOP = object()


class OnlineService:
    """One online session. ``start()`` binds sockets, opens the log and starts the threads;
    ``wait()`` returns when the inputs are exhausted (replay) or ``stop()`` was called.

    Args:
        config: the session's settings.
        pipeline_factory: makes the estimator pipeline once the frame is known
            (default: preprocessing + ``config.backend``).
        on_output: called on the estimator thread with each OutputFix sent and the
            estimate behind it (tests and benchmarks; keep it cheap).
        status_stream: where status lines go (stderr).
    """

    def __init__(self, config: OnlineConfig, pipeline_factory: PipelineFactory | None = None,
                 on_output: Callable[[OutputFix, Estimate], None] | None = None,
                 status_stream: TextIO | None = None) -> None:
        if not config.sources:
            raise InputError("no SOURCE given (e.g. replay:RUN.mcap or json+udp://:5600)")
        if not (0 < config.rate_hz <= 100.0):
            raise InputError(f"--rate must be in (0, 100] Hz, got {config.rate_hz}")
        if config.reorder_s < 0:
            raise InputError(f"--reorder must be >= 0 s, got {config.reorder_s}")
        self.config = config
        self.health = Health(stale_after_s=config.stale_after_s)
        self.stop_event = threading.Event()
        self.done = threading.Event()
        self.error = ""
        self._factory = pipeline_factory or fusion_pipeline
        self._on_output = on_output
        self._status_stream = status_stream or sys.stderr
        self._receiver = config.receiver or load_receiver(config.vehicle.receiver)
        # SimpleQueue (C, lock-free for one consumer) bounded by hand: half the cost of
        # queue.Queue per message
        self._inq: queue.SimpleQueue[Any] = queue.SimpleQueue()
        all_replay = all(not s.live for s in config.sources)
        self._reorder = Reorderer(0.0 if all_replay else config.reorder_s)
        # a replay's data runs at its rate; as fast as possible (0) is timed as if live
        self.data_clock = DataClock(config.replay_rate if all_replay and config.replay_rate > 0
                                    else 1.0)
        self._pipeline: EstimatorPipeline | None = None
        self._setup: StreamSetup | None = None
        self._prestart: deque[InputMessage] = deque()
        self.publisher: Publisher | None = None
        self.sources: list[Source] = []
        self.outputs: NmeaOutputs | None = None
        self.log: RotatingRunLog | None = None
        self._threads: list[threading.Thread] = []
        self._started = False

    # ------------------------------------------------------------------ life cycle

    def start(self) -> OnlineService:
        """Bind, open and start everything; raises InputError on bad addresses/files."""
        cfg = self.config
        try:
            for spec in cfg.sources:
                emit = self._emit_live if spec.live else self._emit_blocking
                self.sources.append(make_source(spec, emit, self.health, self.stop_event,
                                                cfg.replay_rate))
            self.outputs = NmeaOutputs(cfg.outputs, self.health,
                                       data_clock_ns=self.data_clock.now_ns,
                                       notify=self._notify)
            if cfg.log_path:
                meta = {"agrinav.online": {"backend": cfg.backend, "lag_s": str(cfg.lag_s),
                                           "rate_hz": str(cfg.rate_hz),
                                           "point": cfg.point.value,
                                           "sources": " ".join(s.text for s in cfg.sources)}}
                self.log = RotatingRunLog(cfg.log_path, cfg.vehicle, self.health, meta,
                                          rotate_s=cfg.log_rotate_s, flush_s=cfg.log_flush_s)
        except BaseException:
            self._close_partial()
            raise
        self.publisher = Publisher(cfg, self.health, self.outputs, self.log, self._on_output,
                                   self.data_clock)
        self._started = True
        # A thread waiting for the GIL (the estimator, the output thread) waits for up to the
        # switch interval while another thread computes: 5 ms by default, the whole EKF
        # budget. A shorter interval costs a little throughput and bounds that wait.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self.outputs.start()
        if self.log is not None:
            self.log.start()
        est = threading.Thread(target=self._estimator_main, name="estimator", daemon=True)
        self._threads.append(est)
        est.start()
        if cfg.status_every_s > 0 and not cfg.quiet:
            st = threading.Thread(target=self._status_main, name="status", daemon=True)
            self._threads.append(st)
            st.start()
        for s in self.sources:
            s.start()
        return self

    def _notify(self, line: str) -> None:
        """One alert line for the operator on the status stream (also with ``quiet``,
        which silences the periodic status lines only)."""
        print(f"agrinav online: {line}", file=self._status_stream, flush=True)

    def _close_partial(self) -> None:
        self.stop_event.set()
        for s in self.sources:
            sock = getattr(s, "sock", None)
            if sock is not None:
                sock.close()
        if self.outputs is not None:
            self.outputs.stop()
        if self.log is not None:
            self.log.close()

    def stop(self) -> None:
        """Ask every thread to finish (safe from a signal handler)."""
        self.stop_event.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the session is over; True if it is."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.done.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            self.done.wait(0.1)  # short waits keep the main thread responsive to signals
        return True

    def close(self) -> OnlineSummary:
        """Stop, drain what was received, close the log and the sockets."""
        self.stop_event.set()
        for s in self.sources:
            s.join(timeout=2.0)
        if self._started:
            self._inq.put(_STOP)
        for t in self._threads:
            t.join(timeout=30.0)
        if self.outputs is not None:
            self.outputs.stop()
        parts: list[str] = []
        if self.log is not None:
            parts = [str(p) for p in self.log.close()]
        if self._started:
            sys.setswitchinterval(self._switch_interval)
            self._started = False
        return OnlineSummary(self.health.snapshot(), tuple(parts), self.error)

    # ------------------------------------------------------------------ input side

    def _emit_live(self, m: InputMessage) -> None:
        if self._inq.qsize() >= INPUT_QUEUE_MAX:  # the estimator is far behind: shed load
            self.health.add("dropped")
            return
        self._inq.put(m)

    def _emit_blocking(self, m: InputMessage) -> None:
        """Replay waits for the estimator instead of dropping (back pressure)."""
        while self._inq.qsize() >= INPUT_QUEUE_MAX:
            if self.stop_event.wait(0.005):
                return
        if not self.stop_event.is_set():
            self._inq.put(m)

    def _inputs_exhausted(self) -> bool:
        return all(s.finite and s.finished.is_set() for s in self.sources)

    # ------------------------------------------------------------------ estimator thread

    def _estimator_main(self) -> None:
        try:
            self._estimator_loop()
        except AgrinavError as exc:  # e.g. a back end that cannot start: one line
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001 - a bug in a back end: end the session
            import traceback

            self.error = f"estimator failed: {exc!r}"
            traceback.print_exc()
        finally:
            self.done.set()

    def _estimator_loop(self) -> None:
        q = self._inq
        reorder = self._reorder
        while True:
            try:
                m = q.get(timeout=0.02)
            except queue.Empty:
                m = None
            if m is _STOP:
                break
            now = time.monotonic()
            if m is None:
                ready = reorder.poll(now)
                if not ready and q.empty() and self._inputs_exhausted():
                    break
            else:
                ready, late = reorder.push(m, now)
                if late:
                    self.health.add("late")
            for r in ready:
                self._process(r)
            if self.stop_event.is_set() and m is None:
                break
        while True:  # drain what already arrived
            try:
                m = q.get_nowait()
            except queue.Empty:
                break
            if m is not _STOP:
                ready, late = reorder.push(m, time.monotonic())
                if late:
                    self.health.add("late")
                for r in ready:
                    self._process(r)
        for r in reorder.flush():
            self._process(r)

    def _process(self, m: InputMessage) -> None:
        assert self.publisher is not None
        self.publisher.input(m, time.perf_counter_ns())
        self.health.add("processed")
        if self.log is not None:
            self.log.put(m.topic, m.t_ns, {"t_ns": m.t_ns, **m.fields})
        if self._pipeline is None:
            if not self._begin(m):
                return
            held, self._prestart = list(self._prestart), deque()
            for h in held:
                self._push(h)
            return
        self._push(m)

    def _begin(self, m: InputMessage) -> bool:
        """Make the pipeline if the frame is known now; else hold ``m``."""
        crs = self.config.crs
        if crs is None:
            if m.topic != "/gps/fix" or abs(float(m.fields["latitude_deg"])) > 90.0 \
                    or abs(float(m.fields["longitude_deg"])) > 180.0:
                self._prestart.append(m)
                if len(self._prestart) > PRESTART_MAX:
                    self._prestart.popleft()
                    self.health.add("dropped")
                    self.health.note("input before the first GPS fix dropped (no frame yet)")
                return False
            crs = resolve_crs(None, float(m.fields["latitude_deg"]),
                              float(m.fields["longitude_deg"]))
        self._prestart.append(m)
        first = min(h.t_ns for h in self._prestart)
        t0_ns = (first // 1_000_000_000) * 1_000_000_000
        self._setup = StreamSetup(t0_ns, crs, self.config.vehicle, self._receiver)
        self._pipeline = self._factory(self._setup, self.config)
        assert self.publisher is not None
        self.publisher.begin(self._setup, self._pipeline)
        if self.log is not None:
            self.log.set_metadata("agrinav.online.frame", {"crs": crs, "t0_ns": str(t0_ns)})
        return True

    def _push(self, m: InputMessage) -> None:
        assert self._pipeline is not None
        try:
            ests = self._pipeline.push(m.topic, m.t_ns, m.fields)
        except AgrinavError as exc:  # a rejected measurement: count it, keep going
            self.health.note(f"estimator: {exc}")
            ests = []
        for ev in self._pipeline.new_events():
            # a reset or a give-up is the operator's to know at once, not only at the end
            self.health.note(f"{self._pipeline.name}: {ev.kind.value} events")
            self._notify(f"{self._pipeline.name}: {ev.line()}")
        pub = self.publisher
        assert pub is not None
        for e in ests:
            pub.estimate(e, m.recv_ns)
        pub.bridge(m.t_ns, m.recv_ns)

    # ------------------------------------------------------------------ status thread

    def _status_main(self) -> None:
        period = self.config.status_every_s
        while not self.stop_event.wait(period) and not self.done.is_set():
            self.health.set(backlog=self._inq.qsize())
            print(self.health.status_line(), file=self._status_stream, flush=True)


def run_online(config: OnlineConfig, pipeline_factory: PipelineFactory | None = None,
               stop: threading.Event | None = None,
               on_output: Callable[[OutputFix, Estimate], None] | None = None
               ) -> OnlineSummary:
    """Run a session until its inputs end or ``stop`` is set; returns the summary."""
    svc = OnlineService(config, pipeline_factory, on_output).start()
    try:
        while not svc.done.is_set():
            if stop is not None and stop.is_set():
                break
            svc.done.wait(0.1)
    finally:
        summary = svc.close()
    return summary
