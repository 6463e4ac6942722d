r"""Delay-line anode around the ring: propagation to both ends, time difference and time sum.

Forward model
-------------
The line runs once around the ring, from end 0 just after the cut at ``contact_angle`` to
end 1 just before it (length :math:`L = 2\pi R`, measured along the ring). The charge landing at
distance :math:`d_0 = uL` from end 0 splits in half; each half travels at speed :math:`v` to its
end, arriving after :math:`d/v`, attenuated by :math:`e^{-d/\lambda}` and broadened by
dispersion into a Gaussian of variance :math:`\sigma_d^2 = \kappa d` (ns², a diffusion-like
spread; the MCP pulse width is added by the waveform synthesis).

Reconstruction
--------------
With :math:`t_0, t_1` the pulse times at the two ends,
:math:`x = v(t_0 - t_1)/2 = (u - \tfrac12)L` is the position from the middle of the line.
The *time sum* :math:`t_0 + t_1 - 2t_{ref} = L/v` (plus twice the common electronics delay)
does not depend on the position: pulses from two different hits (pile-up) or a missing pulse
violate it, which :func:`time_sum_ok` tests.

Units: hepunits (mm, ns); angles in rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hepunits import c_light, mm, ns
from scipy import special

from rfpmt.core.typing import BoolArray, FloatArray
from rfpmt.core.validation import check, number, quantity
from rfpmt.readout.errors import ReadoutValueError

__all__ = [
    "DelayLineRing",
    "reconstruct_angle",
    "reconstruct_position",
    "time_sum",
    "time_sum_ok",
]

_TWO_PI = 2.0 * math.pi


_RADIUS = quantity("length", 0.1 * mm, 1000 * mm, unit="mm")
_VELOCITY = quantity("velocity", 0.01 * mm / ns, c_light, high_open=True, unit="mm/ns")
"""Below c; 0.7-1.4 mm/ns is typical."""
_ATTENUATION = quantity("length", 0.0, low_open=True, unit="mm")
_TOLERANCE = quantity("time", 0.0, low_open=True, unit="ns")


@dataclass(frozen=True)
class DelayLineRing:
    """A delay line once around the ring (see the module notes).

    Parameters
    ----------
    radius : float
        Ring radius in mm.
    velocity : float
        Signal speed along the ring in mm/ns (typically 0.7-1.4 mm/ns; must be below c).
    attenuation_length : float
        :math:`\\lambda` in mm.
    dispersion : float
        :math:`\\kappa` in ns²/mm: pulse variance added per mm travelled.
    contact_angle : float
        Angle of the cut between the two ends, rad.
    """

    radius: float = 10 * mm
    velocity: float = 1.0 * mm / ns
    attenuation_length: float = 1000 * mm
    dispersion: float = 1e-3 * ns**2 / mm
    contact_angle: float = 0.0

    n_channels = 2
    kind = "delay-line"

    def __post_init__(self) -> None:
        check(self.radius, "radius", _RADIUS, error=ReadoutValueError)
        check(self.velocity, "velocity", _VELOCITY, error=ReadoutValueError)
        check(self.attenuation_length, "attenuation_length", _ATTENUATION, error=ReadoutValueError)
        check(self.dispersion, "dispersion", number(0.0), error=ReadoutValueError)  # ns^2/mm
        check(self.contact_angle, "contact_angle", number(), error=ReadoutValueError)

    @property
    def line_length(self) -> float:
        """Length of the line, :math:`2\\pi R` (mm)."""
        return _TWO_PI * self.radius

    @property
    def line_delay(self) -> float:
        """Propagation time over the whole line, :math:`L/v` (ns): the expected time sum."""
        return self.line_length / self.velocity

    @property
    def delay_per_u(self) -> float:
        """Propagation delay per unit line position ``u``, :math:`L/v` (ns)."""
        return self.line_delay

    @property
    def response_window(self) -> tuple[float, float]:
        """Times (ns) around the arrival that hold the dispersed pulse (+-6 sigma at the far end)."""
        half = 6.0 * math.sqrt(self.dispersion * self.line_length)
        return -half, half

    def segment(self, theta: npt.ArrayLike) -> tuple[FloatArray, BoolArray]:
        """Line position ``u`` (from end 0) of hits at ring angles ``theta``; never swapped."""
        phi = np.mod(np.asarray(theta, dtype=np.float64) - self.contact_angle, _TWO_PI)
        return phi / _TWO_PI, np.zeros(phi.shape, dtype=bool)

    def end_delays(self, theta: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Propagation times (ns) from hits at ``theta`` to end 0 and end 1."""
        u, _ = self.segment(theta)
        return u * self.line_delay, (1.0 - u) * self.line_delay

    def end_charge_bins(self, u: npt.ArrayLike, edges: npt.ArrayLike) -> FloatArray:
        """Charge per unit injected charge at end 0 in time bins after the propagation delay.

        The pulse is centred at the first bin edge (the delay :math:`uL/v` is applied by the
        caller through :attr:`delay_per_u`), so the bins must start at 4 sigma before 0 or earlier to
        hold the whole pulse.

        Parameters
        ----------
        u : array_like, shape (n_u,)
            Line positions in [0, 1].
        edges : array_like, shape (n_t + 1,)
            Bin edges in ns relative to the arrival time.

        Returns
        -------
        ndarray, shape (n_u, n_t)
            Charge of each bin: :math:`\\tfrac12 e^{-d/\\lambda}` times the Gaussian fraction.
        """
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        if uu.size and (np.min(uu) < 0 or np.max(uu) > 1):
            msg = f"u must lie in [0, 1]; got range [{np.min(uu)}, {np.max(uu)}]"
            raise ReadoutValueError(msg)
        t = np.asarray(edges, dtype=np.float64)
        distance = uu * self.line_length
        sigma = np.sqrt(self.dispersion * distance)[:, None]
        amplitude = 0.5 * np.exp(-distance / self.attenuation_length)[:, None]
        narrow = sigma < 1e-6 * ns
        spread = np.where(narrow, 1.0, sigma)
        cdf = np.where(
            narrow,
            (t[None, :] >= 0).astype(np.float64),
            0.5 * (1.0 + special.erf(t[None, :] / (math.sqrt(2.0) * spread))),
        )
        return amplitude * np.diff(cdf, axis=1)


