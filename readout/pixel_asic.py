r"""A Timepix3-like pixel ASIC as the RFPMT anode: charge in, raw hits and TDC words out.

Forward model, per photoelectron (position, time, MCP charge)
-------------------------------------------------------------
1. *Charge sharing.* The MCP charge cloud is a 2-D Gaussian of rms ``cloud_sigma``; a pixel
   collects its integral over the pixel square (products of error functions). For a pixel
   anode the MCP-to-chip gap is small: the default 0.1 mm (1.8 pixels) gives clusters of a few
   tens of pixels. The 0.4-1 mm clouds of a resistive anode gap would fire 10^3 pixels per
   photoelectron and cap the photoelectron rate at ~0.05 MHz per chip.
2. *Threshold.* Each pixel fires if its charge exceeds its own threshold, a fixed pattern
   drawn once per chip: mean ``threshold``, rms ``threshold_rms`` (equalised matrix).
3. *ToT* (25 ns counts) follows the usual surrogate ``ToT = a q + b - c / (q - q_t)`` with
   ``q`` in ke, :math:`q_t` the pixel threshold, clipped to 1..1023.
4. *Time walk* of the discriminator: :math:`t_w = A\,q_t/(q - q_t)`, capped at ``walk_max``
   (the walk of a pixel with twice the threshold charge is ``walk_amplitude``). Data-driven
   correction: :func:`rfpmt.readout.pixel_clustering.calibrate_time_walk`.
5. *Clock phase per double column*: the 40 MHz clock reaches double column ``d`` (0..127)
   ``dcol_skew * d / 127`` late (a linear skew along the chip), plus a Gaussian ``jitter``.
6. *ToA* digitisation: the hit is time-stamped at the next edge of the 640 MHz fine clock,
   :math:`f = \lceil t / 1.5625\,ns\rceil`, coarse :math:`c = \lceil f/16 \rceil`,
   ``ftoa = 16 c - f``, so the decoded time ``25 c - 1.5625 ftoa`` is the fine edge.
7. *Pixel dead time*: a pixel is busy for its ToT plus ``pixel_dead_time`` (475 ns, the
   packet transfer); a later hit in a busy pixel is lost (no charge pile-up is modelled).
8. *Readout bandwidth* (data-driven mode): the packet enters its double column at the end of
   its ToT; each double column drains at ``area_rate`` times its area (default
   40 Mhit/s/cm², i.e. 0.62 Mhit/s per double column) through a FIFO of ``dcol_fifo``
   packets, then the chip drains at ``chip_rate`` (80 Mhit/s) through ``chip_fifo``
   packets. A packet that finds a full FIFO is lost. The chip departure time orders the
   output stream, which is therefore slightly out of time order, as in real data.

RF cycle
--------
A ToA bin (1.5625 ns) is about one RF period (1.63 ns at 612.25 MHz), so the pixel time cannot
count RF cycles. The MCP pick-off signal goes to the TDC input of the readout board
(:func:`pickoff_tdc`: 260 ps bins, jitter, dead time); the reconstruction takes the cycle from
the TDC time and the phase within the cycle from the position on the circle
(:func:`rfpmt.readout.pixel_clustering.absolute_times`).

Units: hepunits (mm, ns); charges in electrons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
from hepunits import cm, micrometer, mm, ns, ps

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import check, integer, number, positive, quantity
from rfpmt.firmware_models import tpx3
from rfpmt.readout.errors import ReadoutValueError

__all__ = [
    "ASIC_HIT_DTYPE",
    "CHIP_SIDE",
    "N_PIXELS",
    "PITCH",
    "TDC_HIT_DTYPE",
    "AsicOutput",
    "PixelAsicConfig",
    "pickoff_tdc",
    "quad_layout",
    "simulate",
    "spread_charge",
    "to_stream",
]

N_PIXELS: Final = 256
"""Pixels per chip side."""
PITCH: Final = 55 * micrometer
"""Pixel pitch."""
CHIP_SIDE: Final = N_PIXELS * PITCH
"""Chip side: 14.08 mm."""
_MHZ_PER_NS: Final = 1e-3
"""1 MHz in 1/ns."""

ASIC_HIT_DTYPE: Final = np.dtype(
    [
        ("chip", np.uint8),
        ("col", np.uint16),
        ("row", np.uint16),
        ("toa", np.uint16),
        ("tot", np.uint16),
        ("ftoa", np.uint8),
        ("spidr", np.uint16),
        ("time", np.float64),
        ("pe", np.int64),
        ("charge", np.float64),
        ("t_true", np.float64),
        ("t_readout", np.float64),
    ]
)
"""Simulated hits: raw counters as in :data:`rfpmt.firmware_models.tpx3.HIT_DTYPE`, the
digitised ``time`` (ns, as a decoder gives it), the photoelectron index ``pe``, the pixel ``charge`` (e), the photoelectron time ``t_true`` (ns)
and the chip readout time ``t_readout`` (ns)."""

TDC_HIT_DTYPE: Final = np.dtype(
    [("coarse", np.int64), ("stamp", np.uint8), ("trigger", np.uint16), ("pe", np.int64)]
)
"""Simulated TDC edges: extended coarse time (3.125 ns), fine stamp (1..12), trigger
counter, photoelectron index."""


def quad_layout(gap: float = 0.0, centre: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Pixel (0, 0) corners of a 2 x 2 quad of chips around ``centre``.

    Parameters
    ----------
    gap : float
        Gap between neighbouring chips, mm (>= 0).
    centre : tuple of float
        Centre of the quad, mm.

    Returns
    -------
    ndarray, shape (4, 2)
        Corners (x, y) in mm, chips 0..3 in the order lower-left, lower-right, upper-left,
        upper-right. Every chip has columns along +x and rows along +y.
    """
    if not (math.isfinite(gap) and gap >= 0.0):
        msg = f"gap={gap!r} mm must be finite and >= 0"
        raise ReadoutValueError(msg)
    step = CHIP_SIDE + gap
    half = step - 0.5 * gap
    cx, cy = centre
    return np.array(
        [
            [cx - half, cy - half],
            [cx + 0.5 * gap, cy - half],
            [cx - half, cy + 0.5 * gap],
            [cx + 0.5 * gap, cy + 0.5 * gap],
        ]
    )


