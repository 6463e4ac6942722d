r"""Reconstruction of photoelectrons from pixel hits: clusters, centroids, times, phases.

Clustering (:func:`label_clusters`)
    Two hits are neighbours when they are on the same chip, their columns and rows differ by
    at most ``radius`` pixels and their times by at most ``window``. Clusters are the
    connected components of that graph. On time-sorted hits a single pass finds them: a map
    holds the latest hit of every pixel; each new hit is joined (union-find with path
    halving) to the latest hits of the pixels around it that are within the window. That is
    exact: an earlier hit of a pixel within the window of the new hit is within the window of
    the pixel's latest hit too, and was joined to it when that hit came. The cost is
    ``(2 radius + 1)^2`` map look-ups per hit: linear in the number of hits, no neighbour
    search between hits. Cluster numbers follow the time of their first hit. The map also
    holds the root of each pixel's latest hit, so that most hits join their cluster without
    union-find steps (see ``_label_kernel``).

Time order (:func:`time_order`, :func:`sort_by_time`)
    Decoded hit times are whole multiples of the 1.5625 ns fine step: they are ordered by a
    stable LSD radix sort of those integers (usually two counting passes of <= 16 bits,
    8 bytes per hit, linear in the number of hits). Times off that grid (or not finite)
    fall back to numpy's stable sort; the order is the same either way.

Centroids and times (:func:`clusters_from_hits`)
    ToT-weighted mean of the pixel centres (chip layout of
    :class:`~rfpmt.readout.pixel_asic.PixelAsicConfig`), the number of hits, the summed ToT,
    and the cluster time: the earliest walk-corrected pixel time.

Time walk (:func:`calibrate_time_walk`)
    From the data themselves: in clusters of at least ``min_size`` hits the pixel with the
    largest ToT has the least walk; the trimmed mean delay of the other pixels with respect
    to it, per ToT value, is the walk curve (interpolated over sparse ToT values), relative to
    the highest-ToT pixels: a common offset is absorbed by the TDC delay. The clock phase of
    the double columns (a smooth skew of ~1.5 ns along the chip in the model) changes little
    within a cluster, so it cannot be measured this way; it shifts cluster times by less than
    the TDC matching window and does not enter the phase, which comes from the position.

RF cycle (:func:`match_tdc`, :func:`absolute_times`)
    A cluster is paired with the nearest TDC edge (MCP pick-off) within a window; the cycle
    number comes from the TDC time, the phase within the cycle from the centroid on the
    scanning circle (:func:`cluster_phases`, through :mod:`rfpmt.calib.circle`):
    :math:`t = (N + \Phi)\,T` with :math:`N = \operatorname{round}(t_{TDC}/T - \Phi)`.

Units: hepunits (mm, ns); ToT in 25 ns counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from hepunits import ns

from rfpmt.calib.circle import SweepEllipse, phase_from_xy
from rfpmt.calib.cycles import resolve_cycles
from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.firmware_models.tpx3 import FTOA_STEP
from rfpmt.readout.errors import ReadoutValueError
from rfpmt.readout.pixel_asic import N_PIXELS, PITCH, PixelAsicConfig

__all__ = [
    "CLUSTER_DTYPE",
    "MAX_LABEL_HITS",
    "N_DCOL",
    "N_TOT",
    "TimeWalkCalibration",
    "absolute_times",
    "calibrate_time_walk",
    "cluster_phases",
    "clusters_from_hits",
    "grid_offsets",
    "label_clusters",
    "match_tdc",
    "sort_by_time",
    "time_order",
]

CLUSTER_DTYPE: Final = np.dtype(
    [
        ("chip", np.uint8),
        ("col", np.float64),
        ("row", np.float64),
        ("x", np.float64),
        ("y", np.float64),
        ("time", np.float64),
        ("tot_sum", np.int64),
        ("tot_max", np.int64),
        ("n_hits", np.int64),
    ]
)
"""Clusters: chip, ToT-weighted centroid in pixel units (``col``, ``row``: pixel centres at
``i + 0.5``) and on the detector plane (``x``, ``y``, mm), cluster ``time`` (ns), summed and
largest ToT (counts), number of hits."""

N_TOT: Final = 1024
MAX_LABEL_HITS: Final = 2**31 - 1
"""Most hits :func:`label_clusters` takes at once (its map packs a hit and a root index, 32
bits each, per pixel)."""
N_DCOL: Final = N_PIXELS // 2


@kernel()
def _find(parent: IntArray, i: int) -> int:
    """Root of ``i`` with path halving."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@kernel()
