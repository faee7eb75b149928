"""One run's task: its cache key, the worker function and the atomic output folder.

:func:`process_run` is what a worker executes (a process of the local pool or a
``dask.distributed`` worker): :func:`compare.runner.compare_run` and
:func:`compare.report.write_report` into a hidden staging folder, the run's
:class:`~compare.fleet.records.RunRow` written last as ``result.json``, then the staging
folder renamed to the run's folder. A run folder therefore exists complete or not at all;
``result.json`` whose key matches is the cache. With ``--upload`` the run travels as bytes
and the folder comes back as bytes, so the workers need no shared file system.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from agrinav import __version__
from agrinav.atomic import write_bytes_atomic
from agrinav.errors import AgrinavError
from compare.fleet.records import BackendRow, FleetOptions, RunRow

if TYPE_CHECKING:
    from compare.runner import Comparison

__all__ = ["PARTIAL_PREFIX", "RESULT_FILE", "RunTask", "TaskOutcome", "cache_key",
           "cached_row", "clean_partials", "file_sha256", "install_files", "install_folder",
           "process_run", "row_of"]

RESULT_FILE = "result.json"
PARTIAL_PREFIX = ".partial-"
"""Staging folders (and the old folder being replaced) start with this: a killed batch
leaves them behind and the next one removes them."""


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's content."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def cache_key(content_sha256: str, options: FleetOptions) -> str:
    """The cache key of one run: its content hash, the options and the package version."""
    doc = {"run_sha256": content_sha256, "options": options.key_fields(),
           "agrinav": __version__}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (picklable, nothing else is shared).

    Attributes:
        name: the run's output folder name.
        source: the run file as given (read by the worker unless ``data`` is given).
        key: the cache key.
        options: the batch's options.
        out_dir: the batch folder the worker installs the run folder into; None with
            ``data`` (the folder's files come back in the outcome).
        data: the run file's bytes (``--upload``), else None.
    """

    name: str
    source: str
    key: str
    options: FleetOptions
    out_dir: str | None
    data: bytes | None = None


@dataclass(frozen=True)
class TaskOutcome:
    """What a worker returns: the row, and with ``--upload`` the folder's files
    (relative path -> bytes, ``result.json`` included)."""

    row: RunRow
    files: tuple[tuple[str, bytes], ...] | None = None


def row_of(cmp: Comparison, name: str, source: str, key: str) -> RunRow:
    """The :class:`RunRow` of a comparison (``name``: the run's folder, ``source``: its file
    as given, ``key``: its cache key); integrity events counted per kind."""
    rows = []
    for r in cmp.results:
        sc = cmp.scores.get(r.name)
        ab = sc.absolute if sc is not None else None
        rel = sc.relative if sc is not None else None
        events: tuple[tuple[str, int], ...] = ()
        if r.trajectory is not None:
            events = tuple(sorted((k.value, n) for k, n in r.trajectory.event_counts().items()))
        rows.append(BackendRow(
            name=r.name, ok=r.ok, error=r.error,
            abs_cep95_m=ab.cep95_m if ab is not None else math.nan,
            rel_cep95_m=rel.cep95_m if rel is not None else math.nan,
            abs_improvement_pct=_or_nan(sc.abs_improvement_pct if sc else None),
            rel_improvement_pct=_or_nan(sc.rel_improvement_pct if sc else None),
            pass_to_pass_m=sc.pass_to_pass_m if sc is not None else math.nan,
            events=events, wall_s=r.wall_s, realtime_factor=r.realtime_factor,
            estimates=len(r.trajectory) if r.trajectory is not None else 0))
    return RunRow(name=name, source=source, key=key, ok=True,
                  duration_s=float(cmp.duration_s), receiver=cmp.stream.receiver.name,
                  outages=len(cmp.outages_s), backends=tuple(rows))


def _or_nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _first_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}".rstrip(": ")


