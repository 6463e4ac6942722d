"""Tests of rfpmt.calib.montecarlo: the simulated calibration run."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hepunits import MeV, cm, ns, ps

from rfpmt.calib.errors import PhysicsValueError, UnknownParticleError
from rfpmt.calib.montecarlo import CalibrationRun, simulate_run
from rfpmt.calib.particles import mass

N = 50_000


def _run(**kwargs: object) -> CalibrationRun:
    settings: dict[str, object] = {
        "sigma_p": 0.1 * MeV,
        "sigma_length": 1 * cm,
        "sigma_t": 10 * ps,
        "events": N,
        "rng": 5,
    }
    settings.update(kwargs)
    return simulate_run(["e", "pi"], 133 * MeV, 853 * cm, **settings)  # type: ignore[arg-type]


def test_events_are_consistent() -> None:
    run = _run(time_offsets={"pi": 2.5 * ns})
    for name, sample in run.samples.items():
        assert sample.phase.shape == (N,)
        assert sample.cycle.dtype == np.int64
        assert np.all((sample.phase >= 0.0) & (sample.phase < 1.0))
        # t = (N + phase) T0 reproduces the measured time to rounding
        rebuilt = (sample.cycle + sample.phase) * run.period
        np.testing.assert_allclose(rebuilt, sample.measured_time, rtol=1e-14)
        # the true time is the flight time of each particle's own p and L
        beta = sample.p / np.sqrt(sample.p**2 + mass(name) ** 2)
        np.testing.assert_allclose(
            sample.true_time, sample.length / (beta * 299.792458), rtol=1e-13
        )
        residual = sample.measured_time - sample.true_time - sample.time_offset
        # mean 0 and spread sigma_t within 4 standard errors
        assert abs(residual.mean()) < 4 * 10 * ps / math.sqrt(N)
        assert abs(residual.std() / (10 * ps) - 1.0) < 4 / math.sqrt(2 * N)
        assert abs(sample.p.mean() - 133.0) < 4 * 0.1 / math.sqrt(N)
        assert abs(sample.length.std() / (1 * cm) - 1.0) < 4 / math.sqrt(2 * N)
    assert run.samples["pi"].time_offset == 2.5 * ns
    assert run.samples["e"].time_offset == 0.0


def test_seed_reproduces_and_differs() -> None:
    a, b, c = _run(rng=1), _run(rng=1), _run(rng=2)
    np.testing.assert_array_equal(a.samples["e"].phase, b.samples["e"].phase)
    assert not np.array_equal(a.samples["e"].phase, c.samples["e"].phase)


def test_events_per_species_and_period() -> None:
    run = simulate_run(
        ["e+", "p", "d"], 800.0, 8530.0, events={"e+": 10, "p": 20, "d": 30}, period=2.0, rng=0
    )
    assert [s.phase.size for s in run.samples.values()] == [10, 20, 30]
    assert run.period == 2.0
    # no spreads: every event has the nominal flight time
    np.testing.assert_allclose(run.samples["d"].measured_time, run.nominal_time("d"), rtol=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"species": ["e", "e"]}, PhysicsValueError, "each once"),
        ({"species": ["e", "X"]}, UnknownParticleError, "unknown particle 'X'"),
        ({"p": -1.0}, PhysicsValueError, r"p=-1 MeV/c is out of range: allowed > 0 MeV/c"),
        ({"length": 0.0}, PhysicsValueError, r"length=0 mm is out of range: allowed > 0 mm"),
        ({"sigma_t": -1.0}, PhysicsValueError, r"sigma_t=-1 ns is out of range: allowed >= 0 ns"),
        ({"events": 0}, PhysicsValueError, r"events for 'e' is 0; need >= 1"),
        ({"time_offsets": {"K": 1.0}}, PhysicsValueError, r"time_offsets names \['K'\]"),
        ({"p": 1.0, "sigma_p": 5.0}, PhysicsValueError, r"p=.* momentum must be > 0"),
    ],
)
def test_bad_input(kwargs: dict[str, object], error: type[Exception], match: str) -> None:
    settings: dict[str, object] = {"species": ["e", "pi"], "p": 133.0, "length": 8530.0, "rng": 1}
    settings.update(kwargs)
    species = settings.pop("species")
    p = settings.pop("p")
    length = settings.pop("length")
    with pytest.raises(error, match=match):
        simulate_run(species, p, length, **settings)  # type: ignore[arg-type]
