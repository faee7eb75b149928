"""Runs the EKF cannot estimate: one line naming what is missing, exit 2 (issue 11/14)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from agrinav.cli import main
from agrinav.errors import InputError
from agrinav_ekf import EkfBackend


def test_a_stream_without_imu_is_an_input_error(synth):
    stream, _ = synth(60.0, seed=2)
    with pytest.raises(InputError, match=r"needs the IMU \(/imu\)"):
        EkfBackend().run(replace(stream, imu=None))


def test_agrinav_run_on_a_gps_only_run_is_one_line_and_exit_2(tmp_path, capsys):
    from agrinav.runformat import write_run
    from agrinav.sim import simulate

    sim = simulate("parallel-ii", 60.0, seed=3)
    path = tmp_path / "gps-only.mcap"
    write_run(path, [sim.topics["/gps/fix"], sim.topics["/gps/velocity"]], sim.vehicle)
    for backend in ("ekf", "ekf-tracked", "ekf-smooth"):
        code = main(["run", str(path), "--backend", backend, "-o", str(tmp_path / "t.csv")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert len(err) == 1 and "needs the IMU (/imu)" in err[0], err
        assert "Traceback" not in err[0]
