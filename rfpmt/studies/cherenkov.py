"""The paper's detector study: Cherenkov radiator + RFPMT time response for one species.

Photons from :func:`rfpmt.readout.radiator.simulate_photons` are converted by
:func:`rfpmt.readout.phototube.detect` (QE, transit-time spread, delay) and averaged per event
over a fixed number of photoelectrons (the paper: 20) or a Poisson number with the mean
expected from the Frank-Tamm yield, the escape fraction and the QE.

Units: hepunits (ns, mm, MeV, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from hepunits import MeV, ps

from rfpmt.core.typing import FloatArray
from rfpmt.core.validation import check, integer
from rfpmt.readout.errors import ReadoutValueError, TrappedLightError
from rfpmt.readout.phototube import Phototube, detect, photoelectron_counts
from rfpmt.readout.radiator import (
    DEFAULT_RADIATOR,
    Radiator,
    beta,
    cherenkov_angle,
    escape_fraction,
    photon_time_window,
    photon_yield,
    radiator_delay,
    simulate_photons,
    threshold_momentum,
)

KEEP_SAMPLES = 200_000
"""At most this many single-photon and single-photoelectron times are kept for histograms."""


def fwhm(samples: npt.ArrayLike) -> float:
    """Full width at half maximum of a sample's distribution.

    Histogram with bins of a tenth of the robust sigma (IQR / 1.349); the maximum is the
    vertex of a parabola fitted to the bins within half a sigma of the mode, and each
    half-maximum crossing the root of a straight line fitted to the seven bins around it, so
    that bin noise averages out. For a Gaussian of 20 000 entries the bias is +0.6 % and the
    scatter 1.6 % (1.0 % at 50 000); flat-topped distributions work too.

    Parameters
    ----------
    samples : array_like
        Values (at least 100, finite).

    Returns
    -------
    float
        FWHM in the unit of the samples.
    """
    values = np.asarray(samples, dtype=np.float64).reshape(-1)
    if values.size < 100 or not np.all(np.isfinite(values)):
        msg = f"fwhm needs >= 100 finite samples; got {values.size}"
        raise ReadoutValueError(msg)
    q25, q75 = np.percentile(values, [25.0, 75.0])
    width = (q75 - q25) / 1.349 / 10.0
    if width <= 0.0:
        msg = "fwhm: the samples have no spread"
        raise ReadoutValueError(msg)
    lo, hi = float(values.min()) - 10.0 * width, float(values.max()) + 10.0 * width
    counts, edges = np.histogram(values, bins=max(int((hi - lo) / width), 30), range=(lo, hi))
    centres = 0.5 * (edges[1:] + edges[:-1])
    smooth = np.convolve(counts, np.ones(5) / 5.0, mode="same")
    mode = int(np.argmax(smooth))
    near = slice(max(mode - 5, 0), mode + 6)
    coef = np.polynomial.Polynomial.fit(centres[near], counts[near], 2).convert().coef
    curved = coef.size == 3 and coef[2] < 0.0
    peak = float(coef[0] - coef[1] ** 2 / (4.0 * coef[2])) if curved else float(smooth[mode])
    half = 0.5 * peak

    def crossing(step: int) -> float:
        index = mode
        while smooth[index] >= half:
            index += step
        window = slice(max(index - 3, 0), index + 4)
        line = np.polynomial.Polynomial.fit(centres[window], counts[window], 1).convert()
        if line.coef.size < 2 or line.coef[1] == 0.0:
            return float(centres[index])
        return float((half - line.coef[0]) / line.coef[1])

    return crossing(1) - crossing(-1)


@dataclass(frozen=True)
class SpeciesStudy:
    """Time response of the Cherenkov detector for one species.

    Attributes
    ----------
    species : str or float
        Species name or mass in MeV.
    p : float
        Momentum, MeV.
    beta : float
        Velocity / c.
    theta_c : float
        Cherenkov angle at the nominal (largest in-band) index, rad.
    threshold_p : float
        Threshold momentum at that index, MeV.
    window : tuple of float
        Photon arrival window at the exit face for straight paths at the nominal index, ns
        (over the index spread if only its tail escapes).
    photon_yield : float
        Photons emitted per particle in the band.
    escape_fraction : float
        Fraction of them leaving through the window.
    delay : float
        Mean radiator delay, ns (:func:`rfpmt.readout.radiator.radiator_delay`).
    photon_times : ndarray
        Single-photon arrival times at the exit face, ns (at most :data:`KEEP_SAMPLES`).
    pe_times : ndarray
        Single-photoelectron times after the tube, ns (at most :data:`KEEP_SAMPLES`).
    mean_times : ndarray, shape (n_events,)
        Per-event mean of the photoelectron times, ns.
    n_pe : int or None
        Photoelectrons per event (None: Poisson).
    mean_pe : float
        Mean photoelectrons per event actually used.
    """

    species: str | float
    p: float
    beta: float
    theta_c: float
    threshold_p: float
    window: tuple[float, float]
    photon_yield: float
    escape_fraction: float
    delay: float
    photon_times: FloatArray
    pe_times: FloatArray
    mean_times: FloatArray
    n_pe: int | None
    mean_pe: float

    @property
    def photon_rms(self) -> float:
        """Standard deviation of single-photon times, ns."""
        return float(np.std(self.photon_times))

    @property
    def pe_rms(self) -> float:
        """Standard deviation of single-photoelectron times, ns."""
        return float(np.std(self.pe_times))

    @property
    def mean_rms(self) -> float:
        """Standard deviation of the per-event mean time, ns."""
        return float(np.std(self.mean_times))

    @property
    def mean_fwhm(self) -> float:
        """FWHM of the per-event mean time, ns."""
        return fwhm(self.mean_times)

    def to_dict(self) -> dict[str, Any]:
        """The study's numbers as a plain dictionary with units in the keys (no samples)."""
        return {
            "beta": self.beta,
            "theta_c_deg": math.degrees(self.theta_c),
            "threshold_p_MeV": self.threshold_p / MeV,
            "window_ps": [self.window[0] / ps, self.window[1] / ps],
            "photon_yield": self.photon_yield,
            "escape_fraction": self.escape_fraction,
            "photon_rms_ps": self.photon_rms / ps,
            "pe_rms_ps": self.pe_rms / ps,
            "mean_pe": self.mean_pe,
            "mean_rms_ps": self.mean_rms / ps,
            "mean_fwhm_ps": self.mean_fwhm / ps,
            "delay_ps": self.delay / ps,
        }


