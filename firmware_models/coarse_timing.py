r"""Coarse timing against the MAMI bunch clock: species by coarse TOF, RF cycle per event.

The RFPMT anode gives a signal with a ns rise time. A discriminator times it (RMS ``jitter``)
and an FPGA TDC (:mod:`rfpmt.firmware_models.tdc`) stamps it against a system clock locked to
the 76.53 MHz bunch clock (2449 MHz / 32, period :data:`BUNCH_PERIOD` = 13.07 ns), running
``clock_multiple`` times faster. A stamp is an int64 in units of the system period over
``2**table_bits``; the coarse TOF is the stamp minus the edge of the bunch that produced the
event. That bunch is known from a coincidence with the second arm (Kaos, as in the paper) or
from single-bunch operation; its timing only has to be better than half a bunch period.

Why the coincidence matters: timed against the bunch clock alone, a flight time is known
modulo 13.07 ns, and e and pi at 133 MeV/c over 853 cm differ by 12.79 ns, i.e. by only
0.27 ns modulo the bunch period (:func:`identify_species` with ``modulo``); p and d at
800 MeV/c differ by 28.67 ns, 2.54 ns modulo the bunch period.

The bridge to the ps phase: the RFPMT measures the flight time modulo the RF period
:math:`T_0` = 1/612.25 MHz = 1.633 ns (8 per bunch period), :math:`t = (N + \Phi) T_0`. The
coarse TOF picks :math:`N` (:func:`rfpmt.calib.cycles.resolve_cycles`). One event's own coarse
time picks it right with probability :math:`\mathrm{erf}(T_0 / (2\sqrt2\,\sigma))`
(:func:`single_event_reliability`, ``sigma`` the RMS of coarse time minus phase time); the mean
coarse time of a species picks it right for every event whose flight time lies within
:math:`T_0/2` of the mean, i.e. all of them in SpekC, where the flight times spread by tens of
ps (:func:`cycle_study`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from hepunits import MeV, cm, ps

from rfpmt.calib.cycles import (
    DEFAULT_BUNCH_SPACING,
    DEFAULT_PERIOD,
    DEFAULT_RF_FREQUENCY,
    resolve_cycles,
    split_time,
)
from rfpmt.calib.particles import mass
from rfpmt.calib.tof import flight_time
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import check, integer, quantity
from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.firmware_models.tdc import (
    Calibration,
    DelayLine,
    code_density_calibration,
    fine_codes,
    make_delay_line,
    measure,
)

__all__ = [
    "BUNCH_PERIOD",
    "LINAC_FREQUENCY",
    "RF_PERIOD",
    "SPEKC_LENGTH",
    "CoarseTimer",
    "CycleStudy",
    "coarse_tof",
    "cycle_study",
    "identify_species",
    "make_coarse_timer",
    "predicted_times",
    "separation_gap",
    "single_event_reliability",
    "stamps_to_time",
]

LINAC_FREQUENCY: Final = 4.0 * DEFAULT_RF_FREQUENCY
"""MAMI microwave frequency, 2449 MHz (1/ns): four times the RFPMT drive."""
BUNCH_PERIOD: Final = DEFAULT_BUNCH_SPACING
"""Bunch spacing in single-pulse operation, 32 / 2449 MHz = 13.07 ns."""
RF_PERIOD: Final = DEFAULT_PERIOD
"""RFPMT scanning period, 4 / 2449 MHz = 1.633 ns (612.25 MHz)."""
SPEKC_LENGTH: Final = 853.0 * cm
"""SpekC flight path from target to detector (paper, section 3)."""


@dataclass(frozen=True)
class CoarseTimer:
    """Discriminator and bunch-locked TDC timing the anode signal.

    Attributes
    ----------
    line : DelayLine
        The TDC; its period is ``BUNCH_PERIOD / clock_multiple``.
    calibration : Calibration
        Its code-density calibration.
    clock_multiple : int
        System clock edges per bunch period.
    jitter : float
        RMS of the discriminator time of the anode signal, ns.
    """

    line: DelayLine
    calibration: Calibration
    clock_multiple: int
    jitter: float

    @property
    def lsb(self) -> float:
        """Weight of one stamp unit, ns."""
        return self.line.period / (1 << self.calibration.table_bits)


def make_coarse_timer(
    *,
    clock_multiple: int = 4,
    bin_width: float = 50.0 * ps,
    dnl: float = 0.3,
    jitter: float = 100.0 * ps,
    calibration_hits: int = 200_000,
    table_bits: int = 12,
    rng: np.random.Generator,
) -> CoarseTimer:
    """Build and code-density calibrate the TDC of the coarse timing.

    Parameters
    ----------
    clock_multiple : int
        System clock over bunch clock (1 to 32; 4 gives 306.1 MHz).
    bin_width : float
        Nominal TDC cell delay, ns.
    dnl : float
        Relative RMS scatter of the cell delays.
    jitter : float
        RMS of the anode discriminator time, ns (>= 0; sub-ns for a ns-rise-time signal).
    calibration_hits : int
        Hits of the code-density run (>= 1000).
    table_bits : int
        Fractional bits of the fine time.
    rng : numpy.random.Generator
        Source of the cell delays and of the calibration hits.

    Returns
    -------
    CoarseTimer
        The calibrated timer.

    Raises
    ------
    FirmwareValueError
        For out-of-range arguments.
    """
    check(clock_multiple, "clock_multiple", integer(1, 32), error=FirmwareValueError)
    check(jitter, "jitter", quantity("time", 0.0, unit="ns"), error=FirmwareValueError)
    check(calibration_hits, "calibration_hits", integer(1000, 1 << 40), error=FirmwareValueError)
    period = BUNCH_PERIOD / clock_multiple
    line = make_delay_line(bin_width, period, dnl=dnl, rng=rng)
    codes = fine_codes(line, rng.uniform(0.0, period, calibration_hits))
    calibration = code_density_calibration(line, codes, table_bits=table_bits)
    return CoarseTimer(
        line=line, calibration=calibration, clock_multiple=clock_multiple, jitter=float(jitter)
    )


def coarse_tof(
    timer: CoarseTimer,
    flight_times: npt.ArrayLike,
    bunches: npt.ArrayLike,
    rng: np.random.Generator,
) -> IntArray:
    """Coarse TOF stamps of events: anode stamp minus the edge of the producing bunch.

    Parameters
    ----------
    timer : CoarseTimer
        The calibrated timer.
    flight_times : array_like of float, shape (n,)
        True flight times, ns (> 0).
    bunches : array_like of int, shape (n,)
        Index of the bunch that produced each event (>= 0), known from the coincidence.
    rng : numpy.random.Generator
        Source of the discriminator jitter.

    Returns
    -------
    ndarray of int64, shape (n,)
        Coarse TOF in units of :attr:`CoarseTimer.lsb`.
    """
    tof = np.asarray(flight_times, dtype=np.float64).ravel()
    bunch = np.asarray(bunches, dtype=np.int64).ravel()
    if tof.shape != bunch.shape:
        msg = f"flight_times {tof.shape} and bunches {bunch.shape} must have the same shape"
        raise FirmwareValueError(msg)
    if not np.all(np.isfinite(tof) & (tof > 0.0)) or np.any(bunch < 0):
        msg = "flight_times must be finite and > 0 ns and bunches >= 0"
        raise FirmwareValueError(msg)
    arrival = bunch * BUNCH_PERIOD + tof + rng.normal(0.0, timer.jitter, tof.size)
    _, stamp = measure(timer.line, timer.calibration, arrival)
    edge = (bunch * timer.clock_multiple) << timer.calibration.table_bits
    return stamp - edge


def stamps_to_time(timer: CoarseTimer, stamps: npt.ArrayLike) -> FloatArray:
    """Convert coarse-TOF stamps to ns (the edge of the model)."""
    return np.asarray(stamps, dtype=np.float64) * timer.lsb


def predicted_times(species: Sequence[str], p: float, length: float) -> FloatArray:
    """Nominal flight times of species at momentum ``p`` (MeV) over ``length`` (mm), ns."""
    return np.array([float(flight_time(mass(name), p, length)) for name in species])


def _distance(times: FloatArray, predicted: FloatArray, modulo: float | None) -> FloatArray:
    difference = times[:, None] - predicted[None, :]
    if modulo is not None:
        difference = difference - modulo * np.rint(difference / modulo)
    return np.asarray(np.abs(difference), dtype=np.float64)


def identify_species(
    times: npt.ArrayLike,
    species: Sequence[str],
    p: float,
    length: float,
    *,
    modulo: float | None = None,
) -> IntArray:
    """Species by coarse TOF: the hypothesis with the nearest nominal flight time.

    Parameters
    ----------
    times : array_like of float, shape (n,)
        Coarse TOF, ns.
    species : sequence of str
        Candidate species (two or more).
    p : float
        Spectrometer momentum, MeV.
    length : float
        Flight path, mm.
    modulo : float or None
        Compare modulo this period (e.g. :data:`BUNCH_PERIOD` when only the bunch clock is
        known); ``None`` compares absolute times.

    Returns
    -------
    ndarray of int64, shape (n,)
        Index into ``species``.
    """
    if len(species) < 2:
        msg = f"species={list(species)!r} must list at least two candidates"
        raise FirmwareValueError(msg)
    values = np.asarray(times, dtype=np.float64).ravel()
    return np.asarray(
        np.argmin(_distance(values, predicted_times(species, p, length), modulo), axis=1),
        dtype=np.int64,
    )


def separation_gap(
    light: str, heavy: str, p: float, length: float, *, modulo: float | None = None
) -> float:
    """Gap between the nominal coarse TOF of two species, ns (modulo a period if given)."""
    predicted = predicted_times([light, heavy], p, length)
    return float(_distance(predicted[:1], predicted[1:], modulo)[0, 0])


def single_event_reliability(sigma: float, period: float = RF_PERIOD) -> float:
    """Probability that one event's own coarse time picks the right RF cycle.

    ``erf(period / (2 sqrt(2) sigma))``: the cycle is right while the error of the coarse time
    relative to the phase time stays within half a period.

    Parameters
    ----------
    sigma : float
        RMS of coarse time minus phase time, ns (> 0).
    period : float
        RF period, ns.
    """
    check(sigma, "sigma", quantity("time", 0.0, low_open=True, unit="ns"), error=FirmwareValueError)
    return math.erf(period / (2.0 * math.sqrt(2.0) * sigma))


@dataclass(frozen=True)
class CycleStudy:
    """RF-cycle resolution for one species in a simulated run.

    Attributes
    ----------
    species : str
        Species name.
    true_cycles : ndarray of int64, shape (n,)
        The cycle ``N`` for which ``(N + phase) T0`` is nearest the true flight time.
    single_cycles : ndarray of int64, shape (n,)
        ``N`` from each event's own coarse TOF.
    mean_cycles : ndarray of int64, shape (n,)
        ``N`` from the species' mean coarse TOF.
    coarse_sigma : float
        RMS of coarse TOF minus true flight time, ns.
    expected_reliability : float
        :func:`single_event_reliability` for the RMS of coarse minus phase time.
    """

    species: str
    true_cycles: IntArray
    single_cycles: IntArray
    mean_cycles: IntArray
    coarse_sigma: float
    expected_reliability: float

    @property
    def single_reliability(self) -> float:
        """Fraction of events whose own coarse TOF gives the right cycle."""
        return float(np.mean(self.single_cycles == self.true_cycles))

    @property
    def mean_reliability(self) -> float:
        """Fraction of events given the right cycle by the mean coarse TOF."""
        return float(np.mean(self.mean_cycles == self.true_cycles))


def cycle_study(
    timer: CoarseTimer,
    species: str,
    *,
    p: float,
    n_events: int,
    rng: np.random.Generator,
    length: float = SPEKC_LENGTH,
    sigma_p: float = 0.1 * MeV,
    sigma_length: float = 1.0 * cm,
    phase_sigma: float = 10.0 * ps,
    n_bunches: int = 1 << 20,
) -> CycleStudy:
    """Simulate a SpekC run of one species and resolve the RF cycle of every event.

    Momentum and path spread as in the paper (Gaussian ``sigma_p``, ``sigma_length``); the
    RFPMT phase carries a Gaussian error ``phase_sigma``; events come from random bunches.

    Parameters
    ----------
    timer : CoarseTimer
        The coarse timing.
    species : str
        Species name.
    p : float
        Central momentum, MeV.
    n_events : int
        Number of events (>= 2).
    rng : numpy.random.Generator
        Source of the event spreads, bunches and errors.
    length : float
        Central flight path, mm.
    sigma_p, sigma_length : float
        RMS momentum (MeV) and path (mm) spread.
    phase_sigma : float
        RMS error of the RFPMT phase time, ns.
    n_bunches : int
        Bunches the events are drawn from.

    Returns
    -------
    CycleStudy
        True, single-event and mean-coarse cycle numbers.
    """
    check(n_events, "n_events", integer(2, 1 << 40), error=FirmwareValueError)
    momenta = rng.normal(p, sigma_p, n_events)
    paths = rng.normal(length, sigma_length, n_events)
    true_time = np.asarray(flight_time(mass(species), momenta, paths), dtype=np.float64)
    _, phase = split_time(true_time + rng.normal(0.0, phase_sigma, n_events), RF_PERIOD)
    true_cycles = np.rint(true_time / RF_PERIOD - phase).astype(np.int64)
    bunches = rng.integers(0, n_bunches, n_events)
    coarse = stamps_to_time(timer, coarse_tof(timer, true_time, bunches, rng))
    single = np.asarray(resolve_cycles(phase, RF_PERIOD, coarse), dtype=np.int64)
    mean = np.asarray(resolve_cycles(phase, RF_PERIOD, float(np.mean(coarse))), dtype=np.int64)
    coarse_sigma = float(np.std(coarse - true_time))
    return CycleStudy(
        species=species,
        true_cycles=true_cycles,
        single_cycles=single,
        mean_cycles=mean,
        coarse_sigma=coarse_sigma,
        expected_reliability=single_event_reliability(
            math.hypot(coarse_sigma, phase_sigma), RF_PERIOD
        ),
    )
