"""Tapped-delay-line TDC: differential nonlinearity, code-density calibration, resolution.

An FPGA TDC sends the hit down a chain of carry cells and latches the chain at the next edge of
the system clock (period ``T``). The number of cells the hit has passed is the *fine code*; it
measures the time ``tau = edge - hit`` in ``(0, T]``. The cells are not equal: their widths
``w_i`` scatter around the nominal bin (differential nonlinearity, DNL ``w_i / <w> - 1``),
drawn here from a gamma distribution of mean 1 and standard deviation ``dnl`` (positive by
construction, seeded). The line is longer than the period (``coverage``), so the last
reachable bin is cut by the clock edge.

Channels
--------
A :class:`DelayLine` holds one or more *channels*, each a line (its widths) and an edge offset
``delta``: the channel measures ``tau + delta``.

* **multi-sampling** (``n_lines > 1``): independent lines with their own DNL sample the same
  hit;
* **wave union** (``wave_union > 1``): one line carries several edges of the hit, launched
  ``edge_spacing`` apart, each latched; ultra-wide bins are subdivided.

Code-density calibration
------------------------
Hits uncorrelated with the clock are uniform in ``tau``, so the count of code ``i`` out of
``N`` hits is multinomial with ``p_i = w_i / T``: the width estimate ``w_i = T n_i / N`` has
standard error ``T sqrt(p_i (1 - p_i) / N)``. The calibration table holds the bin centres
``sum_{j<i} w_j + w_i / 2`` of every channel, in fixed point (units of ``T / 2**table_bits``);
the calibrated fine time is the average over the channels of ``centre - delta``, integer
arithmetic throughout.

Resolution
----------
With the centre table, the error within bin ``i`` is uniform over ``w_i``, so the RMS of one
channel is ``sqrt(sum_i w_i**3 / (12 T))`` (:func:`expected_rms`); for equal bins it is the
familiar ``LSB / sqrt(12)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import check, integer, number, quantity
from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.firmware_models.fixed_point import FixedFormat, Rounding, divide, quantize

__all__ = [
    "Calibration",
    "DelayLine",
    "centre_table",
    "code_density_calibration",
    "expected_rms",
    "fine_codes",
    "fine_time",
    "make_delay_line",
    "measure",
    "resolution",
]


@dataclass(frozen=True)
class DelayLine:
    """The delay-line channels of a TDC.

    Attributes
    ----------
    widths : ndarray of float64, shape (n_channels, n_taps)
        Cell delays of the line each channel rides on, ns.
    offsets : ndarray of float64, shape (n_channels,)
        Edge offset ``delta`` of each channel, ns (0 for the first edge).
    period : float
        System clock period ``T``, ns.
    """

    widths: FloatArray
    offsets: FloatArray
    period: float

    @property
    def n_channels(self) -> int:
        """Number of channels (lines times edges)."""
        return int(self.widths.shape[0])

    @property
    def n_codes(self) -> int:
        """Number of fine codes of a channel (taps plus the overflow code)."""
        return int(self.widths.shape[1]) + 1

    def effective_widths(self) -> FloatArray:
        """Width of each code's bin as seen by ``tau + delta`` for ``tau`` in ``(0, T]``, ns.

        Shape ``(n_channels, n_codes)``; bins outside the reachable range are 0, the first and
        last reachable bins are cut by the range. These are what code density estimates.
        """
        edges = np.concatenate(
            (np.zeros((self.n_channels, 1)), np.cumsum(self.widths, axis=1)), axis=1
        )
        edges = np.concatenate((edges, np.full((self.n_channels, 1), np.inf)), axis=1)
        low = self.offsets[:, None]
        clipped = np.clip(edges, low, low + self.period)
        return np.asarray(np.diff(clipped, axis=1), dtype=np.float64)


def make_delay_line(
    bin_width: float,
    period: float,
    *,
    dnl: float = 0.0,
    n_lines: int = 1,
    wave_union: int = 1,
    edge_spacing: float | None = None,
    coverage: float = 1.25,
    rng: np.random.Generator | None = None,
) -> DelayLine:
    """Draw the cells of one or more tapped delay lines.

    Parameters
    ----------
    bin_width : float
        Nominal cell delay, ns (> 0, below ``period``).
    period : float
        System clock period, ns (> 0).
    dnl : float
        Relative RMS scatter of the cell delays (0 for ideal cells; 0 to 2).
    n_lines : int
        Independent lines sampling the same hit (multi-sampling, 1 to 64).
    wave_union : int
        Edges per hit on each line (wave union, 1 to 16).
    edge_spacing : float or None
        Delay between consecutive edges, ns; default ``(8 + 1 / wave_union) * bin_width``,
        a whole number of cells plus a fraction so that the edges sample different phases.
    coverage : float
        Line length over the span it must cover (``period`` plus the last edge offset);
        > 1, so that no hit runs off the end of the line.
    rng : numpy.random.Generator or None
        Source of the cell delays (required when ``dnl > 0``).

    Returns
    -------
    DelayLine
        ``n_lines * wave_union`` channels.

    Raises
    ------
    FirmwareValueError
        For out-of-range arguments or ``dnl > 0`` without ``rng``.
    """
    check(
        period, "period", quantity("time", 0.0, low_open=True, unit="ns"), error=FirmwareValueError
    )
    if not (np.isfinite(bin_width) and 0.0 < bin_width < period):
        msg = f"bin_width={bin_width!r} must be in (0, period={period!r}) ns"
        raise FirmwareValueError(msg)
    if not (np.isfinite(dnl) and 0.0 <= dnl <= 2.0):
        msg = f"dnl={dnl!r} must be in [0, 2] (relative RMS of the cell delays)"
        raise FirmwareValueError(msg)
    check(n_lines, "n_lines", integer(1, 64), error=FirmwareValueError)
    check(wave_union, "wave_union", integer(1, 16), error=FirmwareValueError)
    check(coverage, "coverage", number(1.0, low_open=True), error=FirmwareValueError)
    spacing = (8.0 + 1.0 / wave_union) * bin_width if edge_spacing is None else edge_spacing
    check(spacing, "edge_spacing", quantity("time", 0.0, unit="ns"), error=FirmwareValueError)
    if dnl > 0.0 and rng is None:
        msg = "rng must be given when dnl > 0 (the cell delays are random)"
        raise FirmwareValueError(msg)
    offsets_one = spacing * np.arange(wave_union)
    n_taps = int(np.ceil(coverage * (period + offsets_one[-1]) / bin_width))
    if dnl > 0.0 and rng is not None:
        shape = 1.0 / dnl**2
        lines = bin_width * rng.gamma(shape, 1.0 / shape, size=(n_lines, n_taps))
        # a line too short for the span would drop hits: lengthen it by rescaling
        span = period + offsets_one[-1]
        short = lines.sum(axis=1) < span * (1.0 + 1e-9)
        lines[short] *= (coverage * span / lines[short].sum(axis=1))[:, None]
    else:
        lines = np.full((n_lines, n_taps), float(bin_width))
    return DelayLine(
        widths=np.repeat(lines, wave_union, axis=0),
        offsets=np.tile(offsets_one, n_lines),
        period=float(period),
    )


def fine_codes(line: DelayLine, tau: npt.ArrayLike) -> IntArray:
    """Fine codes latched for hits ``tau`` before the clock edge.

    Parameters
    ----------
    line : DelayLine
        The TDC channels.
    tau : array_like of float, shape (n,)
        Time from the hit to the latching clock edge, ns, in ``(0, period]``.

    Returns
    -------
    ndarray of int64, shape (n, n_channels)
        For each channel the number of cell boundaries passed by ``tau + delta``.
    """
    times = np.asarray(tau, dtype=np.float64).ravel()
    boundaries = np.cumsum(line.widths, axis=1)
    codes = np.empty((times.size, line.n_channels), dtype=np.int64)
    for channel in range(line.n_channels):
        codes[:, channel] = np.searchsorted(
            boundaries[channel], times + line.offsets[channel], side="right"
        )
    return codes


@dataclass(frozen=True)
class Calibration:
    """Code-density calibration of a TDC.

    Attributes
    ----------
    widths : ndarray of float64, shape (n_channels, n_codes)
        Estimated bin widths, ns.
    sigma : ndarray of float64, shape (n_channels, n_codes)
        Multinomial standard error of ``widths``, ns.
    table : ndarray of int64, shape (n_channels, n_codes)
        Bin centre minus the channel's edge offset, in units of ``period / 2**table_bits``
        (the firmware lookup table; round half to even, saturating to the table word).
    table_bits : int
        Fractional bits of the table (the fine time word).
    n_hits : int
        Hits in the calibration run.
    """

    widths: FloatArray
    sigma: FloatArray
    table: IntArray
    table_bits: int
    n_hits: int


def code_density_calibration(
    line: DelayLine, codes: npt.ArrayLike, *, table_bits: int = 12
) -> Calibration:
    """Bin widths and the centre table from the codes of hits uniform over the clock period.

    Parameters
    ----------
    line : DelayLine
        The TDC whose codes these are (for the period, the offsets and the code range).
    codes : array_like of int, shape (n_hits, n_channels)
        Fine codes of a run of hits uncorrelated with the clock.
    table_bits : int
        Fractional bits of the fine time (1 to 30).

    Returns
    -------
    Calibration
        Widths, their errors and the table.

    Raises
    ------
    FirmwareValueError
        For codes of the wrong shape or range, fewer than 2 hits, or bad ``table_bits``.
    """
    array = np.asarray(codes)
    if array.ndim != 2 or array.shape[1] != line.n_channels or array.dtype.kind not in "iu":
        msg = (
            f"codes must be integers of shape (n_hits, {line.n_channels}); got shape "
            f"{array.shape}, dtype {array.dtype}"
        )
        raise FirmwareValueError(msg)
    if array.shape[0] < 2:
        msg = f"codes has {array.shape[0]} hit(s); code density needs at least 2"
        raise FirmwareValueError(msg)
    if array.min() < 0 or array.max() >= line.n_codes:
        msg = f"codes must lie in [0, {line.n_codes - 1}]; got [{array.min()}, {array.max()}]"
        raise FirmwareValueError(msg)
    check(table_bits, "table_bits", integer(1, 30), error=FirmwareValueError)
    n_hits = int(array.shape[0])
    counts = np.stack(
        [np.bincount(array[:, k], minlength=line.n_codes) for k in range(line.n_channels)]
    ).astype(np.float64)
    p = counts / n_hits
    widths = line.period * p
    return Calibration(
        widths=widths,
        sigma=line.period * np.sqrt(p * (1.0 - p) / n_hits),
        table=centre_table(widths, line.period, table_bits),
        table_bits=table_bits,
        n_hits=n_hits,
    )


def centre_table(widths: npt.ArrayLike, period: float, table_bits: int) -> IntArray:
    """Lookup table of bin centres from bin widths, units of ``period / 2**table_bits``.

    Parameters
    ----------
    widths : array_like of float, shape (n_channels, n_codes)
        Bin widths per channel, ns (each row sums to ``period``).
    period : float
        Clock period, ns.
    table_bits : int
        Fractional bits of the table.

    Returns
    -------
    ndarray of int64, shape (n_channels, n_codes)
        ``round((sum_{j<i} w_j + w_i / 2) / period * 2**table_bits)``, half to even.
    """
    w = np.asarray(widths, dtype=np.float64)
    centres = np.cumsum(w, axis=1) - 0.5 * w
    fmt = FixedFormat(table_bits + 1, table_bits, signed=False, rounding=Rounding.HALF_EVEN)
    table, _ = quantize(centres / period, fmt, name="calibration table")
    return table


def fine_time(
    calibration: Calibration, codes: npt.ArrayLike, rounding: Rounding = Rounding.HALF_EVEN
) -> IntArray:
    """Calibrated fine time: the channel average of the table entries (integer arithmetic).

    Parameters
    ----------
    calibration : Calibration
        The lookup table.
    codes : array_like of int, shape (n, n_channels)
        Fine codes.
    rounding : Rounding
        Rounding of the division by the number of channels.

    Returns
    -------
    ndarray of int64, shape (n,)
        ``tau`` in units of ``period / 2**table_bits``.
    """
    array = np.asarray(codes, dtype=np.int64)
    n_channels = calibration.table.shape[0]
    total = np.zeros(array.shape[0], dtype=np.int64)
    for channel in range(n_channels):
        total += calibration.table[channel][array[:, channel]]
    return divide(total, n_channels, rounding)


def expected_rms(line: DelayLine) -> FloatArray:
    """RMS error of the centre table of each channel, ns: ``sqrt(sum w**3 / (12 T))``.

    Uses the true effective bin widths (perfect calibration); for equal bins of width ``w`` it
    is ``w / sqrt(12)``.
    """
    widths = line.effective_widths()
    return np.asarray(np.sqrt(np.sum(widths**3, axis=1) / (12.0 * line.period)))


def resolution(
    line: DelayLine, calibration: Calibration, n_hits: int, rng: np.random.Generator
) -> float:
    """RMS error of the calibrated fine time for hits uniform over the clock period, ns.

    Parameters
    ----------
    line : DelayLine
        The TDC channels.
    calibration : Calibration
        Their calibration (code density, or exact from :func:`centre_table`).
    n_hits : int
        Hits to simulate (>= 2).
    rng : numpy.random.Generator
        Source of the hit times.

    Returns
    -------
    float
        ``sqrt(mean((tau_measured - tau)**2))``; compare with :func:`expected_rms` and, for
        ideal bins, ``bin_width / sqrt(12)``.
    """
    check(n_hits, "n_hits", integer(2, 1 << 40), error=FirmwareValueError)
    tau = rng.uniform(0.0, line.period, n_hits)
    lsb = line.period / (1 << calibration.table_bits)
    estimate = fine_time(calibration, fine_codes(line, tau)) * lsb
    return float(np.sqrt(np.mean((estimate - tau) ** 2)))


def measure(
    line: DelayLine, calibration: Calibration, times: npt.ArrayLike
) -> tuple[IntArray, IntArray]:
    """Time-stamp hits: coarse clock count and calibrated time (the full TDC).

    Parameters
    ----------
    line : DelayLine
        The TDC channels.
    calibration : Calibration
        Their calibration.
    times : array_like of float, shape (n,)
        Hit times, ns, from clock edge 0 (>= 0).

    Returns
    -------
    coarse : ndarray of int64, shape (n,)
        Index of the latching clock edge, ``floor(t / T) + 1``.
    stamp : ndarray of int64, shape (n,)
        Hit time in units of ``T / 2**table_bits``: ``coarse * 2**table_bits - fine_time``.

    Raises
    ------
    FirmwareValueError
        For negative or non-finite times.
    """
    t = np.asarray(times, dtype=np.float64).ravel()
    if not np.all(np.isfinite(t) & (t >= 0.0)):
        msg = "times must be finite and >= 0 ns (measured from clock edge 0)"
        raise FirmwareValueError(msg)
    coarse = np.floor(t / line.period).astype(np.int64) + 1
    tau = coarse * line.period - t
    fine = fine_time(calibration, fine_codes(line, tau))
    return coarse, (coarse << calibration.table_bits) - fine