def _label_kernel(
    chip: npt.NDArray[np.integer],
    col: npt.NDArray[np.integer],
    row: npt.NDArray[np.integer],
    time: FloatArray,
    col_offset: IntArray,
    row_offset: IntArray,
    window: float,
    radius: int,
    width: int,
    height: int,
) -> tuple[int, IntArray]:
    """Status and cluster number of each time-sorted hit (times and ``window`` in ns).

    Pixel (``chip``, ``col``, ``row``) sits at ``(col + col_offset[chip], row +
    row_offset[chip])`` of a ``width`` x ``height`` grid. The map covers the bounding box
    of the hits (a first pass; for the scanning circle a fraction of the grid, so that it
    stays in cache and needs few fresh pages), padded by ``radius`` on every side so that
    no neighbour look-up needs a bounds test. The field arrays may be strided views of a
    structured array (no copies); fewer than 2^31 hits. As the times are sorted, the
    hits within the window of hit ``i`` are those from a start index that only moves
    forward: a hit index compare replaces the time test.

    Each map cell holds ``hit << 32 | root``: the latest hit of the pixel and the root of its
    set when it was written (roots only change by linking a root to another, so the root
    of a hit is that of the root it was written with). Most hits find that all their
    recent neighbours carry one root: they are all in that root's set, which hit ``i``
    joins, without a branch per neighbour (no mispredictions on which neighbours are
    recent). Otherwise (possibly several sets to merge) the union-find step runs on the
    recent neighbours and rewrites the roots in their cells.
    Every parent link points to an earlier hit, so one forward pass turns the links into
    the labels, in place. The kernel checks its input as it goes: status 0 is success, 1 a
    time below the one before (or NaN), 2 a chip without offsets; the labels are then
    unusable.
    """
    n = time.shape[0]
    n_chips = col_offset.shape[0]
    first_col, last_col, first_row, last_row = width, 0, height, 0  # the hits' bounding box
    for i in range(n):
        k = min(np.int64(chip[i]), n_chips - 1)  # bad chips are reported in the main loop
        first_col = min(first_col, np.int64(col[i]) + col_offset[k])
        last_col = max(last_col, np.int64(col[i]) + col_offset[k])
        first_row = min(first_row, np.int64(row[i]) + row_offset[k])
        last_row = max(last_row, np.int64(row[i]) + row_offset[k])
    span = max(last_row - first_row + 1, 0) + 2 * radius
    latest = np.full((max(last_col - first_col + 1, 0) + 2 * radius) * span, -1, dtype=np.int64)
    side = 2 * radius + 1
    around = np.empty(side * side, dtype=np.int64)  # cell offsets of the neighbourhood
    for a in range(side):
        for b in range(side):
            around[a * side + b] = (a - radius) * span + b - radius
    parent = np.arange(n)  # an earlier hit of the set (or the hit itself: a root)
    no_root = np.int64(1) << 40  # above any root
    no_hit = np.int64(-1)  # below any root
    low = np.int64(0xFFFFFFFF)
    oldest = 0  # earliest hit within the window of hit i (times sorted: a sliding start)
    for i in range(n):
        t = time[i]
        if i > 0 and not t >= time[i - 1]:
            return 1, parent
        k = chip[i]
        if k >= n_chips:
            return 2, parent
        while t - time[oldest] > window:
            oldest += 1
        cell = (np.int64(col[i]) + col_offset[k] - first_col + radius) * span
        cell += np.int64(row[i]) + row_offset[k] - first_row + radius
        least = no_root  # smallest and largest root of the recent neighbours
        most = no_hit
        recent_from = np.int64(oldest) << 32  # entries of recent hits are >= this
        for a in range(around.shape[0]):
            entry = latest[cell + around[a]]
            recent = entry >= recent_from  # not for empty cells (-1)
            least = min(least, entry & low if recent else no_root)
            most = max(most, entry & low if recent else no_hit)
        root = i  # stays when no neighbour is recent: hit i starts a set
        if most >= 0 and least == most:  # one set: its root is that of the common root
            root = _find(parent, int(least))
            parent[i] = root
        elif most >= 0:
            for a in range(around.shape[0]):
                other = latest[cell + around[a]] >> 32
                if other >= oldest:
                    other = _find(parent, other)
                    if other < root:  # the earlier hit stays the root: numbering by first hit
                        parent[root] = other
                        root = other
                    elif other > root:
                        parent[other] = root
            for a in range(around.shape[0]):  # their sets are one now: refresh the roots
                entry = latest[cell + around[a]]
                if entry >> 32 >= oldest:
                    latest[cell + around[a]] = (entry & ~low) | root
        latest[cell] = (np.int64(i) << 32) | root
    count = 0
    for i in range(n):  # parents are earlier hits, already turned into their set's label
        step = parent[i]
        if step == i:
            parent[i] = count
            count += 1
        else:
            parent[i] = parent[step]
    return 0, parent


