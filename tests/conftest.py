"""Shared fixtures: hypothesis profile, the shared data folder, temporary run folders, a
compiled-versus-Python comparison of numba kernels, and the slow-control ones (a quiet canopen
logger, a virtual bus of the test's own, the simulated crate) and a small simulated run of the
whole chain, made once per session."""

from __future__ import annotations

import copy
import logging
import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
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


def _assert_same(compiled: Any, python: Any, rtol: float, atol: float, where: str) -> None:
    """Assert that two results (arrays, numbers, tuples of them) are equal or within tolerance."""
    if isinstance(compiled, tuple):
        assert isinstance(python, tuple), f"{where}: {type(python).__name__}, not a tuple"
        assert len(compiled) == len(python), f"{where}: {len(python)} items, not {len(compiled)}"
        for index, (a, b) in enumerate(zip(compiled, python, strict=True)):
            _assert_same(a, b, rtol, atol, f"{where}[{index}]")
    elif compiled is None or isinstance(compiled, str):
        assert compiled == python, where
    elif rtol == 0.0 and atol == 0.0:
        np.testing.assert_array_equal(compiled, python, err_msg=where)
    else:
        np.testing.assert_allclose(
            compiled, python, rtol=rtol, atol=atol, equal_nan=True, err_msg=where
        )


Comparison = Callable[..., tuple[Any, tuple[Any, ...]]]


@pytest.fixture(scope="session")
def compiled_vs_python() -> Comparison:
    """Run a numba kernel and its pure-Python form (``.py_func``) on the same inputs.

    ``compiled_vs_python(kernel, *args, rtol=0.0, atol=0.0)`` calls ``kernel`` and
    ``kernel.py_func`` each on its own deep copy of ``args``, asserts that the results and the
    arguments after the calls (the outputs a kernel writes in place) are equal (NaNs equal
    NaNs), or within ``rtol`` / ``atol`` where given (the compiled form may contract
    multiply-adds or reorder sums), and returns the compiled result and the compiled run's
    arguments, for the test's own assertions.
    """

    def compare(
        kernel: Any, *args: Any, rtol: float = 0.0, atol: float = 0.0
    ) -> tuple[Any, tuple[Any, ...]]:
        compiled_args = copy.deepcopy(args)
        python_args = copy.deepcopy(args)
        compiled = kernel(*compiled_args)
        python = kernel.py_func(*python_args)
        name = getattr(kernel, "__name__", repr(kernel))
        _assert_same(compiled, python, rtol, atol, f"{name}: result")
        _assert_same(compiled_args, python_args, rtol, atol, f"{name}: arguments after the call")
        return compiled, compiled_args

    return compare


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


@pytest.fixture(scope="session")
def small_chain(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A run of the whole chain with :data:`small_run.SMALL` (150 particles per species), made
    once for every test that reads it: its folder and summary. Tests must not modify it."""
    from small_run import SMALL

    from rfpmt.chain.pipeline import run_pipeline

    out = tmp_path_factory.mktemp("small-chain")
    return out, run_pipeline(SMALL, out, progress=False)
