"""The same fleet through ``agrinav batch`` on a dask LocalCluster of two workers, and on a
``dask scheduler`` + ``dask worker`` started as separate processes on 127.0.0.1 (runs
uploaded as bytes): the same fleet report numbers, bit for bit, as computed in this
process. And the CLI's local process pool killed with SIGKILL half way: the same command
again redoes only the runs that had not finished, and ends with the same numbers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from contextlib import suppress
from pathlib import Path

import pytest
from support.waiting import wait_until

pytestmark = pytest.mark.slow
distributed = pytest.importorskip("distributed")  # the optional 'dask' extra

BIN = Path(sys.executable).parent
RUNS = 4  # three simulated runs and broken.mcap


def _cli(fleet_dir: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "agrinav.cli", "batch", str(fleet_dir), "-o", str(out),
            "--backends", "gps,ekf", "--no-figures", "--quiet", *extra]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 1, done.stderr  # broken.mcap fails, the others finish
    return done


def _fleet(out: Path) -> dict:
    return json.loads((out / "fleet.json").read_text())


@pytest.fixture
def local(reference_batch) -> Path:
    """The fleet computed in this process (the numbers every path must give)."""
    return reference_batch.out_dir


def test_a_local_cluster_gives_the_same_numbers(local, fleet_dir, tmp_path, numbers):
    out = tmp_path / "cluster"
    done = _run(_cli(fleet_dir, out, "--scheduler", "local", "--workers", "2"))
    assert "a dask LocalCluster of 2 workers" in done.stdout
    assert numbers(_fleet(out)) == numbers(_fleet(local))
    assert _fleet(out)["totals"]["computed"] == RUNS


@pytest.fixture
def scheduler(tmp_path):
    """A ``dask scheduler`` and one ``dask worker`` as separate processes on 127.0.0.1;
    yields the scheduler's address once the worker has joined."""
    file = tmp_path / "scheduler.json"
    logs = [open(tmp_path / f"{n}.log", "w") for n in ("scheduler", "worker")]  # noqa: SIM115
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(file)],
                              stdout=logs[0], stderr=subprocess.STDOUT, cwd=tmp_path)]
    try:
        wait_until(lambda: file.is_file() and file.stat().st_size > 0, 120,
                   "the scheduler file")
        address = json.loads(file.read_text())["address"]
        procs.append(subprocess.Popen(
            [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-dashboard",
             "--local-directory", str(tmp_path / "worker")],
            stdout=logs[1], stderr=subprocess.STDOUT, cwd=tmp_path))
        with distributed.Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=120)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=30)
        for f in logs:
            f.close()


def test_a_running_scheduler_gives_the_same_numbers(local, fleet_dir, tmp_path, scheduler,
                                                    numbers):
    out = tmp_path / "remote"
    done = _run(_cli(fleet_dir, out, "--scheduler", scheduler, "--upload"))
    assert f"the dask scheduler {scheduler}" in done.stdout
    assert numbers(_fleet(out)) == numbers(_fleet(local))
    a = (local / "road-s3" / "ekf.csv").read_bytes()
    assert (out / "road-s3" / "ekf.csv").read_bytes() == a


def test_sigkill_half_way_then_the_same_command_redoes_only_the_rest(local, fleet_dir,
                                                                     tmp_path, numbers):
    out = tmp_path / "killed"
    cmd = _cli(fleet_dir, out, "--workers", "1")

    def finished() -> set[str]:
        return {p.parent.name for p in out.glob("*/result.json")}

    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own group: the batch and its pool
    try:
        wait_until(lambda: finished() or proc.poll() is not None, 300, "a finished run")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the machine is lost: every process at once
        proc.wait(timeout=30)

    def group_gone() -> bool:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        return False

    wait_until(group_gone, 30, "the killed batch's workers to be gone")
    before = finished()
    assert 1 <= len(before) < RUNS  # half way: one run done, the others not
    done = _run(cmd)
    assert f"{RUNS} runs ({RUNS - len(before)} computed on 1 local processes, " \
        f"{len(before)} cached), 1 failed" in done.stdout
    doc = _fleet(out)
    redone = {r["name"] for r in doc["runs"] if not r["cached"]}
    assert redone == {r["name"] for r in doc["runs"]} - before
    assert doc["totals"]["computed"] == RUNS - len(before)
    assert doc["totals"]["reused"] == len(before)
    assert numbers(doc) == numbers(_fleet(local))


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        kids |= {int(k) for k in task.read_text().split()}
    return kids


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal "
                    "and /proc are Linux's")
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_the_pool_workers_end_with_the_batch_process(how, fleet_dir, tmp_path):
    # a signal to the batch process alone (a service manager's stop, the OOM killer), not to
    # its group: its pool workers must not go on computing runs nobody collects
    proc = subprocess.Popen(_cli(fleet_dir, tmp_path / "out", "--workers", "2",
                                 "--force"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        # the spawn context starts a resource tracker too: wait for two workers beyond it
        wait_until(lambda: len(_children(proc.pid)) >= 3 or proc.poll() is not None, 120,
                   "the batch's pool workers")
        workers = _children(proc.pid)
        assert proc.poll() is None and len(workers) >= 3
        os.kill(proc.pid, how)
        proc.wait(timeout=30)
        wait_until(lambda: not any(_alive(w) for w in workers), 60,
                   "the workers to end with their batch")
    finally:
        with suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