def grid_offsets(config: PixelAsicConfig) -> tuple[IntArray, IntArray, int, int]:
    """Column and row offsets of each chip on one pixel grid spanning the layout.

    Chip corners are rounded to whole pixels, so chips that abut in the layout are
    neighbours on the grid and clusters across their edge are joined.

    Returns
    -------
    col_offset, row_offset : ndarray of int64, shape (n_chips,)
    width, height : int
        Grid size, pixels.
    """
    corners = np.asarray(config.chips, dtype=np.float64)
    steps = np.rint((corners - corners.min(axis=0)) / PITCH).astype(np.int64)
    width, height = (int(v) + N_PIXELS for v in steps.max(axis=0))
    return steps[:, 0], steps[:, 1], width, height


@kernel()
def _sum_kernel(
    labels: IntArray,
    n_clusters: int,
    col: FloatArray,
    row: FloatArray,
    tot: IntArray,
    time: FloatArray,
) -> tuple[FloatArray, FloatArray, IntArray, IntArray, IntArray, FloatArray, IntArray]:
    """Per cluster: ToT-weighted sums of pixel-centre columns and rows (global pixel units),
    ToT sum and max, size, earliest time, and the hit of largest ToT."""
    wcol = np.zeros(n_clusters)
    wrow = np.zeros(n_clusters)
    tot_sum = np.zeros(n_clusters, dtype=np.int64)
    tot_max = np.full(n_clusters, -1, dtype=np.int64)
    size = np.zeros(n_clusters, dtype=np.int64)
    first = np.full(n_clusters, np.inf)
    brightest = np.zeros(n_clusters, dtype=np.int64)
    for i in range(labels.shape[0]):
        k = labels[i]
        wcol[k] += tot[i] * (col[i] + 0.5)
        wrow[k] += tot[i] * (row[i] + 0.5)
        tot_sum[k] += tot[i]
        size[k] += 1
        if tot[i] > tot_max[k]:
            tot_max[k] = tot[i]
            brightest[k] = i
        first[k] = min(first[k], time[i])
    return wcol, wrow, tot_sum, tot_max, size, first, brightest


def _check_fields(hits: npt.NDArray[np.void]) -> None:
    missing = {"chip", "col", "row", "tot", "time"} - set(hits.dtype.names or ())
    if missing:
        msg = f"hits need the fields chip, col, row, tot, time; missing {sorted(missing)}"
        raise ReadoutValueError(msg)


def _hit_columns(
    hits: npt.NDArray[np.void],
) -> tuple[IntArray, IntArray, IntArray, IntArray, FloatArray]:
    _check_fields(hits)
    time = np.asarray(hits["time"], dtype=np.float64)
    if not np.all(np.isfinite(time)):
        msg = "hit times must be finite (ns)"
        raise ReadoutValueError(msg)
    return (
        hits["chip"].astype(np.int64),
        hits["col"].astype(np.int64),
        hits["row"].astype(np.int64),
        hits["tot"].astype(np.int64),
        time,
    )


@kernel()
def _count_digits(packed: IntArray, shift: int, mask: int) -> IntArray:
    """Counts of each digit ``(packed >> shift) & mask`` in the first and the second half
    of ``packed`` (shape (2, mask + 1); the second half holds the middle element)."""
    counts = np.zeros((2, mask + 1), dtype=np.int64)
    half = packed.shape[0] // 2
    for i in range(packed.shape[0]):
        counts[np.int64(i >= half), (packed[i] >> shift) & mask] += 1
    return counts


