"""Shared fixtures: paths to real captures (skipped cleanly when absent)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# Shared test helpers live in tests/support (a package importable as ``support``).
sys.path.insert(0, str(Path(__file__).resolve().parent))

REPO = Path(__file__).resolve().parent.parent
REALDATA = REPO.parent / "shared" / "realdata"
DATA = REPO / "data"


@pytest.fixture
def realdata() -> Path:
    """``../shared/realdata``; the test is skipped when the folder is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real captures not found at {REALDATA}")
    return REALDATA
