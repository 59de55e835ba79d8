"""Shared fixtures. Raw inputs are built per test by converters.fixtures.agibot in tmp dirs."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The small real files in ../shared/data/real (CI has the same copy)."""
    if not SHARED_REAL.is_dir():
        pytest.skip(f"{SHARED_REAL} not present")
    return SHARED_REAL
