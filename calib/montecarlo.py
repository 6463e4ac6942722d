"""Monte Carlo of a spectrometer calibration run: flight times and RF phases per event.

Each particle of a species gets its own momentum ``p ~ N(p0, sigma_p)`` and path
``L ~ N(L0, sigma_length)`` (independent, as in the reference paper), a true flight time
``flight_time(m, p, L)``, and a measured time ``true + time_offset + N(0, sigma_t)``. The
measured time is split into the RF cycle number and the phase in [0, 1) that the RFPMT sees.

Units are hepunits: MeV, mm, ns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rfpmt.calib.cycles import DEFAULT_PERIOD, split_time
from rfpmt.calib.errors import PhysicsValueError
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.calib.tof import flight_time
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import Validator, check, quantity


@dataclass(frozen=True)
class SpeciesSample:
    """Simulated events of one species.

    Attributes
    ----------
    species : str
        The species name as given.
    mass : float
        Rest energy, MeV.
    p, length : ndarray, shape (n,)
        True momentum (MeV) and path (mm) of each particle.
    true_time : ndarray, shape (n,)
        True flight time, ns.
    measured_time : ndarray, shape (n,)
        ``true_time + time_offset`` plus the timing resolution, ns.
    cycle : ndarray of int64, shape (n,)
        RF cycle number of the measured time.
    phase : ndarray, shape (n,)
        Phase of the measured time in [0, 1) of the period.
    time_offset : float
        The constant delay added to this species' measured times, ns.
    """

    species: str
    mass: float
    p: FloatArray
    length: FloatArray
    true_time: FloatArray
    measured_time: FloatArray
    cycle: IntArray
    phase: FloatArray
    time_offset: float


@dataclass(frozen=True)
class CalibrationRun:
    """A simulated calibration run: the setting and the events of each species.

    Attributes
    ----------
    samples : mapping of str to SpeciesSample
        Events per species, in the order given.
    p, length : float
        Central momentum (MeV) and path (mm).
    sigma_p, sigma_length, sigma_t : float
        Per-particle spreads of momentum (MeV), path (mm) and measured time (ns).
    period : float
        RF period, ns.
    """

    samples: Mapping[str, SpeciesSample]
    p: float
    length: float
    sigma_p: float
    sigma_length: float
    sigma_t: float
    period: float

    def phases(self) -> dict[str, FloatArray]:
        """Measured phases by species."""
        return {name: sample.phase for name, sample in self.samples.items()}

    def nominal_time(self, species: str) -> float:
        """Flight time at the central momentum and path, ns (without the time offset)."""
        return float(flight_time(self.samples[species].mass, self.p, self.length))


_MOMENTUM = quantity("momentum", low=0.0, low_open=True, unit="MeV/c")
_LENGTH = quantity("length", low=0.0, low_open=True, unit="mm")
_PERIOD = quantity("time", low=0.0, low_open=True, unit="ns")
_MOMENTUM_SPREAD = quantity("momentum", low=0.0, unit="MeV/c")
_LENGTH_SPREAD = quantity("length", low=0.0, unit="mm")
_TIME_SPREAD = quantity("time", low=0.0, unit="ns")


def _checked(value: float, name: str, rule: Validator) -> float:
    """``value`` as a float if ``rule`` allows it, else a PhysicsValueError naming it."""
    return float(check(value, name, rule, error=PhysicsValueError))


def simulate_run(
    species: Sequence[str],
    p: float,
    length: float,
    *,
    sigma_p: float = 0.0,
    sigma_length: float = 0.0,
    sigma_t: float = 0.0,
    period: float = DEFAULT_PERIOD,
    events: int | Mapping[str, int] = 100_000,
    time_offsets: Mapping[str, float] | None = None,
    rng: np.random.Generator | int | None = None,
) -> CalibrationRun:
    """Simulate the flight times and RF phases of a calibration run.

    Parameters
    ----------
    species : sequence of str
        Species names (see :func:`rfpmt.calib.particles.mass`), all distinct.
    p : float
        Central momentum, MeV (> 0).
    length : float
        Central flight path, mm (> 0).
    sigma_p : float
        Gaussian momentum spread per particle, MeV.
    sigma_length : float
        Gaussian path spread per particle, mm.
    sigma_t : float
        Gaussian timing resolution per event, ns.
    period : float
        RF period, ns (default 1/612.25 MHz).
    events : int or mapping of str to int
        Events per species (one count for all, or a count per species name); each >= 1.
    time_offsets : mapping of str to float, optional
        Constant delay per species added to its measured times (e.g. a radiator delay), ns;
        species not named get 0.
    rng : numpy.random.Generator or int, optional
        Random generator or seed (``numpy.random.default_rng``).

    Returns
    -------
    CalibrationRun

    Raises
    ------
    PhysicsValueError
        For an invalid setting, an unknown or repeated species, or a draw with a non-positive
        momentum or path (spreads far too large for the central values).
    UnknownParticleError
        For an unknown species name.

    Examples
    --------
    Without spreads every pion takes the nominal 41.2445 ns over 853 cm at 133 MeV/c
    (:func:`~rfpmt.calib.tof.flight_time`), 25.252 periods at 612.25 MHz:

    >>> from hepunits import MeV, cm, ps
    >>> run = simulate_run(["e", "pi"], 133 * MeV, 853 * cm, events=3, rng=1)
    >>> pions = run.samples["pi"]
    >>> pions.measured_time
    array([41.24454388, 41.24454388, 41.24454388])
    >>> pions.cycle, pions.phase
    (array([25, 25, 25]), array([0.25197199, 0.25197199, 0.25197199]))

    With a timing resolution the phases scatter around it:

    >>> run = simulate_run(["e", "pi"], 133 * MeV, 853 * cm, sigma_t=10 * ps, events=3, rng=1)
    >>> run.phases()["pi"]
    array([0.25563842, 0.25221519, 0.25018142])
    """
    names = list(species)
    if not names or len(set(names)) != len(names):
        msg = f"species={names!r} must name at least one species, each once"
        raise PhysicsValueError(msg)
    masses = {name: particle_mass(name) for name in names}
    p0 = _checked(p, "p", _MOMENTUM)
    l0 = _checked(length, "length", _LENGTH)
    t0 = _checked(period, "period", _PERIOD)
    spreads = {
        "sigma_p": _checked(sigma_p, "sigma_p", _MOMENTUM_SPREAD),
        "sigma_length": _checked(sigma_length, "sigma_length", _LENGTH_SPREAD),
        "sigma_t": _checked(sigma_t, "sigma_t", _TIME_SPREAD),
    }
    offsets = dict(time_offsets or {})
    unknown = set(offsets) - set(names)
    if unknown:
        msg = f"time_offsets names {sorted(unknown)} not among species={names!r}"
        raise PhysicsValueError(msg)
    counts = events if isinstance(events, Mapping) else dict.fromkeys(names, events)
    generator = np.random.default_rng(rng)
    samples: dict[str, SpeciesSample] = {}
    for name in names:
        n = int(counts.get(name, 0))
        if n < 1:
            msg = f"events for {name!r} is {counts.get(name)!r}; need >= 1"
            raise PhysicsValueError(msg)
        momentum = p0 + spreads["sigma_p"] * generator.standard_normal(n)
        path = l0 + spreads["sigma_length"] * generator.standard_normal(n)
        true_time = np.asarray(flight_time(masses[name], momentum, path))
        offset = float(offsets.get(name, 0.0))
        measured = true_time + (offset + spreads["sigma_t"] * generator.standard_normal(n))
        cycle, phase = split_time(measured, t0)
        samples[name] = SpeciesSample(
            species=name,
            mass=masses[name],
            p=momentum,
            length=path,
            true_time=true_time,
            measured_time=measured,
            cycle=cycle,
            phase=phase,
            time_offset=offset,
        )
    return CalibrationRun(
        samples=samples,
        p=p0,
        length=l0,
        sigma_p=spreads["sigma_p"],
        sigma_length=spreads["sigma_length"],
        sigma_t=spreads["sigma_t"],
        period=t0,
    )
