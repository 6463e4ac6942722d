r"""Dual-MCP chevron: gain, pulse-height spectrum, timing, charge cloud and rate-dependent sag.

Pulse-height spectrum
    The charge of one photoelectron is :math:`G\,e` with :math:`G` drawn from a Pólya (gamma)
    distribution of mean :math:`\bar G` and shape :math:`k`,
    :math:`p(g) \propto g^{k-1} e^{-k g/\bar G}`. :math:`k = 1` is the exponential spectrum of a
    single plate; a saturated chevron is peaked, e.g. :math:`k \approx 45` for 35 % FWHM
    (:func:`polya_shape_for_fwhm`).

Timing
    The avalanche leaves the back plate a transit time :math:`t_{tr}` after the photoelectron
    arrives, with a Gaussian jitter; the anode current pulse is a Gaussian of the given FWHM
    (about 200 ps).

Charge cloud
    A Gaussian of rms :math:`\sigma_c` (0.4-1 mm) at the anode around the hit position.

Gain sag with local rate
    Each pore delivers charge from the charge stored on its wall, which recharges through the
    plate resistance with time constant :math:`\tau_r`. The anode area is divided into square
    cells of side ``sag_cell``; each cell stores
    :math:`Q_c = J_{max}\,\tau_r\,A_{cell}` (:math:`J_{max}` is the output current density the
    plate sustains, a small fraction of its strip current). A cell keeps a depletion
    :math:`d \in [0, 1]`: a hit of nominal charge :math:`q` delivers :math:`q(1 - d)` and raises
    :math:`d` by :math:`q(1-d)/Q_c` (capped at 1); between hits :math:`d` decays as
    :math:`e^{-\Delta t/\tau_r}`. Hits are processed one by one in time order
    (:class:`RateSag`). For a periodic source of period :math:`\Delta` on one cell with
    :math:`a = q/Q_c` and :math:`E = e^{-\Delta/\tau_r}` the depletion seen by a hit converges
    to :math:`d^* = aE/(1 - E + aE)` (:func:`periodic_sag_depletion`).

Units: hepunits (mm, ns, charges in e).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from hepunits import ampere, mm, ms, ns, ps
from scipy import optimize

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import FloatArray
from rfpmt.core.validation import check, number, quantity
from rfpmt.readout.errors import ReadoutValueError

__all__ = [
    "FWHM_PER_SIGMA",
    "MCPChevron",
    "RateSag",
    "periodic_sag_depletion",
    "polya_fwhm",
    "polya_shape_for_fwhm",
    "single_electron_peak_current",
]

_CURRENT_DENSITY = quantity(
    "current density", 1e-18 * ampere / mm**2, 1.0 * ampere / mm**2, unit="nA/mm^2"
)

FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


def polya_fwhm(shape: float) -> float:
    """Relative FWHM (FWHM / mean) of a Pólya (gamma) distribution of shape ``shape``.

    For ``shape <= 1`` the density is largest at zero and the FWHM is measured from zero:
    ``ln 2`` for the exponential (``shape == 1``).
    """
    if not (math.isfinite(shape) and shape > 0):
        msg = f"shape={shape!r} must be finite and > 0"
        raise ReadoutValueError(msg)
    if shape <= 1.0:
        # density k^k x^{k-1} e^{-kx}/Gamma(k): decreasing from 0; for k < 1 it diverges at 0.
        if shape < 1.0:
            msg = f"shape={shape!r} < 1 has an unbounded density at 0: no FWHM"
            raise ReadoutValueError(msg)
        return math.log(2.0)
    mode = (shape - 1.0) / shape

    def log_ratio(x: float) -> float:
        return (shape - 1.0) * math.log(x / mode) - shape * (x - mode) + math.log(2.0)

    # close to shape 1 the rising edge is steeper than any float: the half maximum is at 0
    low = optimize.brentq(log_ratio, 1e-300, mode) if log_ratio(1e-300) < 0 else 0.0
    high_bound = mode + 1.0
    while log_ratio(high_bound) > 0:
        high_bound *= 2.0
    high = optimize.brentq(log_ratio, mode, high_bound)
    return float(high - low)


def polya_shape_for_fwhm(fwhm: float) -> float:
    """Pólya shape :math:`k` whose relative FWHM is ``fwhm`` (0.01 to 0.69)."""
    if not (0.01 <= fwhm < math.log(2.0)):
        msg = f"fwhm={fwhm!r} is out of range; valid: 0.01 to ln 2 = 0.693 (exponential)"
        raise ReadoutValueError(msg)
    return float(optimize.brentq(lambda k: polya_fwhm(k) - fwhm, 1.0 + 1e-9, 1e6))


@dataclass(frozen=True)
class MCPChevron:
    """Parameters of a dual-MCP chevron (see the module notes).

    Parameters
    ----------
    mean_gain : float
        :math:`\\bar G`, electrons per photoelectron, 1e3 to 1e8 (1e6-1e7 for a chevron).
    shape : float
        Pólya shape :math:`k` (1: exponential single plate; default: 35 % FWHM).
    transit_time : float
        Mean transit time in ns.
    transit_jitter : float
        Rms transit-time jitter in ns.
    pulse_fwhm : float
        FWHM of the Gaussian anode current pulse in ns.
    cloud_sigma : float
        Rms of the Gaussian charge cloud at the anode in mm (0.05 to 5 mm).
    recharge_time : float
        Pore recharge time constant :math:`\\tau_r` in ns.
    max_current_density : float
        :math:`J_{max}`, sustainable output current per mm² (hepunits current/mm²).
    sag_cell : float
        Side of the square cells of the sag model in mm.
    """

    mean_gain: float = 5e6
    shape: float = field(default_factory=lambda: polya_shape_for_fwhm(0.35))
    transit_time: float = 0.5 * ns
    transit_jitter: float = 25 * ps
    pulse_fwhm: float = 200 * ps
    cloud_sigma: float = 0.6 * mm
    recharge_time: float = 1 * ms
    max_current_density: float = 10e-9 * ampere / mm**2
    sag_cell: float = 1 * mm

    def __post_init__(self) -> None:
        rules = {
            "mean_gain": (self.mean_gain, number(1e3, 1e8)),
            "shape": (self.shape, number(1.0, 1e6)),
            "transit_time": (self.transit_time, quantity("time", 0.0, 100 * ns, unit="ns")),
            "transit_jitter": (self.transit_jitter, quantity("time", 0.0, 10 * ns, unit="ps")),
            "pulse_fwhm": (self.pulse_fwhm, quantity("time", 10 * ps, 100 * ns, unit="ps")),
            "cloud_sigma": (self.cloud_sigma, quantity("length", 0.05 * mm, 5 * mm, unit="mm")),
            "recharge_time": (self.recharge_time, quantity("time", 1 * ns, 1e10 * ns, unit="ns")),
            "max_current_density": (self.max_current_density, _CURRENT_DENSITY),
            "sag_cell": (self.sag_cell, quantity("length", 0.01 * mm, 100 * mm, unit="mm")),
        }
        for name, (value, rule) in rules.items():
            check(value, name, rule, error=ReadoutValueError)

    @property
    def pulse_sigma(self) -> float:
        """Rms width of the anode current pulse in ns."""
        return self.pulse_fwhm / FWHM_PER_SIGMA

    @property
    def cell_capacity(self) -> float:
        """Charge :math:`Q_c = J_{max}\\tau_r A_{cell}` stored in one sag cell (e)."""
        return self.max_current_density * self.recharge_time * self.sag_cell**2

    def sample_gain(self, n: int, rng: np.random.Generator) -> FloatArray:
        """Draw ``n`` gains (electrons per photoelectron) from the Pólya spectrum."""
        return rng.gamma(self.shape, self.mean_gain / self.shape, size=n)

    def sample_transit(self, n: int, rng: np.random.Generator) -> FloatArray:
        """Draw ``n`` transit times (ns): mean plus Gaussian jitter."""
        return self.transit_time + self.transit_jitter * rng.standard_normal(n)


def single_electron_peak_current(mcp: MCPChevron) -> float:
    """Peak anode current (e/ns) of a mean-gain pulse: :math:`\\bar G e/(\\sigma\\sqrt{2\\pi})`."""
    return mcp.mean_gain / (mcp.pulse_sigma * math.sqrt(2 * math.pi))


def periodic_sag_depletion(mcp: MCPChevron, charge: float, period: float) -> float:
    """Depletion :math:`d^*` seen by each hit of a periodic single-spot source (steady state).

    Parameters
    ----------
    charge : float
        Nominal charge per hit (e).
    period : float
        Time between hits (ns).
    """
    a = charge / mcp.cell_capacity
    e = math.exp(-period / mcp.recharge_time)
    return min(1.0, a * e / (1.0 - e + a * e))


@kernel()
def _sag_kernel(
    times: FloatArray,
    cells: npt.NDArray[np.int64],
    charges: FloatArray,
    depletion: FloatArray,
    last_time: FloatArray,
    recharge_time: float,
    capacity: float,
    out: FloatArray,
) -> None:
    """Deliver ``charges`` through the cell depletion state, updating it in place.

    ``times`` in ns (sorted), ``recharge_time`` in ns, ``capacity`` and charges in e.
    """
    for i in range(times.shape[0]):
        c = cells[i]
        d = depletion[c] * np.exp(-(times[i] - last_time[c]) / recharge_time)
        delivered = charges[i] * (1.0 - d)
        d += delivered / capacity
        depletion[c] = min(d, 1.0)
        last_time[c] = times[i]
        out[i] = delivered


class RateSag:
    """State of the local gain sag of an MCP over an anode area, fed hits in time order.

    Parameters
    ----------
    mcp : MCPChevron
        Recharge time, current limit and cell size.
    half_width : float
        The cells cover ``[-half_width, half_width]`` in x and y (mm); hits outside are
        clipped into the edge cells.
    """

    def __init__(self, mcp: MCPChevron, half_width: float = 25 * mm) -> None:
        if not (math.isfinite(half_width) and half_width > 0):
            msg = f"half_width={half_width!r} must be a finite length > 0"
            raise ReadoutValueError(msg)
        self.mcp = mcp
        self.half_width = half_width
        self.n_side = max(1, math.ceil(2 * half_width / mcp.sag_cell))
        self.depletion = np.zeros(self.n_side**2)
        self.last_time = np.full(self.n_side**2, -np.inf)
        self.latest = -np.inf

    def cell_index(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Flat cell index of positions ``x``, ``y`` (mm)."""
        ix = np.floor((np.asarray(x) + self.half_width) / self.mcp.sag_cell).astype(np.int64)
        iy = np.floor((np.asarray(y) + self.half_width) / self.mcp.sag_cell).astype(np.int64)
        ix = np.clip(ix, 0, self.n_side - 1)
        iy = np.clip(iy, 0, self.n_side - 1)
        return np.asarray(iy * self.n_side + ix, dtype=np.int64)

    def apply(
        self, times: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, charges: npt.ArrayLike
    ) -> FloatArray:
        """Return the delivered charges of hits at ``times`` (ns), positions ``x``, ``y`` (mm).

        Raises
        ------
        ReadoutValueError
            If the times are not sorted or go back before hits already processed.
        """
        t = np.ascontiguousarray(times, dtype=np.float64)
        q = np.ascontiguousarray(charges, dtype=np.float64)
        if t.shape != q.shape or t.ndim != 1:
            msg = f"times and charges must be 1-D of equal shape; got {t.shape} and {q.shape}"
            raise ReadoutValueError(msg)
        if t.size == 0:
            return np.zeros(0)
        if np.any(np.diff(t) < 0) or t[0] < self.latest:
            msg = (
                f"times must be sorted and not before the last hit processed "
                f"({self.latest / ns:g} ns); got first={t[0] / ns:g} ns"
            )
            raise ReadoutValueError(msg)
        out = np.empty_like(q)
        _sag_kernel(
            t,
            self.cell_index(x, y),
            q,
            self.depletion,
            self.last_time,
            self.mcp.recharge_time,
            self.mcp.cell_capacity,
            out,
        )
        self.latest = float(t[-1])
        return out
