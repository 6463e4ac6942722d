"""Shared fixtures: hypothesis profile, the shared data folder, temporary run folders, and the
slow-control ones (a quiet canopen logger, a virtual bus of the test's own, the simulated crate)."""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from hypothesis import HealthCheck, settings

if TYPE_CHECKING:
    from rfpmt.slow_control.nodes import SimulatedCrate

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


@pytest.fixture
def quiet_canopen() -> Iterator[None]:
    """canopen logs every SDO transfer at INFO: keep its logger at WARNING during the test."""
    logger = logging.getLogger("canopen")
    level = logger.level
    logger.setLevel(logging.WARNING)
    yield
    logger.setLevel(level)


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A python-can virtual bus name of this test's own (the module's name and a UUID)."""
    return f"{request.module.__name__.rsplit('.', 1)[-1]}-{uuid.uuid4().hex}"


@pytest.fixture
def crate(channel: str) -> Iterator[SimulatedCrate]:
    """The simulated slow-control crate on ``channel``: a simulated clock (it moves only when
    the test advances it) and heartbeats every 20 ms."""
    from hepunits import ms

    from rfpmt.slow_control.devices import SimulatedClock
    from rfpmt.slow_control.nodes import simulated_crate

    with simulated_crate(channel, clock=SimulatedClock(), heartbeat_time=20 * ms) as crate:
        yield crate