def reconstruct_position(t0: npt.ArrayLike, t1: npt.ArrayLike, line: DelayLineRing) -> FloatArray:
    """Position from the middle of the line, :math:`x = v(t_0 - t_1)/2` (mm)."""
    return line.velocity * (np.asarray(t0, dtype=np.float64) - np.asarray(t1, dtype=np.float64)) / 2


def reconstruct_angle(t0: npt.ArrayLike, t1: npt.ArrayLike, line: DelayLineRing) -> FloatArray:
    """Ring angle in [0, 2π) from the pulse times at the two ends (ns).

    Examples
    --------
    >>> import numpy as np
    >>> line = DelayLineRing()  # 10 mm ring, 1 mm/ns: 62.8 ns end to end
    >>> t0, t1 = line.end_delays(np.radians([90.0, 270.0]))
    >>> np.degrees(reconstruct_angle(t0, t1, line)).round(9).tolist()
    [90.0, 270.0]
    """
    u = 0.5 + reconstruct_position(t0, t1, line) / line.line_length
    return np.mod(line.contact_angle + _TWO_PI * u, _TWO_PI)


def time_sum(t0: npt.ArrayLike, t1: npt.ArrayLike, t_ref: npt.ArrayLike) -> FloatArray:
    """Time sum :math:`t_0 + t_1 - 2 t_{ref}` (ns)."""
    return (
        np.asarray(t0, dtype=np.float64)
        + np.asarray(t1, dtype=np.float64)
        - 2.0 * np.asarray(t_ref, dtype=np.float64)
    )


def time_sum_ok(
    t0: npt.ArrayLike,
    t1: npt.ArrayLike,
    t_ref: npt.ArrayLike,
    line: DelayLineRing,
    tolerance: float,
    offset: float = 0.0,
) -> BoolArray:
    """Accept pulse pairs whose time sum is :math:`L/v` + ``offset`` within ``tolerance``.

    Parameters
    ----------
    t0, t1 : array_like
        Pulse times at ends 0 and 1 (ns); a missing pulse is NaN and is rejected.
    t_ref : array_like
        Reference (MCP) time of the hit (ns).
    line : DelayLineRing
        Gives :math:`L/v`.
    tolerance : float
        Accepted deviation in ns, > 0.
    offset : float
        Twice the common electronics delay (e.g. twice the shaper peak time), ns.

    Returns
    -------
    ndarray of bool
    """
    check(tolerance, "tolerance", _TOLERANCE, error=ReadoutValueError)
    deviation = time_sum(t0, t1, t_ref) - line.line_delay - offset
    with np.errstate(invalid="ignore"):
        return np.asarray(np.abs(deviation) <= tolerance)