def _compare_into(task: RunTask, run_path: Path, stage: Path) -> RunRow:
    """Compare one run and write its report into ``stage``; a bad run is a failed row."""
    from agrinav.pipeline import StreamSettings
    from compare.report import write_report
    from compare.runner import compare_run

    o = task.options
    try:
        cmp = compare_run(run_path, o.backends, o.sigma_s, o.lag_s,
                          StreamSettings(calibration=o.calibration, crs=o.crs))
        write_report(cmp, stage, figures=o.figures)
    except AgrinavError as exc:  # bad input: the same every time, so cached
        return RunRow(task.name, task.source, task.key, ok=False,
                      error=str(exc).replace(str(run_path), task.source))
    except Exception as exc:  # noqa: BLE001 - one run's bug must not sink the batch
        return RunRow(task.name, task.source, task.key, ok=False, cacheable=False,
                      error=_first_line(exc).replace(str(run_path), task.source))
    return row_of(cmp, task.name, task.source, task.key)


def _write_row(stage: Path, row: RunRow) -> None:
    write_bytes_atomic(stage / RESULT_FILE,
                       (json.dumps(row.to_dict(), indent=2) + "\n").encode())


def install_folder(stage: Path, final: Path) -> None:
    """Put the complete staging folder ``stage`` in place of ``final`` (renames only: an
    old ``final`` is first moved aside under a partial name, then removed)."""
    old = None
    if final.exists():
        old = final.with_name(f"{PARTIAL_PREFIX}{final.name}-old-{uuid.uuid4().hex[:8]}")
        os.replace(final, old)
    os.replace(stage, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def process_run(task: RunTask) -> TaskOutcome:
    """Compare one run (the worker function; never raises for a bad run).

    Shared mode (``task.out_dir``): the run is read from ``task.source`` and its folder
    installed under ``out_dir``. Upload mode (``task.data``): the run is written to a
    temporary file and the folder's files are returned.
    """
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="agrinav-batch-") as tmp:
        if task.data is not None:
            run_path = Path(tmp) / Path(task.source).name
            run_path.write_bytes(task.data)
            stage = Path(tmp) / "out"
        else:
            assert task.out_dir is not None
            run_path = Path(task.source)
            stage = Path(task.out_dir) / f"{PARTIAL_PREFIX}{task.name}-{uuid.uuid4().hex[:8]}"
        stage.mkdir(parents=True)
        try:
            row = _compare_into(task, run_path, stage)
            row = replace(row, cpu_s=time.process_time() - cpu0,
                          wall_s=time.perf_counter() - wall0)
            _write_row(stage, row)
            if task.data is not None:
                files = tuple((p.relative_to(stage).as_posix(), p.read_bytes())
                              for p in sorted(stage.rglob("*")) if p.is_file())
                return TaskOutcome(row, files)
            install_folder(stage, Path(task.out_dir) / task.name)
        finally:
            if stage.exists():
                shutil.rmtree(stage, ignore_errors=True)
    return TaskOutcome(row)


def install_files(out_dir: Path, name: str, files: tuple[tuple[str, bytes], ...]) -> None:
    """Write an uploaded run's files (``result.json`` last) into a staging folder under
    ``out_dir`` and install it as ``out_dir/name``."""
    stage = out_dir / f"{PARTIAL_PREFIX}{name}-{uuid.uuid4().hex[:8]}"
    try:
        for rel, data in sorted(files, key=lambda f: f[0] == RESULT_FILE):
            p = stage / rel
            if ".." in Path(rel).parts or Path(rel).is_absolute():
                raise ValueError(f"unsafe path in an uploaded result: {rel}")
            p.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(p, data)
        install_folder(stage, out_dir / name)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


def cached_row(out_dir: Path, name: str, key: str) -> RunRow | None:
    """The stored row of ``out_dir/name`` when its key is ``key`` and it may be reused."""
    p = out_dir / name / RESULT_FILE
    try:
        row = RunRow.from_dict(json.loads(p.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if row.key != key or not row.cacheable:
        return None
    return row


def clean_partials(out_dir: Path) -> int:
    """Remove what a killed batch left in ``out_dir`` (staging folders); how many."""
    n = 0
    for p in out_dir.glob(f"{PARTIAL_PREFIX}*"):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        n += 1
    return n
