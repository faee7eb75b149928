"""The smoother reports its progress through the callback the CLI edge gives
(agrinav.pipeline.run_backend), and draws nothing itself."""

from __future__ import annotations

import pytest

from agrinav.pipeline import run_backend


@pytest.mark.parametrize("name", ["fg", "fg-batch"])
def test_progress_goes_from_zero_to_one_through_the_run(drive_120, name, capsys):
    seen: list[float] = []
    run = run_backend(name, drive_120.stream, progress=seen.append)
    assert len(run.trajectory) > 0
    assert seen[0] == 0.0 and seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:], strict=False))  # never backwards
    inside = [f for f in seen if 0.0 < f < 1.0]
    assert len(inside) >= 3  # reported during the pass, not only at its ends
    if name == "fg-batch":
        assert max(inside) == pytest.approx(0.75)  # the pass's share; the solve follows
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_a_back_end_without_progress_still_reports_start_and_end(drive_120):
    seen: list[float] = []
    run_backend("ekf", drive_120.stream, progress=seen.append)
    assert seen == [0.0, 1.0]
