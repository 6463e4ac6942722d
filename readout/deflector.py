r"""Circular-sweep RF deflector: photoelectron time to a point on the detector plane.

A photoelectron passing the deflector at time :math:`t` lands at

.. math:: x = x_0 + a_x\cos(2\pi f t + \varphi_0) + \xi_x, \qquad
          y = y_0 + a_y\sin(2\pi f t + \varphi_0 + \delta) + \xi_y,

with the RF frequency :math:`f` (default 612.25 MHz), centre offset :math:`(x_0, y_0)`,
amplitudes :math:`a_x, a_y` (unequal for a real helical deflector), x/y phase error
:math:`\delta` and a Gaussian spot :math:`\xi \sim N(0, \sigma_{spot})` per axis. The sweep
geometry is a :class:`rfpmt.calib.circle.SweepEllipse`, so the inverse is
:func:`rfpmt.calib.circle.phase_from_xy` with ``phase_ref = phase0 / 2 pi``, giving
:math:`\Phi = f t \bmod 1`.

Time resolution of the deflector (paper): :math:`\Delta\tau_d = D/v` with the scanning speed
:math:`v = 2\pi R/T = 2\pi R f` and :math:`D` the spot size convolved with the position
resolution of the detector (sigma in, sigma out; FWHM in, FWHM out).

Units: hepunits (mm, ns, 1/ns, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from hepunits import mm

from rfpmt.calib.circle import SweepEllipse, xy_from_phase
from rfpmt.calib.cycles import DEFAULT_RF_FREQUENCY
from rfpmt.core.typing import FloatArray
from rfpmt.core.validation import check, number, quantity
from rfpmt.readout.errors import ReadoutValueError

__all__ = [
    "DeflectedHits",
    "Deflector",
    "deflect",
    "scanning_speed",
    "time_resolution",
]


_FREQUENCY = quantity("frequency", 0.0, low_open=True, unit="MHz")
_RADIUS = quantity("length", 0.0, low_open=True, unit="mm")
_SIZE = quantity("length", 0.0, unit="mm")
"""Rules of the deflector's parameters."""


def _default_ellipse() -> SweepEllipse:
    return SweepEllipse(0.0, 0.0, 10.0 * mm, 10.0 * mm, 0.0)


@dataclass(frozen=True)
class Deflector:
    """RF deflector and the sweep it draws on the detector.

    Attributes
    ----------
    frequency : float
        RF frequency, 1/ns (default 612.25 MHz).
    ellipse : SweepEllipse
        Sweep geometry (default a 10 mm circle about the origin).
    phase0 : float
        Sweep angle at t = 0, rad.
    spot_sigma : float
        Gaussian sigma of the photoelectron spot per axis on the detector, mm (>= 0).
    """

    frequency: float = DEFAULT_RF_FREQUENCY
    ellipse: SweepEllipse = field(default_factory=_default_ellipse)
    phase0: float = 0.0
    spot_sigma: float = 0.05 * mm

    def __post_init__(self) -> None:
        check(self.frequency, "frequency", _FREQUENCY, error=ReadoutValueError)
        check(self.phase0, "phase0", number(), error=ReadoutValueError)
        check(self.spot_sigma, "spot_sigma", _SIZE, error=ReadoutValueError)

    @property
    def period(self) -> float:
        """RF period, ns."""
        return 1.0 / self.frequency

    @property
    def phase_ref(self) -> float:
        """The ``phase_ref`` for :func:`rfpmt.calib.circle.phase_from_xy`, periods."""
        return self.phase0 / (2.0 * math.pi)


@dataclass(frozen=True)
class DeflectedHits:
    """Photoelectrons on the detector plane with their true times.

    Attributes
    ----------
    x, y : ndarray of float64, shape (n,)
        Positions, mm.
    t : ndarray of float64, shape (n,)
        True times at the deflector, ns.
    """

    x: FloatArray
    y: FloatArray
    t: FloatArray


def deflect(
    times: npt.ArrayLike,
    deflector: Deflector | None = None,
    rng: np.random.Generator | int | None = None,
) -> DeflectedHits:
    """Map photoelectron times to positions on the detector plane.

    Parameters
    ----------
    times : array_like, shape (n,)
        Times at the deflector, ns (float64; absolute times are fine).
    deflector : Deflector or None
        Deflector parameters (default :class:`Deflector`).
    rng : numpy.random.Generator or int or None
        Random source for the spot smearing (unused if ``spot_sigma`` is 0).

    Returns
    -------
    DeflectedHits
        Positions (mm) and the input times.

    Raises
    ------
    ReadoutValueError
        If a time is not finite.

    Examples
    --------
    A quarter of an RF period moves the spot a quarter of the way round the 10 mm circle:

    >>> device = Deflector(spot_sigma=0.0)
    >>> hits = deflect([0.0, device.period / 4, device.period / 2], device)
    >>> hits.x.round(6).tolist(), hits.y.round(6).tolist()
    ([10.0, 0.0, -10.0], [0.0, 10.0, 0.0])
    """
    device = Deflector() if deflector is None else deflector
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(t)):
        msg = "times must be finite (ns)"
        raise ReadoutValueError(msg)
    # phase from the fractional number of periods: exact for large absolute times
    cycles = t * device.frequency
    x, y = xy_from_phase(cycles - np.floor(cycles), device.ellipse, device.phase_ref)
    if device.spot_sigma > 0.0:
        generator = np.random.default_rng(rng)
        x = x + generator.normal(0.0, device.spot_sigma, t.size)
        y = y + generator.normal(0.0, device.spot_sigma, t.size)
    return DeflectedHits(x=x, y=y, t=t.copy())


def scanning_speed(radius: float, frequency: float = DEFAULT_RF_FREQUENCY) -> float:
    """Spot speed on the circle :math:`v = 2\\pi R f`, mm/ns.

    Parameters
    ----------
    radius : float
        Circle radius, mm (> 0).
    frequency : float
        RF frequency, 1/ns (> 0).
    """
    check(radius, "radius", _RADIUS, error=ReadoutValueError)
    check(frequency, "frequency", _FREQUENCY, error=ReadoutValueError)
    return 2.0 * math.pi * radius * frequency


def time_resolution(
    spot_size: float,
    radius: float,
    frequency: float = DEFAULT_RF_FREQUENCY,
    position_resolution: float = 0.0,
) -> float:
    """Deflector time resolution :math:`\\Delta\\tau_d = D / v`, ns.

    Parameters
    ----------
    spot_size : float
        Spot size on the detector, mm (>= 0; sigma or FWHM, the result is the same measure).
    radius : float
        Circle radius, mm.
    frequency : float
        RF frequency, 1/ns.
    position_resolution : float
        Detector position resolution in the same measure, mm; added in quadrature
        (the convolution of two Gaussians).

    Returns
    -------
    float
        Time resolution, ns.
    """
    check(spot_size, "spot_size", _SIZE, error=ReadoutValueError)
    check(position_resolution, "position_resolution", _SIZE, error=ReadoutValueError)
    return math.hypot(spot_size, position_resolution) / scanning_speed(radius, frequency)