_LENGTH = quantity("length", 0.0, low_open=True, unit="mm")
_RATE = quantity("frequency", 0.0, low_open=True, unit="MHz")
_TIME = quantity("time", 0.0, unit="ns")
_NON_NEGATIVE = number(0.0)
_FIFO = integer(1, 1 << 20)
"""Rules of the :class:`PixelAsicConfig` parameters (a FIFO depth in packets)."""


@dataclass(frozen=True)
class PixelAsicConfig:
    """Parameters of the pixel anode (see the module notes for the model).

    Attributes
    ----------
    chips : ndarray, shape (n_chips, 2)
        Pixel (0, 0) corner of each chip, mm (default :func:`quad_layout`).
    cloud_sigma : float
        Rms of the charge cloud at the chip, mm.
    threshold, threshold_rms : float
        Mean and rms of the pixel thresholds, electrons.
    tot_slope, tot_offset, tot_curvature : float
        Surrogate ToT: counts per ke, counts, counts x ke.
    walk_amplitude, walk_max : float
        Time walk at twice the threshold charge, and its cap, ns.
    dcol_skew : float
        Clock delay of the last double column relative to the first, ns.
    jitter : float
        Rms timing jitter of a pixel, ns.
    pixel_dead_time : float
        Dead time after the end of the ToT, ns.
    area_rate : float
        Readout bandwidth per area, hits / ns / mm^2 (default 40 Mhit/s/cm^2).
    chip_rate : float
        Readout bandwidth per chip, hits / ns (default 80 Mhit/s).
    dcol_fifo, chip_fifo : int
        FIFO depths, packets.
    tdc_delay, tdc_jitter, tdc_dead_time : float
        MCP pick-off to TDC delay, rms jitter and dead time, ns.
    pattern_seed : int
        Seed of the fixed threshold pattern.
    """

    chips: FloatArray = field(default_factory=quad_layout)
    cloud_sigma: float = 0.1 * mm
    threshold: float = 600.0
    threshold_rms: float = 30.0
    tot_slope: float = 4.0
    tot_offset: float = 2.0
    tot_curvature: float = 2.0
    walk_amplitude: float = 6.0 * ns
    walk_max: float = 200.0 * ns
    dcol_skew: float = 1.5 * ns
    jitter: float = 0.3 * ns
    pixel_dead_time: float = 475.0 * ns
    area_rate: float = 40.0 * _MHZ_PER_NS / cm**2
    chip_rate: float = 80.0 * _MHZ_PER_NS
    dcol_fifo: int = 128
    chip_fifo: int = 1024
    tdc_delay: float = 0.0 * ns
    tdc_jitter: float = 50.0 * ps
    tdc_dead_time: float = 10.0 * ns
    pattern_seed: int = 0

    def __post_init__(self) -> None:
        chips = np.asarray(self.chips, dtype=np.float64)
        if chips.ndim != 2 or chips.shape[1] != 2 or not 1 <= len(chips) <= 256:
            msg = f"chips must have shape (n_chips, 2) with 1..256 chips; got {chips.shape}"
            raise ReadoutValueError(msg)
        rules = {
            "cloud_sigma": (self.cloud_sigma, _LENGTH),
            "threshold": (self.threshold, positive()),  # electrons
            "tot_slope": (self.tot_slope, positive()),  # counts per ke
            "area_rate": (self.area_rate, positive()),  # hits / ns / mm^2
            "chip_rate": (self.chip_rate, _RATE),
            "threshold_rms": (self.threshold_rms, _NON_NEGATIVE),
            "tot_offset": (self.tot_offset, _NON_NEGATIVE),
            "tot_curvature": (self.tot_curvature, _NON_NEGATIVE),
            "walk_amplitude": (self.walk_amplitude, _TIME),
            "walk_max": (self.walk_max, _TIME),
            "dcol_skew": (self.dcol_skew, _TIME),
            "jitter": (self.jitter, _TIME),
            "pixel_dead_time": (self.pixel_dead_time, _TIME),
            "tdc_delay": (self.tdc_delay, _TIME),
            "tdc_jitter": (self.tdc_jitter, _TIME),
            "tdc_dead_time": (self.tdc_dead_time, _TIME),
            "dcol_fifo": (self.dcol_fifo, _FIFO),
            "chip_fifo": (self.chip_fifo, _FIFO),
        }
        for name, (value, rule) in rules.items():
            check(value, name, rule, error=ReadoutValueError)

    @property
    def n_chips(self) -> int:
        """Number of chips."""
        return len(self.chips)

    @property
    def dcol_rate(self) -> float:
        """Readout bandwidth of one double column (2 x 256 pixels), hits / ns."""
        return self.area_rate * (2 * PITCH) * CHIP_SIDE

    def threshold_map(self) -> FloatArray:
        """Pixel thresholds, electrons, shape (n_chips, 256, 256) indexed [chip, col, row]."""
        rng = np.random.default_rng(self.pattern_seed)
        shape = (self.n_chips, N_PIXELS, N_PIXELS)
        return self.threshold + self.threshold_rms * rng.standard_normal(shape)

    def dcol_delay(self, col: npt.ArrayLike) -> FloatArray:
        """Clock delay of the double column of pixel column ``col``, ns."""
        return self.dcol_skew * (np.asarray(col, dtype=np.int64) // 2) / 127.0

    def tot_counts(self, charge: npt.ArrayLike, threshold: npt.ArrayLike) -> IntArray:
        """ToT in 25 ns counts (1..1023) of pixel charges above their thresholds (e)."""
        q = np.asarray(charge, dtype=np.float64) / 1000.0
        qt = np.asarray(threshold, dtype=np.float64) / 1000.0
        excess = np.maximum(q - qt, 1e-6)
        tot = self.tot_slope * q + self.tot_offset - self.tot_curvature / excess
        return np.clip(np.floor(tot), 1, 1023).astype(np.int64)

    def time_walk(self, charge: npt.ArrayLike, threshold: npt.ArrayLike) -> FloatArray:
        """Discriminator delay of pixel charges above their thresholds, ns."""
        q = np.asarray(charge, dtype=np.float64)
        qt = np.asarray(threshold, dtype=np.float64)
        walk = self.walk_amplitude * qt / np.maximum(q - qt, 1e-9 * qt)
        return np.minimum(walk, self.walk_max)


@dataclass(frozen=True)
class AsicOutput:
    """Result of :func:`simulate`.

    Attributes
    ----------
    hits : ndarray of :data:`ASIC_HIT_DTYPE`
        Hits that reached the output, in readout order.
    tdc : ndarray of :data:`TDC_HIT_DTYPE`
        TDC edges of the MCP pick-off, in time order.
    losses : dict of str to int
        Pixel hits lost to ``"dead_time"``, ``"dcol_fifo"``, ``"chip_fifo"`` and TDC edges
        lost to ``"tdc_dead_time"``.
    """

    hits: npt.NDArray[np.void]
    tdc: npt.NDArray[np.void]
    losses: dict[str, int]


@kernel()
def _spread_kernel(
    x: FloatArray,
    y: FloatArray,
    charge: FloatArray,
    corners: FloatArray,
    sigma: float,
    pitch: float,
    q_min: float,
    pe_out: IntArray,
    chip_out: IntArray,
    col_out: IntArray,
    row_out: IntArray,
    q_out: FloatArray,
) -> int:
    """Pixel charges of Gaussian clouds (mm, e) above ``q_min``; return the count written.

    The output arrays need room for ``len(x) * (2 h + 1)^2 * n_chips`` entries with
    ``h = ceil(5 sigma / pitch)``.
    """
    half = math.ceil(5.0 * sigma / pitch)
    scale = 1.0 / (math.sqrt(2.0) * sigma)
    fx = np.empty(2 * half + 1)
    fy = np.empty(2 * half + 1)
    count = 0
    for k in range(x.shape[0]):
        for chip in range(corners.shape[0]):
            u = (x[k] - corners[chip, 0]) / pitch
            v = (y[k] - corners[chip, 1]) / pitch
            c0 = math.floor(u) - half
            r0 = math.floor(v) - half
            if c0 + 2 * half < 0 or c0 > 255 or r0 + 2 * half < 0 or r0 > 255:
                continue
            for i in range(2 * half + 1):
                edge_x = (c0 + i) * pitch + corners[chip, 0]
                edge_y = (r0 + i) * pitch + corners[chip, 1]
                fx[i] = 0.5 * (
                    math.erf((edge_x + pitch - x[k]) * scale) - math.erf((edge_x - x[k]) * scale)
                )
                fy[i] = 0.5 * (
                    math.erf((edge_y + pitch - y[k]) * scale) - math.erf((edge_y - y[k]) * scale)
                )
            for i in range(2 * half + 1):
                col = c0 + i
                if col < 0 or col > 255:
                    continue
                qx = charge[k] * fx[i]
                if qx < q_min:
                    continue
                for j in range(2 * half + 1):
                    row = r0 + j
                    q = qx * fy[j]
                    if row < 0 or row > 255 or q < q_min:
                        continue
                    pe_out[count] = k
                    chip_out[count] = chip
                    col_out[count] = col
                    row_out[count] = row
                    q_out[count] = q
                    count += 1
    return count


@kernel()
def _dead_time_kernel(
    pixel: IntArray, start: FloatArray, busy: FloatArray, n_pixels: int
) -> npt.NDArray[np.bool_]:
    """Keep mask of hits (sorted by ``start``, ns) whose pixel was free; busy time in ns."""
    free_at = np.full(n_pixels, -np.inf)
    keep = np.zeros(pixel.shape[0], dtype=np.bool_)
    for i in range(pixel.shape[0]):
        p = pixel[i]
        if start[i] >= free_at[p]:
            keep[i] = True
            free_at[p] = start[i] + busy[i]
    return keep


@kernel()
def _fifo_kernel(
    arrival: FloatArray, group: IntArray, n_groups: int, rate: float, depth: int
) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """Queue with service ``1/rate`` (ns) and ``depth`` places per group.

    Hits must be sorted by ``arrival`` (ns). Returns the keep mask and the departure times
    (ns; meaningful where kept). A hit that arrives while ``depth`` earlier hits of its group
    have not departed is lost.
    """
    service = 1.0 / rate
    ring = np.full((n_groups, depth), -np.inf)
    head = np.zeros(n_groups, dtype=np.int64)
    last = np.full(n_groups, -np.inf)
    keep = np.zeros(arrival.shape[0], dtype=np.bool_)
    departure = np.zeros(arrival.shape[0])
    for i in range(arrival.shape[0]):
        g = group[i]
        t = arrival[i]
        if ring[g, head[g]] > t:  # the oldest of the last `depth` packets is still queued
            continue
        done = max(t, last[g]) + service
        last[g] = done
        ring[g, head[g]] = done
        head[g] = (head[g] + 1) % depth
        keep[i] = True
        departure[i] = done
    return keep, departure


def _positions(
    x: npt.ArrayLike, y: npt.ArrayLike, t: npt.ArrayLike, charge: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    arrays = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (x, y, t, charge)]
    if len({a.size for a in arrays}) != 1:
        msg = f"x, y, t and charge must have equal sizes; got {[a.size for a in arrays]}"
        raise ReadoutValueError(msg)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        msg = "x, y (mm), t (ns) and charge (e) must be finite"
        raise ReadoutValueError(msg)
    if np.any(arrays[3] < 0.0):
        msg = f"charge must be >= 0 electrons; got minimum {arrays[3].min():g}"
        raise ReadoutValueError(msg)
    return arrays[0], arrays[1], arrays[2], arrays[3]


def spread_charge(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    charge: npt.ArrayLike,
    config: PixelAsicConfig,
    q_min: float,
    block: int = 4096,
) -> tuple[IntArray, IntArray, IntArray, IntArray, FloatArray]:
    """Share the charge clouds of photoelectrons among pixels.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Cloud centres, mm.
    charge : array_like, shape (n,)
        Cloud charges, electrons.
    config : PixelAsicConfig
        Chip layout and cloud size.
    q_min : float
        Pixels with less charge are dropped, electrons.
    block : int
        Photoelectrons per kernel call (bounds the scratch memory).

    Returns
    -------
    pe, chip, col, row : ndarray of int64
        Photoelectron index and pixel address of each charged pixel.
    q : ndarray of float64
        Pixel charge, electrons.
    """
    xs, ys, _, qs = _positions(x, y, np.zeros(np.size(x)), charge)
    half = math.ceil(5.0 * config.cloud_sigma / PITCH)
    corners = np.asarray(config.chips, dtype=np.float64)
    parts: list[tuple[IntArray, IntArray, IntArray, IntArray, FloatArray]] = []
    for start in range(0, len(xs), block):
        stop = min(start + block, len(xs))
        room = (stop - start) * (2 * half + 1) ** 2 * len(corners)
        pe = np.empty(room, dtype=np.int64)
        chip = np.empty(room, dtype=np.int64)
        col = np.empty(room, dtype=np.int64)
        row = np.empty(room, dtype=np.int64)
        q_out = np.empty(room)
        count = _spread_kernel(
            xs[start:stop],
            ys[start:stop],
            qs[start:stop],
            corners,
            config.cloud_sigma,
            PITCH,
            q_min,
            pe,
            chip,
            col,
            row,
            q_out,
        )
        parts.append(
            (
                pe[:count] + start,
                chip[:count].copy(),
                col[:count].copy(),
                row[:count].copy(),
                q_out[:count].copy(),
            )
        )
    if not parts:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, empty, empty, np.empty(0)
    return (
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
        np.concatenate([p[3] for p in parts]),
        np.concatenate([p[4] for p in parts]),
    )


def _digitise_toa(t: FloatArray) -> tuple[IntArray, IntArray]:
    """Coarse (25 ns) and fine (1.5625 ns, subtracted) ToA of crossing times, ns."""
    fine = np.ceil(t / tpx3.FTOA_STEP).astype(np.int64)
    coarse = -((-fine) // 16)
    return coarse, 16 * coarse - fine


def pickoff_tdc(
    t: npt.ArrayLike, config: PixelAsicConfig, rng: np.random.Generator
) -> tuple[npt.NDArray[np.void], int]:
    """TDC edges from the MCP pick-off of photoelectrons at times ``t`` (ns).

    The edge time is ``t + tdc_delay`` plus Gaussian jitter, digitised in 260.4 ps steps;
    an edge within ``tdc_dead_time`` of the previous accepted one is lost.

    Returns
    -------
    tdc : ndarray of :data:`TDC_HIT_DTYPE`
        Accepted edges in time order.
    lost : int
        Edges lost to the dead time.
    """
    times = np.asarray(t, dtype=np.float64).reshape(-1)
    edge = times + config.tdc_delay + config.tdc_jitter * rng.standard_normal(times.size)
    order = np.argsort(edge, kind="stable")
    edge = edge[order]
    # one input channel: the dead-time kernel with a single "pixel"
    keep = _dead_time_kernel(
        np.zeros(edge.size, dtype=np.int64), edge, np.full(edge.size, config.tdc_dead_time), 1
    )
    fine = np.floor(edge[keep] / tpx3.TDC_FINE_STEP).astype(np.int64)
    out = np.empty(int(keep.sum()), dtype=TDC_HIT_DTYPE)
    out["coarse"] = fine // 12
    out["stamp"] = fine % 12 + 1
    out["trigger"] = np.arange(len(out)) % 4096
    out["pe"] = order[keep]
    return out, int((~keep).sum())


def simulate(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    t: npt.ArrayLike,
    charge: npt.ArrayLike,
    config: PixelAsicConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> AsicOutput:
    """Simulate the pixel anode for photoelectrons arriving at the chip.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Charge-cloud centres on the chip plane, mm.
    t : array_like, shape (n,)
        Arrival times, ns (>= 0: the readout clock starts at 0).
    charge : array_like, shape (n,)
        MCP charge of each photoelectron, electrons.
    config : PixelAsicConfig, optional
        ASIC parameters (default :class:`PixelAsicConfig`).
    rng : numpy.random.Generator or int or None
        Random source (jitter).

    Returns
    -------
    AsicOutput
        Hits in readout order, TDC edges, loss counters.
    """
    cfg = PixelAsicConfig() if config is None else config
    generator = np.random.default_rng(rng)
    xs, ys, ts, qs = _positions(x, y, t, charge)
    if ts.size and ts.min() < 0.0:
        msg = f"t must be >= 0 ns (the readout clock starts at 0); got {ts.min():g} ns"
        raise ReadoutValueError(msg)
    thresholds = cfg.threshold_map()
    q_floor = max(cfg.threshold - 6.0 * cfg.threshold_rms, 1.0)
    pe, chip, col, row, q = spread_charge(xs, ys, qs, cfg, q_floor)
    q_t = thresholds[chip, col, row]
    fired = q > q_t
    pe, chip, col, row = pe[fired], chip[fired], col[fired], row[fired]
    q, q_t = q[fired], q_t[fired]
    tot = cfg.tot_counts(q, q_t)
    crossing = (
        ts[pe]
        + cfg.time_walk(q, q_t)
        + cfg.dcol_delay(col)
        + cfg.jitter * generator.standard_normal(pe.size)
    )
    crossing = np.maximum(crossing, 0.0)
    coarse, ftoa = _digitise_toa(crossing)
    stamp = 25.0 * coarse - 1.5625 * ftoa  # the digitised crossing, ns
    end_of_tot = stamp + tot * tpx3.COARSE_PERIOD

    order = np.argsort(stamp, kind="stable")
    pixel = (chip * N_PIXELS + col) * N_PIXELS + row
    alive = _dead_time_kernel(
        pixel[order],
        stamp[order],
        np.asarray(tot[order] * tpx3.COARSE_PERIOD + cfg.pixel_dead_time, dtype=np.float64),
        cfg.n_chips * N_PIXELS * N_PIXELS,
    )
    index = order[alive]
    lost_dead = int((~alive).sum())

    index = index[np.argsort(end_of_tot[index], kind="stable")]
    dcol_group = chip[index] * (N_PIXELS // 2) + col[index] // 2
    keep, departure = _fifo_kernel(
        end_of_tot[index], dcol_group, cfg.n_chips * N_PIXELS // 2, cfg.dcol_rate, cfg.dcol_fifo
    )
    lost_dcol = int((~keep).sum())
    index, departure = index[keep], departure[keep]
    by_departure = np.argsort(departure, kind="stable")
    index, departure = index[by_departure], departure[by_departure]
    keep, readout = _fifo_kernel(departure, chip[index], cfg.n_chips, cfg.chip_rate, cfg.chip_fifo)
    lost_chip = int((~keep).sum())
    index, readout = index[keep], readout[keep]
    final = np.argsort(readout, kind="stable")
    index, readout = index[final], readout[final]

    hits = np.empty(index.size, dtype=ASIC_HIT_DTYPE)
    hits["chip"] = chip[index]
    hits["col"] = col[index]
    hits["row"] = row[index]
    hits["toa"] = coarse[index] & 0x3FFF
    hits["tot"] = tot[index]
    hits["ftoa"] = ftoa[index]
    hits["spidr"] = (coarse[index] >> 14) & 0xFFFF
    hits["time"] = stamp[index]
    hits["pe"] = pe[index]
    hits["charge"] = q[index]
    hits["t_true"] = ts[pe[index]]
    hits["t_readout"] = readout
    tdc, lost_tdc = pickoff_tdc(ts, cfg, generator)
    losses = {
        "dead_time": lost_dead,
        "dcol_fifo": lost_dcol,
        "chip_fifo": lost_chip,
        "tdc_dead_time": lost_tdc,
    }
    return AsicOutput(hits=hits, tdc=tdc, losses=losses)


def to_stream(output: AsicOutput, slice_time: float = 10_000 * ns) -> bytes:
    """Serval-framed raw stream of simulated hits and TDC edges.

    Packets are grouped in time slices of ``slice_time`` (ns, by readout time; the TDC words
    travel with chip 0), and within each slice in one chunk sequence per chip, as a
    readout board sends them.
    """
    hits = output.hits
    pixel_words = tpx3.encode_hits(
        hits["col"], hits["row"], hits["toa"], hits["tot"], hits["ftoa"], hits["spidr"]
    )
    tdc = output.tdc
    tdc_words = tpx3.encode_tdc(tdc["coarse"] & ((1 << 35) - 1), tdc["stamp"], tdc["trigger"])
    words = np.concatenate([pixel_words, tdc_words])
    chips = np.concatenate([hits["chip"].astype(np.int64), np.zeros(len(tdc), dtype=np.int64)])
    times = np.concatenate([hits["t_readout"], tdc["coarse"] * tpx3.TDC_PERIOD])
    key = np.floor(times / slice_time).astype(np.int64) * 256 + chips
    order = np.lexsort((times, key))
    return tpx3.frame_runs(words[order], chips[order])