@kernel()
def _scatter(
    packed: IntArray, shift: int, mask: int, starts: IntArray, out: IntArray, keep: int
) -> None:
    """One stable counting-sort pass on the digit ``(packed >> shift) & mask``.

    Element ``i`` of the first (``starts[0]``) or second half (``starts[1]``, see
    :func:`_count_digits`) goes to ``out[starts[half, digit]]``, which then advances;
    what goes is ``packed[i] & keep``. The halves go side by side in one loop: two
    independent chains of slot updates (one chain stalls on each slot's store).
    """
    n = packed.shape[0]
    half = n // 2
    for i in range(half):
        first = packed[i]
        second = packed[half + i]
        digit = (first >> shift) & mask
        at = starts[0, digit]
        starts[0, digit] = at + 1
        out[at] = first & keep
        digit = (second >> shift) & mask
        at = starts[1, digit]
        starts[1, digit] = at + 1
        out[at] = second & keep
    if n % 2:
        value = packed[n - 1]
        out[starts[1, (value >> shift) & mask]] = value & keep


@kernel()
def _time_order_kernel(time: FloatArray, step: float) -> tuple[int, IntArray]:
    """Status and stable time order of ``time`` (ns, may be a strided view), by LSD radix
    sort of the integers ``k`` with ``time == t_min + k * step`` (``step`` in ns).

    Each hit is one int64 ``k << b | i`` (``b`` bits for the index ``i``), so that a pass
    moves 8 bytes per hit; the passes sort on the digits of ``k`` only, and the hits start
    in index order, so equal ``k`` keep it (stable). Status 1 (order unusable) when a time
    is not finite, a time is not exactly on the grid, or ``k`` and ``i`` need more than 62
    bits together (spans of hours). On the grid, ``k`` is a strictly increasing function
    of the time (equal times, ``-0.0`` and ``0.0`` included, get equal ``k``), so the
    stable order of ``k`` is the stable order of the times.
    """
    n = time.shape[0]
    packed = np.empty(n, dtype=np.int64)
    if n == 0:
        return 0, packed
    copy = packed.view(np.float64)  # the times, contiguous, until the keys replace them
    t_min = time[0]
    t_max = time[0]
    finite = True
    for i in range(n):
        t = time[i]
        copy[i] = t
        finite &= t - t == 0.0
        t_min = min(t_min, t)
        t_max = max(t_max, t)
    index_bits = 1
    while n >> index_bits:
        index_bits += 1
    inverse = 1.0 / step
    if not (finite and (t_max - t_min) * inverse < 2.0 ** (62 - index_bits)):
        return 1, packed
    bits = 0
    while np.int64((t_max - t_min) * inverse + 0.5) >> bits:
        bits += 1
    widest = min(max(index_bits + 1, 8), 16)  # digits of up to 16 bits, fewer for few hits
    passes = max((bits + widest - 1) // widest, 1)
    width = (bits + passes - 1) // passes
    mask = (1 << width) - 1
    exact = True
    for i in range(n):
        t = copy[i]
        k = np.int64((t - t_min) * inverse + 0.5)  # t >= t_min: rounds to nearest
        exact &= k * step + t_min == t
        packed[i] = (k << index_bits) | i
    if not exact:
        return 1, packed
    if bits == 0:
        return 0, np.arange(n)  # all times equal
    other = np.empty(n, dtype=np.int64)
    starts = np.empty((2, mask + 1), dtype=np.int64)
    for p in range(passes):
        last = p == passes - 1
        keep = (1 << index_bits) - 1 if last else -1
        shift = index_bits + p * width
        counts = _count_digits(packed, shift, mask)
        total = counts[0] + counts[1]
        starts[0] = np.cumsum(total) - total
        starts[1] = starts[0] + counts[0]
        _scatter(packed, shift, mask, starts, other, keep)
        packed, other = other, packed
    return 0, packed


def time_order(hits: npt.NDArray[np.void]) -> IntArray:
    """Stable order of hits by time (the input order of :func:`label_clusters`).

    Equal to ``np.argsort(hits["time"], kind="stable")``; a radix sort when the times lie
    on the 1.5625 ns grid of decoded hits, numpy's sort otherwise.
    """
    time = np.asarray(hits["time"], dtype=np.float64)
    status, order = _time_order_kernel(time, FTOA_STEP)
    if status != 0:
        return np.argsort(time, kind="stable").astype(np.int64)
    return order


def sort_by_time(hits: npt.NDArray[np.void]) -> npt.NDArray[np.void]:
    """The hits in :func:`time_order`, equal to ``hits[time_order(hits)]``.

    Faster for structured arrays: the records are gathered as opaque ``itemsize``-byte
    blocks, which numpy copies several times faster than records with fields.
    """
    records = np.ascontiguousarray(hits)
    blocks = records.view(np.dtype((np.void, records.dtype.itemsize)))
    return np.take(blocks, time_order(records)).view(records.dtype)


def label_clusters(
    hits: npt.NDArray[np.void],
    *,
    window: float = 250 * ns,
    radius: int = 1,
    config: PixelAsicConfig | None = None,
) -> IntArray:
    """Cluster number of each hit.

    Parameters
    ----------
    hits : structured ndarray, shape (n,)
        Time-sorted hits with fields ``chip, col, row, time`` (ns), e.g. from
        :func:`rfpmt.firmware_models.tpx3.decode_file` after :func:`sort_by_time`.
    window : float
        Largest time difference of neighbouring hits, ns (> 0; covers the time walk).
    radius : int
        Largest column and row distance of neighbours, pixels (1 = touching, 8-connected).
    config : PixelAsicConfig, optional
        Chip layout (default quad): neighbours are found across abutting chips.

    Returns
    -------
    ndarray of int64, shape (n,)
        Cluster numbers 0..n_clusters-1, in the order of the clusters' first hits.

    Raises
    ------
    ReadoutValueError
        If the hits are not sorted by time, a parameter is out of range or there are more
        than :data:`MAX_LABEL_HITS` hits.
    """
    cfg = PixelAsicConfig() if config is None else config
    _check_fields(hits)
    time = hits["time"]
    if not window > 0.0:
        msg = f"window={window!r} ns must be > 0"
        raise ReadoutValueError(msg)
    if not 0 <= radius <= 16:
        msg = f"radius={radius} must be in 0..16 pixels"
        raise ReadoutValueError(msg)
    if len(time) > MAX_LABEL_HITS:
        msg = (
            f"label_clusters takes at most {MAX_LABEL_HITS} hits per call; got {len(time)} "
            "(split the run at a time gap longer than the window)"
        )
        raise ReadoutValueError(msg)
    col_offset, row_offset, width, height = grid_offsets(cfg)
    status, labels = _label_kernel(
        hits["chip"],
        hits["col"],
        hits["row"],
        time,
        col_offset,
        row_offset,
        float(window),
        int(radius),
        width,
        height,
    )
    if status != 0:  # the kernel stopped at bad input: say which, in a fixed order
        if not np.all(time[1:] >= time[:-1]):  # also false for NaN
            msg = "hits must be sorted by time (and finite): apply time_order() first"
            raise ReadoutValueError(msg)
        chip = int(hits["chip"].max())
        msg = f"hits have chip index {chip} but the layout has {cfg.n_chips} chips"
        raise ReadoutValueError(msg)
    return labels


@dataclass(frozen=True)
class TimeWalkCalibration:
    """Time walk measured from data.

    Attributes
    ----------
    by_tot : ndarray, shape (1024,)
        Delay of a pixel with a given ToT relative to the brightest pixel of its cluster, ns.
    """

    by_tot: FloatArray

    def correct(self, hits: npt.NDArray[np.void]) -> FloatArray:
        """Walk-corrected hit times, ns."""
        _, _, _, tot, time = _hit_columns(hits)
        return time - self.by_tot[np.minimum(tot, N_TOT - 1)]


def _grouped_mean(
    keys: IntArray, values: FloatArray, n_keys: int, min_count: int, clip: float
) -> FloatArray:
    """Mean of ``values`` per integer key within ``clip`` of the key's median (NaN where
    fewer than ``min_count`` values).

    The trimmed mean resolves delays below the 1.5625 ns ToA step: the clock phase of the
    hits dithers the digitisation, while the median would stick to a step.
    """
    result = np.full(n_keys, np.nan)
    if len(values) == 0:
        return result
    order = np.lexsort((values, keys))
    keys, values = keys[order], values[order]
    starts = np.searchsorted(keys, np.arange(n_keys), side="left")
    counts = np.searchsorted(keys, np.arange(n_keys), side="right") - starts
    last = len(values) - 1
    median = 0.5 * (
        values[np.clip(starts + (counts - 1) // 2, 0, last)]
        + values[np.clip(starts + counts // 2, 0, last)]
    )
    inside = np.abs(values - median[keys]) <= clip
    n = np.bincount(keys[inside], minlength=n_keys)
    total = np.bincount(keys[inside], weights=values[inside], minlength=n_keys)
    ok = n >= min_count
    result[ok] = total[ok] / n[ok]
    return result


def _fill(values: FloatArray) -> FloatArray:
    """Fill NaNs by linear interpolation, constant beyond the ends."""
    known = np.flatnonzero(np.isfinite(values))
    return np.interp(np.arange(len(values)), known, values[known])


def calibrate_time_walk(
    hits: npt.NDArray[np.void],
    labels: npt.ArrayLike,
    *,
    min_size: int = 3,
    min_count: int = 20,
    clip: float = 10 * ns,
) -> TimeWalkCalibration:
    """Measure the time walk versus ToT from clustered data.

    Parameters
    ----------
    hits : structured ndarray, shape (n,)
        Hits with fields ``chip, col, row, tot, time``.
    labels : array_like of int, shape (n,)
        Cluster numbers from :func:`label_clusters`.
    min_size : int
        Smallest cluster used (>= 2).
    min_count : int
        Fewest pixels for a ToT value to get its own value.
    clip : float
        Delays farther than this from the median of their ToT value are left out of its
        mean (pile-up, merged clusters), ns.

    Returns
    -------
    TimeWalkCalibration

    Raises
    ------
    ReadoutValueError
        If no ToT value has ``min_count`` pixels in clusters of ``min_size`` hits.
    """
    _, col, row, tot, time = _hit_columns(hits)
    label = np.asarray(labels, dtype=np.int64)
    if label.shape != time.shape:
        msg = f"labels must have the shape of hits {time.shape}; got {label.shape}"
        raise ReadoutValueError(msg)
    if min_size < 2:
        msg = f"min_size={min_size} must be >= 2"
        raise ReadoutValueError(msg)
    n_clusters = int(label.max()) + 1 if label.size else 0
    *_, size, _, brightest = _sum_kernel(
        label, n_clusters, col.astype(np.float64), row.astype(np.float64), tot, time
    )
    use = (size[label] >= min_size) & (np.arange(len(label)) != brightest[label])
    delay = time[use] - time[brightest[label[use]]]
    by_tot = _grouped_mean(tot[use], delay, N_TOT, min_count, clip)
    if not np.any(np.isfinite(by_tot)):
        msg = (
            f"no ToT value has {min_count} pixels in clusters of >= {min_size} hits "
            f"({int(use.sum())} usable pixels): too little data for a time-walk calibration"
        )
        raise ReadoutValueError(msg)
    return TimeWalkCalibration(by_tot=_fill(by_tot))


def clusters_from_hits(
    hits: npt.NDArray[np.void],
    labels: npt.ArrayLike,
    config: PixelAsicConfig | None = None,
    calibration: TimeWalkCalibration | None = None,
) -> npt.NDArray[np.void]:
    """Centroids, sizes and times of clusters.

    Parameters
    ----------
    hits : structured ndarray, shape (n,)
        Hits with fields ``chip, col, row, tot, time``.
    labels : array_like of int, shape (n,)
        Cluster numbers from :func:`label_clusters`.
    config : PixelAsicConfig, optional
        Chip layout for the positions in mm (default layout if omitted).
    calibration : TimeWalkCalibration, optional
        Corrections applied to the pixel times before the earliest is taken.

    Returns
    -------
    ndarray of :data:`CLUSTER_DTYPE`, shape (n_clusters,)
    """
    cfg = PixelAsicConfig() if config is None else config
    chip, col, row, tot, time = _hit_columns(hits)
    label = np.asarray(labels, dtype=np.int64)
    if label.shape != time.shape:
        msg = f"labels must have the shape of hits {time.shape}; got {label.shape}"
        raise ReadoutValueError(msg)
    if chip.size and chip.max() >= cfg.n_chips:
        msg = f"hits have chip index {int(chip.max())} but the layout has {cfg.n_chips} chips"
        raise ReadoutValueError(msg)
    corrected = time if calibration is None else calibration.correct(hits)
    n_clusters = int(label.max()) + 1 if label.size else 0
    weight = np.maximum(tot, 1)  # a ToT of 0 (not produced in ToA+ToT mode) still counts
    # sum in global pixel units, so that a cluster spanning two chips averages positions, not
    # raw column numbers of different chips
    corners = np.asarray(cfg.chips, dtype=np.float64) / PITCH
    gcol = corners[chip, 0] + col
    grow = corners[chip, 1] + row
    wcol, wrow, weight_sum, tot_max, size, first, brightest = _sum_kernel(
        label, n_clusters, gcol, grow, weight, corrected
    )
    out = np.empty(n_clusters, dtype=CLUSTER_DTYPE)
    out["chip"] = chip[brightest]
    out["x"] = wcol / weight_sum * PITCH
    out["y"] = wrow / weight_sum * PITCH
    out["col"] = wcol / weight_sum - corners[chip[brightest], 0]
    out["row"] = wrow / weight_sum - corners[chip[brightest], 1]
    out["time"] = first
    out["tot_sum"] = np.bincount(label, weights=tot, minlength=n_clusters).astype(np.int64)
    out["tot_max"] = tot_max
    out["n_hits"] = size
    return out


def cluster_phases(
    clusters: npt.NDArray[np.void], ellipse: SweepEllipse, phase_ref: float = 0.0
) -> FloatArray:
    """Sweep phases in [0, 1) of cluster centroids (``x``, ``y`` in mm)."""
    return phase_from_xy(clusters["x"], clusters["y"], ellipse, phase_ref)


def match_tdc(
    cluster_time: npt.ArrayLike, tdc_time: npt.ArrayLike, window: float = 10 * ns
) -> IntArray:
    """Index of the nearest TDC edge of each cluster, ``-1`` where none is within ``window``.

    Parameters
    ----------
    cluster_time : array_like, shape (n,)
        Cluster times, ns, corrected for any constant offset to the TDC.
    tdc_time : array_like, shape (m,)
        TDC edge times, ns, sorted.
    window : float
        Largest accepted time difference, ns.
    """
    tc = np.asarray(cluster_time, dtype=np.float64)
    td = np.asarray(tdc_time, dtype=np.float64)
    if td.size == 0:
        return np.full(tc.shape, -1, dtype=np.int64)
    if np.any(np.diff(td) < 0.0):
        msg = "tdc_time must be sorted"
        raise ReadoutValueError(msg)
    right = np.clip(np.searchsorted(td, tc), 1, max(td.size - 1, 1))
    left = right - 1
    nearest = np.where(np.abs(td[right] - tc) < np.abs(td[left] - tc), right, left)
    nearest = np.minimum(nearest, td.size - 1)
    return np.where(np.abs(td[nearest] - tc) <= window, nearest, -1).astype(np.int64)


def absolute_times(
    phase: npt.ArrayLike, tdc_time: npt.ArrayLike, period: float, tdc_delay: float = 0.0
) -> FloatArray:
    """Absolute times from the phase on the circle and the RF cycle of the TDC time.

    Parameters
    ----------
    phase : array_like
        Sweep phases in [0, 1) (the phase origin at time 0).
    tdc_time : array_like
        Matched TDC times, ns; their jitter must stay well inside half a period.
    period : float
        RF period, ns.
    tdc_delay : float
        Delay of the TDC edge after the photoelectron, ns.

    Returns
    -------
    ndarray
        :math:`(N + \\Phi) T`, ns.
    """
    phases = np.asarray(phase, dtype=np.float64)
    cycles = resolve_cycles(phases, period, np.asarray(tdc_time, dtype=np.float64) - tdc_delay)
    return (np.asarray(cycles, dtype=np.float64) + phases) * period
