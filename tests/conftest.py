"""Shared fixtures: hypothesis profile, the shared data folder, temporary run folders."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# numba compiles on first call: no per-example deadline, and a fixed derandomised profile in CI
settings.register_profile(
    "rfpmt",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=bool(os.environ.get("CI")),
)
settings.load_profile("rfpmt")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RFPMT_SHARED", REPO.parent / "shared"))
TPX3_DIR = SHARED / "data" / "tpx3"


@pytest.fixture
def tpx3_dir() -> Path:
    """The folder of real Timepix3 files; skips with the reason where it is absent."""
    if not TPX3_DIR.is_dir():
        pytest.skip(f"real Timepix3 data folder {TPX3_DIR} is absent (set RFPMT_SHARED)")
    return TPX3_DIR