def study_species(
    species: str | float,
    p: float,
    radiator: Radiator = DEFAULT_RADIATOR,
    tube: Phototube | None = None,
    n_pe: int | None = 20,
    n_events: int = 50_000,
    rng: np.random.Generator | int | None = None,
) -> SpeciesStudy:
    """Simulate the detector response of one species (the paper's study by default).

    Parameters
    ----------
    species : str or float
        Species name or mass in MeV.
    p : float
        Momentum, MeV.
    radiator : Radiator
        Radiator (default 2 mm PbF2, normal incidence).
    tube : Phototube or None
        Phototube (default: flat 25 % QE, 10 ps TTS, no delay).
    n_pe : int or None
        Photoelectrons per event (>= 1), or None for a Poisson number with mean
        yield x escape fraction x QE (events with none are dropped).
    n_events : int
        Events (>= 100).
    rng : numpy.random.Generator or int or None
        Random source.

    Returns
    -------
    SpeciesStudy

    Raises
    ------
    BelowThresholdError
        Below the Cherenkov threshold.
    TrappedLightError
        If no light leaves the radiator.
    ReadoutValueError
        For ``n_pe < 1``, ``n_events < 100`` or a tube that converts no photon of the band.

    Examples
    --------
    133 MeV/c pions in 2 mm PbF2 (n = 1.82): beta = 133 / sqrt(133² + 139.57²) = 0.6899,
    cos(theta_c) = 1 / (1.82 beta), and the mean delay at normal incidence
    d (1/beta + n² beta) / 2c = 12.46 ps.

    >>> import math
    >>> from hepunits import MeV, ps
    >>> study = study_species("pi", 133 * MeV, n_events=1000, rng=1)
    >>> round(study.beta, 4), round(math.degrees(study.theta_c), 1), round(study.delay / ps, 2)
    (0.6899, 37.2, 12.46)
    >>> round(study.mean_rms / ps, 1)  # of the mean of 20 photoelectrons
    2.2
    """
    if n_pe is not None:
        check(n_pe, "n_pe", integer(1), error=ReadoutValueError)
    check(n_events, "n_events", integer(100), error=ReadoutValueError)
    phototube = Phototube() if tube is None else tube
    generator = np.random.default_rng(rng)
    b = float(beta(species, p))
    n_max = radiator.material.max_index(radiator.band)
    theta_c = float(cherenkov_angle(b, n_max))
    escaped = escape_fraction(species, p, radiator)
    try:
        window = photon_time_window(species, p, radiator)
    except TrappedLightError:  # only the tail of the index spread escapes
        window = photon_time_window(species, p, radiator, include_spread=True)
    n_photons_yield = photon_yield(species, p, radiator)
    # photoelectrons: estimate the conversion per emitted photon from a first batch
    probe = simulate_photons(species, p, 20_000, radiator, generator)
    probe_pe = detect(probe.times, probe.wavelengths, phototube, generator)
    per_photon = probe_pe.times.size / probe.n_emitted
    if per_photon == 0.0:
        msg = "no photoelectron in 20000 photons: check the QE table against the band"
        raise ReadoutValueError(msg)
    if n_pe is None:
        counts = photoelectron_counts(n_photons_yield * per_photon, n_events, generator)
        counts = counts[counts > 0]
    else:
        counts = np.full(n_events, n_pe, dtype=np.int64)
    needed = int(np.sum(counts))
    photons: list[FloatArray] = [probe.times]
    electrons: list[FloatArray] = [probe_pe.times]
    have = probe_pe.times.size
    while have < needed:
        batch = math.ceil(1.05 * (needed - have) / per_photon) + 1000
        sample = simulate_photons(species, p, batch, radiator, generator)
        converted = detect(sample.times, sample.wavelengths, phototube, generator)
        photons.append(sample.times)
        electrons.append(converted.times)
        have += converted.times.size
    pe_times = np.concatenate(electrons)[:needed]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    mean_times = np.add.reduceat(pe_times, starts) / counts
    return SpeciesStudy(
        species=species,
        p=p,
        beta=b,
        theta_c=theta_c,
        threshold_p=threshold_momentum(species, n_max),
        window=window,
        photon_yield=n_photons_yield,
        escape_fraction=escaped,
        delay=float(radiator_delay(species, p, radiator)),
        photon_times=np.concatenate(photons)[:KEEP_SAMPLES],
        pe_times=pe_times[:KEEP_SAMPLES].copy(),
        mean_times=mean_times,
        n_pe=n_pe,
        mean_pe=float(np.mean(counts)),
    )
