"""Shared fixtures: paths to real captures (skipped cleanly when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
REALDATA = REPO.parent / "shared" / "realdata"
DATA = REPO / "data"


@pytest.fixture
def realdata() -> Path:
    """``../shared/realdata``; the test is skipped when the folder is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real captures not found at {REALDATA}")
    return REALDATA
