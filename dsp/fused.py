"""The fused kernel of the standard chain, on blocks of waveforms.

baseline -> RF pickup fit and subtraction (or notch) -> recursive shaping -> hits -> CFD or
leading-edge time -> amplitude, charge and flags. Per block of ``lanes`` waveforms (64-256):

1. row by row (contiguous, vectorised along time): pre-trigger mean and RMS, then for the RF
   fit (:func:`fit_block`) the per-tile sums and maxima of the baseline-subtracted samples
   and the record sums of their products with the RF basis (:func:`row_sums`); the fit over
   the pulse-free tiles takes the few left-out tiles off those totals (:func:`drop_tiles`);
   the tile masks are found for all lanes of the block at once;
2. sample-major (:func:`transpose_and_shape`): the raw block is transposed a few rows at a
   time (:func:`transpose_group`) into ``(n_samples, lanes)`` in the working precision
   (float32 or float64) and, while those rows are in L1, corrected and shaped with samples
   outside and waveforms inside, so the recursions that are sequential in time run side by
   side for neighbouring waveforms and LLVM emits SIMD code for them;
3. per waveform: the hit analysis (:func:`rfpmt.dsp.analysis.analyse_waveform`) on the
   columns of the block, skipping the tiles whose maximum is below the arm threshold.

The kernel releases the GIL; :func:`run_fused` spreads blocks over threads. Results equal the
composable chain of :mod:`rfpmt.dsp.pulses` to rounding.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rfpmt.dsp.analysis import AnalysisParams, HitSlots, WaveformStatus, allocate, analyse_waveform
from rfpmt.dsp.baseline import median_mad
from rfpmt.dsp.flags import RF_FIT_FAILED
from rfpmt.dsp.rf_removal import MASK_TILE, good_tiles, quiet_tiles, solve_rf, tile_norms
from rfpmt.dsp.shaping import sosfilt_row
from rfpmt.numba_config import kernel

if TYPE_CHECKING:
    from rfpmt.dsp.chain import Resolved


TILE = MASK_TILE
"""Rows per tile: of the RF-fit mask and of the per-lane maxima that let the hit finder skip
quiet stretches."""


class BlockParams(NamedTuple):
    """Scalars of the pre-analysis stages of the fused kernel (samples, noise-RMS units)."""

    sign: float
    """Polarity: raw samples are multiplied by this so that pulses are positive."""
    pre_start: int
    """First sample of the pre-trigger region."""
    pre_stop: int
    """End (exclusive) of the pre-trigger region."""
    robust: bool
    """Median/MAD baseline (True) or mean/std (False)."""
    rf_fit: bool
    """Fit and subtract the RF pickup."""
    rf_threshold: float
    """Excursion threshold of the pulse-free mask (raw noise RMS)."""
    guard_before: int
    """Samples masked before an excursion."""
    guard_after: int
    """Samples masked after an excursion."""


@kernel(fastmath=True)
def pre_trigger_stats(row: npt.NDArray[Any], start: int, stop: int) -> tuple[float, float]:
    """Mean and standard deviation (``n - 1``) of ``row[start:stop]``, vectorised sums.

    Sums run relative to the first sample of the window (no cancellation for large offsets);
    ``fastmath`` lets LLVM reorder them into SIMD partial sums (results equal
    :func:`rfpmt.dsp.baseline.mean_rms` to rounding).
    """
    ref = float(row[start])
    s1 = 0.0
    s2 = 0.0
    for t in range(start, stop):
        d = float(row[t]) - ref
        s1 += d
        s2 += d * d
    count = stop - start
    mean = s1 / count
    return ref + mean, math.sqrt(max(s2 - s1 * mean, 0.0) / (count - 1))


@kernel()
def tile_basis_sums(
    cos_t: npt.NDArray[np.float64], sin_t: npt.NDArray[np.float64], tile: int
) -> npt.NDArray[np.float64]:
    """Sums of ``cos^2, cos sin, sin^2, cos, sin, 1`` over every tile of ``tile`` samples.

    Returns
    -------
    ndarray of float64, shape (6, n_tiles)
    """
    n = cos_t.shape[0]
    sums = np.zeros((6, (n + tile - 1) // tile))
    for t in range(n):
        j = t // tile
        c = cos_t[t]
        s = sin_t[t]
        sums[0, j] += c * c
        sums[1, j] += c * s
        sums[2, j] += s * s
        sums[3, j] += c
        sums[4, j] += s
        sums[5, j] += 1.0
    return sums


@kernel(fastmath=True)
def row_sums(
    row: npt.NDArray[Any],
    sign: float,
    base: float,
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    tile_sum: npt.NDArray[np.float64],
    tile_abs: npt.NDArray[np.float64],
) -> tuple[float, float]:
    """Sums of one raw waveform for the RF fit, in one pass along the (contiguous) row.

    With ``v = sign * row - base`` (in the precision of ``cos_w`` for int16 and float32
    samples; numba's promotion makes it float64 for wider ones): per tile of :data:`TILE`
    samples the sum of ``v`` and the largest ``|v|``; over the whole record the sums of
    ``v cos`` and ``v sin``. The fit over the pulse-free tiles subtracts the left-out tiles
    from these totals (:func:`drop_tiles`), so no per-tile products are needed.

    Parameters
    ----------
    row : ndarray, shape (n_samples,)
        Raw samples.
    sign, base : float
        Polarity factor and baseline (after the sign flip), input units.
    cos_w, sin_w : ndarray, shape (n_samples,)
        RF basis in the working precision.
    tile_sum, tile_abs : ndarray of float64, shape (n_tiles,)
        Output: per-tile sum of ``v`` and largest ``|v|``.

    Returns
    -------
    sum_c, sum_s : float
        ``sum(v cos)`` and ``sum(v sin)`` over the record.
    """
    work = cos_w.dtype.type
    sign_w = work(sign)
    base_w = work(base)
    n = row.shape[0]
    whole = n // TILE
    for j in range(whole):  # whole tiles: a constant trip count that LLVM unrolls
        s = work(0.0)
        m = work(0.0)
        for k in range(TILE):
            v = sign_w * row[j * TILE + k] - base_w
            s += v
            m = max(m, abs(v))
        tile_sum[j] = s
        tile_abs[j] = m
    if whole < tile_sum.shape[0]:  # the ragged last tile, in a loop of its own
        s = work(0.0)
        m = work(0.0)
        for t in range(whole * TILE, n):
            v = sign_w * row[t] - base_w
            s += v
            m = max(m, abs(v))
        tile_sum[whole] = s
        tile_abs[whole] = m
    sum_c = work(0.0)
    sum_s = work(0.0)
    for t in range(n):
        v = sign_w * row[t] - base_w
        sum_c += v * cos_w[t]
        sum_s += v * sin_w[t]
    return float(sum_c), float(sum_s)


@kernel(fastmath=True)
def drop_tiles(
    row: npt.NDArray[Any],
    sign: float,
    base: float,
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    basis: npt.NDArray[np.float64],
    tile_sum: npt.NDArray[np.float64],
    kept: npt.NDArray[np.bool_],
    keep: npt.NDArray[np.bool_],
    sums: npt.NDArray[np.float64],
) -> None:
    """Take the tiles of ``kept`` that are not in ``keep`` out of the RF-fit sums.

    ``sums`` (the 9 sums of :func:`rfpmt.dsp.rf_removal.solve_rf`) holds the sums over the
    tiles of ``kept``; on return, over the tiles of ``kept & keep``. Starting from the record
    totals, the fit over the pulse-free tiles costs only the few left-out tiles (the pulses
    and their guards), whose products are summed here from the raw samples, one loop per run
    of neighbouring tiles; the second fit takes out only the tiles that the first one kept.

    Parameters
    ----------
    row, sign, base, cos_w, sin_w
        As :func:`row_sums`.
    basis : ndarray of float64, shape (6, n_tiles)
        Basis sums per tile (:func:`tile_basis_sums`).
    tile_sum : ndarray of float64, shape (n_tiles,)
        Per-tile sums of ``v`` (:func:`row_sums`).
    kept : ndarray of bool, shape (n_tiles,)
        The tiles that ``sums`` holds now (all of them for the record totals).
    keep : ndarray of bool, shape (n_tiles,)
        The tiles to keep; those of ``kept`` outside it are taken out.
    sums : ndarray of float64, shape (9,)
        Updated in place.
    """
    work = cos_w.dtype.type
    sign_w = work(sign)
    base_w = work(base)
    n = row.shape[0]
    n_tiles = keep.shape[0]
    j = 0
    while j < n_tiles:
        if keep[j] or not kept[j]:
            j += 1
            continue
        first = j  # a run of tiles to take out: its products in one loop
        while j < n_tiles and kept[j] and not keep[j]:
            for k in range(6):
                sums[k] -= basis[k, j]
            sums[8] -= tile_sum[j]
            j += 1
        sum_c = work(0.0)
        sum_s = work(0.0)
        for t in range(first * TILE, min(j * TILE, n)):
            v = sign_w * row[t] - base_w
            sum_c += v * cos_w[t]
            sum_s += v * sin_w[t]
        sums[6] -= sum_c
        sums[7] -= sum_s


GROUP = 4
"""Rows (samples) per transposed group of :func:`transpose_and_shape`."""

_LOW16 = np.uint64(0x0000FFFF0000FFFF)
_HIGH16 = np.uint64(0xFFFF0000FFFF0000)
_LOW32 = np.uint64(0x00000000FFFFFFFF)
_HIGH32 = np.uint64(0xFFFFFFFF00000000)


@kernel(inline="always")
def transpose_group(
    block: npt.NDArray[Any],
    stage: npt.NDArray[Any],
    words: npt.NDArray[np.uint64],
    out: npt.NDArray[np.uint64],
    width: int,
    t0: int,
) -> int:
    """Copy ``block[:width, t0:t0 + GROUP]`` transposed into ``stage[:GROUP, :width]``.

    Two-byte samples (int16, uint16) of records whose length is a multiple of 4 move as
    64-bit words (``words``, made once per block by the caller): four lanes of four samples
    are read as four words, transposed with shifts and masks, and written as four words (LLVM
    leaves a plain element-wise transpose scalar: one load, convert and store per sample).
    Other dtypes, the last lanes and a short last group take plain loops.

    Parameters
    ----------
    block : ndarray, shape (width, n_samples)
        Raw waveforms (row-major).
    stage : ndarray, shape (GROUP, lanes8), dtype of ``block``
        Output rows; ``lanes8 >= width`` lanes, rows of whole 64-bit words.
    words : ndarray of uint64, shape (width, n_samples / 4) or (0, 0)
        ``block.view(np.uint64)`` for two-byte samples and ``n_samples % 4 == 0``, else empty
        (element-wise path).
    out : ndarray of uint64
        ``stage.view(np.uint64)``.
    width : int
        Lanes in use.
    t0 : int
        First sample of the group.

    Returns
    -------
    int
        Rows copied (``GROUP``, or fewer at the end of the record).
    """
    n_samples = block.shape[1]
    rows: int = min(GROUP, n_samples - t0)
    first = 0
    if words.shape[0] > 0:
        q = t0 // 4
        s16 = np.uint64(16)
        s32 = np.uint64(32)
        for p in range(width // 4):
            w0 = 4 * p
            r0 = words[w0, q]
            r1 = words[w0 + 1, q]
            r2 = words[w0 + 2, q]
            r3 = words[w0 + 3, q]
            # sample k of lane i sits in bits 16 k of r_i; swap 16-bit, then 32-bit fields
            a0 = (r0 & _LOW16) | ((r1 & _LOW16) << s16)  # samples 0, 2 of lanes 0, 1
            a1 = ((r0 >> s16) & _LOW16) | (r1 & _HIGH16)  # samples 1, 3 of lanes 0, 1
            a2 = (r2 & _LOW16) | ((r3 & _LOW16) << s16)
            a3 = ((r2 >> s16) & _LOW16) | (r3 & _HIGH16)
            out[0, p] = (a0 & _LOW32) | (a2 << s32)
            out[1, p] = (a1 & _LOW32) | (a3 << s32)
            out[2, p] = (a0 >> s32) | (a2 & _HIGH32)
            out[3, p] = (a1 >> s32) | (a3 & _HIGH32)
        first = width // 4 * 4
    for w in range(first, width):
        for k in range(rows):
            stage[k, w] = block[w, t0 + k]
    return rows


@kernel()
def transpose_buffers(
    raw: npt.NDArray[Any], lanes: int
) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """Work arrays of :func:`transpose_and_shape` for blocks of ``lanes`` rows of ``raw``.

    Returns
    -------
    stage : ndarray, shape (GROUP, lanes8), dtype of ``raw``
        Transposed rows; ``lanes`` rounded up to a multiple of 8, so that its rows are whole
        64-bit words for any dtype.
    padded : ndarray, shape (lanes, n_samples + one cache line), dtype of ``raw``
        For :func:`copy_rows`: rows of a power-of-two length (1024 int16 = 2 KB) map the same
        sample of every waveform to two L1 sets, so a transpose reading a few samples of all
        rows at a time straight from ``raw`` misses L1 on almost every load.
    """
    stage = np.empty((GROUP, -(-lanes // 8) * 8), dtype=raw.dtype)
    padded = np.empty((lanes, raw.shape[1] + 64 // raw.itemsize), dtype=raw.dtype)
    return stage, padded


@kernel(inline="always")
def copy_rows(block: npt.NDArray[Any], padded: npt.NDArray[Any]) -> None:
    """Copy ``block`` (``width`` rows of ``n_samples``) into ``padded[:width, :n_samples]``.

    ``padded`` has longer rows (:func:`transpose_buffers`), so that the same sample of
    neighbouring rows falls in different L1 sets for :func:`transpose_and_shape`.
    """
    for w in range(block.shape[0]):
        for t in range(block.shape[1]):
            padded[w, t] = block[w, t]


@kernel(fastmath={"contract"})
def transpose_and_shape(
    block: npt.NDArray[Any],
    stage: npt.NDArray[Any],
    xt: npt.NDArray[np.floating[Any]],
    yt: npt.NDArray[np.floating[Any]],
    width: int,
    sign: float,
    level: npt.NDArray[np.floating[Any]],
    ca: npt.NDArray[np.floating[Any]],
    cb: npt.NDArray[np.floating[Any]],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    rf_sos: npt.NDArray[np.floating[Any]],
    zr1: npt.NDArray[np.floating[Any]],
    zr2: npt.NDArray[np.floating[Any]],
    sos: npt.NDArray[np.floating[Any]],
    z1: npt.NDArray[np.floating[Any]],
    z2: npt.NDArray[np.floating[Any]],
    pre_start: int,
    pre_stop: int,
    s1: npt.NDArray[np.float64],
    s2: npt.NDArray[np.float64],
    tile_max: npt.NDArray[np.floating[Any]],
) -> None:
    """Transpose the raw ``block`` and run the sample-major stages on it, a few rows at a time.

    ``xt = sign * block.T - (level + ca cos + cb sin)``, then the notch sections ``rf_sos``
    in place on ``xt`` (none with the RF fit), then the shaping sections ``sos`` into ``yt``.
    In the same pass, sums ``yt`` and ``yt^2`` over the pre-trigger rows into ``s1``, ``s2``
    and keeps the maximum of every lane over tiles of :data:`TILE` rows in ``tile_max``
    (shape ``(ceil(n_samples / TILE), lanes)``), which lets the hit finder skip quiet tiles.
    Each group of :data:`GROUP` rows is transposed from the raw rows (a copy of the block with
    padded rows, still in the cache, see :func:`fused_chain`) into ``stage``
    (:func:`transpose_group`) and processed while it is in L1.

    Parameters
    ----------
    block : ndarray, shape (width, n_samples)
        Raw waveforms (rows contiguous).
    stage : ndarray, shape (GROUP, lanes8), dtype of ``block``
        Work rows of the transpose (:func:`transpose_buffers`).
    xt, yt : ndarray, shape (n_samples, lanes)
        Output blocks: corrected unshaped and shaped samples (lanes ``>= width``).
    width : int
        Lanes in use.
    sign : float
        Polarity factor.
    level, ca, cb : ndarray, shape (lanes,)
        Baseline plus fitted offset, and the fitted cosine and sine amplitudes.
    cos_w, sin_w : ndarray, shape (n_samples,)
        RF basis in the working precision.
    rf_sos, sos : ndarray, shape (n_sections, 6)
        Notch sections (may be empty) and shaping sections.
    zr1, zr2, z1, z2 : ndarray, shape (n_sections, lanes)
        Filter states (reset here).
    pre_start, pre_stop : int
        Pre-trigger rows of the shaped noise sums.
    s1, s2 : ndarray of float64, shape (lanes,)
        Output sums.
    tile_max : ndarray, shape (n_tiles, lanes)
        Output tile maxima of ``yt``.
    """
    zr1[:] = 0.0
    zr2[:] = 0.0
    z1[:] = 0.0
    z2[:] = 0.0
    s1[:] = 0.0
    s2[:] = 0.0
    tile_max[:] = -np.inf
    sign_w = yt.dtype.type(sign)
    n_samples = yt.shape[0]
    work = yt.dtype.type
    fast = block.itemsize == 2 and n_samples % 4 == 0
    words = block.view(np.uint64) if fast else np.empty((0, 0), np.uint64)
    out = stage.view(np.uint64)
    for t0 in range(0, n_samples, GROUP):
        rows = transpose_group(block, stage, words, out, width, t0)
        for r in range(GROUP):  # a constant trip count, unrolled
            if r == rows:
                break
            t = t0 + r
            c = cos_w[t]
            s = sin_w[t]
            for w in range(width):
                xt[t, w] = sign_w * work(stage[r, w]) - (level[w] + ca[w] * c + cb[w] * s)
            sosfilt_row(rf_sos, xt, t, width, zr1, zr2)
            for w in range(width):
                yt[t, w] = xt[t, w]
            sosfilt_row(sos, yt, t, width, z1, z2)
            if pre_start <= t < pre_stop:
                for w in range(width):
                    d = float(yt[t, w])
                    s1[w] += d
                    s2[w] += d * d
            j = t // TILE
            for w in range(width):
                tile_max[j, w] = np.fmax(tile_max[j, w], yt[t, w])  # no masked stores


class FitScratch(NamedTuple):
    """Work arrays of :func:`fit_block`, tile-major: one waveform per column (a lane)."""

    tile_sum: npt.NDArray[np.float64]
    """``(n_tiles, lanes)``: per-tile sums of the baseline-subtracted samples."""
    tile_abs: npt.NDArray[np.float64]
    """``(n_tiles, lanes)``: per-tile largest ``|v|``."""
    residual: npt.NDArray[np.float64]
    """``(n_tiles, lanes)``: per-tile sums of the first fit's residual."""
    good: npt.NDArray[np.bool_]
    """``(n_tiles, lanes)``: tiles of the first fit."""
    quiet: npt.NDArray[np.bool_]
    """``(n_tiles, lanes)``: tiles of the second fit."""
    every: npt.NDArray[np.bool_]
    """``(n_tiles, lanes)``: all true (the record totals)."""
    row_sum: npt.NDArray[np.float64]
    """``(n_tiles,)``: :func:`row_sums` output of one waveform."""
    row_abs: npt.NDArray[np.float64]
    """``(n_tiles,)``: :func:`row_sums` output of one waveform."""
    threshold: npt.NDArray[np.float64]
    """``(lanes,)``: excursion thresholds (input units)."""
    narrowed: npt.NDArray[np.bool_]
    """``(lanes,)``: the second mask differs from the first."""
    solved: npt.NDArray[np.float64]
    """``(9, lanes)``: the sums of :func:`rfpmt.dsp.rf_removal.solve_rf`."""
    coefficients: npt.NDArray[np.float64]
    """``(3, lanes)``: output ``a, b, c`` (input units)."""
    ok: npt.NDArray[np.bool_]
    """``(lanes,)``: output, the fit succeeded."""


@kernel()
def fit_scratch(n_tiles: int, lanes: int) -> FitScratch:
    """Allocate a :class:`FitScratch`.

    Parameters
    ----------
    n_tiles, lanes : int
        Tiles per record and waveforms per block.

    Returns
    -------
    FitScratch
    """
    shape = (n_tiles, lanes)
    return FitScratch(
        np.zeros(shape),
        np.zeros(shape),
        np.zeros(shape),
        np.zeros(shape, np.bool_),
        np.zeros(shape, np.bool_),
        np.ones(shape, np.bool_),
        np.zeros(n_tiles),
        np.zeros(n_tiles),
        np.zeros(lanes),
        np.zeros(lanes, np.bool_),
        np.zeros((9, lanes)),
        np.zeros((3, lanes)),
        np.zeros(lanes, np.bool_),
    )


@kernel(inline="always")
def fit_block(
    block: npt.NDArray[Any],
    width: int,
    q: BlockParams,
    base: npt.NDArray[np.float64],
    noise: npt.NDArray[np.float64],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    basis: npt.NDArray[np.float64],
    basis_total: npt.NDArray[np.float64],
    norm: npt.NDArray[np.float64],
    f: FitScratch,
) -> None:
    """RF pickup fit of the ``width`` waveforms of ``block``: least squares on the tiles away
    from every excursion, then again without the tiles where the residual's tile sums show a
    small pulse (the rule of :func:`rfpmt.dsp.rf_removal.fit_pickup`).

    The second fit starts from the sums of the first and takes out only the tiles that the
    second mask leaves out (:func:`drop_tiles`).

    The sums come row by row (:func:`row_sums`, :func:`drop_tiles`); the masks and the
    residual are computed for all lanes at once (:func:`rfpmt.dsp.rf_removal.good_tiles`,
    :func:`rfpmt.dsp.rf_removal.quiet_tiles`).

    Parameters
    ----------
    block : ndarray, shape (width, n_samples)
        Raw waveforms.
    width : int
        Lanes in use.
    q : BlockParams
    base, noise : ndarray of float64, shape (lanes,)
        Baseline after the sign flip, as the working precision holds it, and noise RMS
        (input units).
    cos_w, sin_w : ndarray, shape (n_samples,)
        RF basis in the working precision.
    basis : ndarray of float64, shape (6, n_tiles)
        Basis sums per tile (:func:`tile_basis_sums`).
    basis_total : ndarray of float64, shape (6,)
        Their sums over the record.
    norm : ndarray of float64, shape (2, n_tiles)
        Normalisations of the tile sums (:func:`rfpmt.dsp.rf_removal.tile_norms`).
    f : FitScratch
        Work arrays; ``f.coefficients`` and ``f.ok`` are the result for lanes ``:width``.
    """
    n_tiles = basis.shape[1]
    before = -(-q.guard_before // TILE)
    after = -(-q.guard_after // TILE)
    for w in range(width):
        row = block[w]
        # contiguous outputs (strided ones make row_sums 2.4 times slower), then the columns
        sum_c, sum_s = row_sums(row, q.sign, base[w], cos_w, sin_w, f.row_sum, f.row_abs)
        total = 0.0
        for j in range(n_tiles):
            f.tile_sum[j, w] = f.row_sum[j]
            f.tile_abs[j, w] = f.row_abs[j]
            total += f.row_sum[j]
        for k in range(6):
            f.solved[k, w] = basis_total[k]
        f.solved[6, w] = sum_c
        f.solved[7, w] = sum_s
        f.solved[8, w] = total
        f.threshold[w] = q.rf_threshold * noise[w]
    good_tiles(f.tile_abs, f.threshold, before, after, f.good)
    sign = q.sign
    for w in range(width):
        row, ts, sums = block[w], f.tile_sum[:, w], f.solved[:, w]
        drop_tiles(row, sign, base[w], cos_w, sin_w, basis, ts, f.every[:, w], f.good[:, w], sums)
        a, b, c, ok = solve_rf(sums)
        f.coefficients[0, w] = a
        f.coefficients[1, w] = b
        f.coefficients[2, w] = c
        f.ok[w] = ok
    for j in range(n_tiles):
        for w in range(width):
            f.residual[j, w] = f.tile_sum[j, w] - (
                f.coefficients[0, w] * basis[3, j]
                + f.coefficients[1, w] * basis[4, j]
                + f.coefficients[2, w] * basis[5, j]
            )
    quiet_tiles(f.residual, norm, f.good, q.rf_threshold, before, after, f.quiet, f.narrowed)
    for w in range(width):
        if not (f.ok[w] and f.narrowed[w]):
            continue
        row, ts, sums = block[w], f.tile_sum[:, w], f.solved[:, w]
        drop_tiles(row, sign, base[w], cos_w, sin_w, basis, ts, f.good[:, w], f.quiet[:, w], sums)
        a, b, c, ok = solve_rf(sums)
        if ok:  # else the first fit stands
            f.coefficients[0, w] = a
            f.coefficients[1, w] = b
            f.coefficients[2, w] = c


@kernel()
def fused_chain(
    raw: npt.NDArray[Any],
    q: BlockParams,
    cos_t: npt.NDArray[np.float64],
    sin_t: npt.NDArray[np.float64],
    rf_sos: npt.NDArray[np.floating[Any]],
    sos: npt.NDArray[np.floating[Any]],
    p: AnalysisParams,
    xt: npt.NDArray[np.floating[Any]],
    yt: npt.NDArray[np.floating[Any]],
    slots: HitSlots,
    status: WaveformStatus,
    first: int,
    last: int,
) -> None:
    """Run the standard chain on waveforms ``first:last`` of ``raw``.

    Parameters
    ----------
    raw : ndarray, shape (n_waveforms, n_samples)
        Raw waveforms (int16, float32, float64, ...), input units.
    q : BlockParams
    cos_t, sin_t : ndarray of float64, shape (n_samples,)
        RF basis (unused unless ``q.rf_fit``).
    rf_sos, sos : ndarray, shape (n_sections, 6)
        Notch sections (may be empty) and shaping sections, in the working precision.
    p : AnalysisParams
    xt, yt : ndarray of float32 or float64, shape (n_samples, lanes)
        Work blocks (their dtype is the working precision; contents are overwritten).
    slots : HitSlots
        Output rows ``first:last`` (times in samples, charges in input units times samples).
    status : WaveformStatus
        Output rows ``first:last``.
    first, last : int
        Waveform range.
    """
    n_samples = raw.shape[1]
    lanes = yt.shape[1]
    work = yt.dtype.type
    z_rf1 = np.zeros((rf_sos.shape[0], lanes), dtype=yt.dtype)
    z_rf2 = np.zeros((rf_sos.shape[0], lanes), dtype=yt.dtype)
    z1 = np.zeros((sos.shape[0], lanes), dtype=yt.dtype)
    z2 = np.zeros((sos.shape[0], lanes), dtype=yt.dtype)
    n_tiles = (n_samples + TILE - 1) // TILE
    basis = tile_basis_sums(cos_t, sin_t, TILE)
    basis_total = basis.sum(axis=1)
    norm = tile_norms(basis[5])
    scratch = fit_scratch(n_tiles, lanes)
    centre = np.zeros(lanes)
    spread = np.zeros(lanes)
    base = np.zeros(lanes)
    level = np.zeros(lanes, dtype=yt.dtype)
    ca = np.zeros(lanes, dtype=yt.dtype)
    cb = np.zeros(lanes, dtype=yt.dtype)
    s1 = np.zeros(lanes)
    s2 = np.zeros(lanes)
    tile_max = np.zeros((n_tiles, lanes), dtype=yt.dtype)
    cos_w = cos_t.astype(yt.dtype)
    sin_w = sin_t.astype(yt.dtype)
    stage, padded = transpose_buffers(raw, lanes)
    n_pre = q.pre_stop - q.pre_start
    for w0 in range(first, last, lanes):
        width = min(lanes, last - w0)
        block = raw[w0 : w0 + width]
        copy_rows(block, padded)
        # baseline and noise RMS of the pre-trigger region, then the RF fit: row by row
        if q.robust:
            median, sigma = median_mad(block, q.pre_start, q.pre_stop)
            centre[:width] = median
            spread[:width] = sigma
        else:
            for w in range(width):
                centre[w], spread[w] = pre_trigger_stats(block[w], q.pre_start, q.pre_stop)
        for w in range(width):
            base[w] = float(work(q.sign * centre[w]))  # the baseline as the block stores it
        if q.rf_fit:
            fit_block(
                block, width, q, base, spread, cos_w, sin_w, basis, basis_total, norm, scratch
            )
        for w in range(width):
            i = w0 + w
            offset = 0.0
            a = 0.0
            b = 0.0
            status.rf_amplitude[i] = 0.0
            if q.rf_fit:
                if scratch.ok[w]:
                    a = scratch.coefficients[0, w]
                    b = scratch.coefficients[1, w]
                    offset = scratch.coefficients[2, w]
                    status.rf_amplitude[i] = math.hypot(a, b)
                else:
                    status.flags[i] |= RF_FIT_FAILED
            level[w] = base[w] + offset
            ca[w] = a
            cb[w] = b
            status.baseline[i] = q.sign * (base[w] + offset)
            status.rms[i] = spread[w]
        # sample-major: transpose, subtract, notch, shape
        transpose_and_shape(
            padded[:width, :n_samples],
            stage,
            xt,
            yt,
            width,
            q.sign,
            level,
            ca,
            cb,
            cos_w,
            sin_w,
            rf_sos,
            z_rf1,
            z_rf2,
            sos,
            z1,
            z2,
            q.pre_start,
            q.pre_stop,
            s1,
            s2,
            tile_max,
        )
        for w in range(width):
            i = w0 + w
            mean = s1[w] / n_pre
            shaped = math.sqrt(max(s2[w] - s1[w] * mean, 0.0) / (n_pre - 1))
            status.rms_shaped[i] = shaped
            n, bits = analyse_waveform(
                yt[:, w], xt[:, w], raw[i], shaped, tile_max[:, w], TILE, p, slots, i
            )
            status.n_hits[i] = n
            status.flags[i] |= bits


def block_params(resolved: Resolved) -> BlockParams:
    """The :class:`BlockParams` of a resolved chain."""
    return BlockParams(
        sign=resolved.sign,
        pre_start=resolved.pre_start,
        pre_stop=resolved.pre_stop,
        robust=resolved.robust,
        rf_fit=resolved.rf_fit,
        rf_threshold=resolved.rf_threshold,
        guard_before=resolved.guard_before,
        guard_after=resolved.guard_after,
    )


def default_threads() -> int:
    """Worker threads used when a chain says ``threads = 0``: the CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def run_fused(
    raw: npt.NDArray[Any],
    resolved: Resolved,
    precision: str,
    lanes: int,
    threads: int,
) -> tuple[HitSlots, WaveformStatus]:
    """Run :func:`fused_chain` on every waveform, blocks spread over ``threads`` threads.

    Parameters
    ----------
    raw : ndarray, shape (n_waveforms, n_samples)
        Raw waveforms.
    resolved : Resolved
        The chain resolved for this sample spacing and record length.
    precision : {"float32", "float64"}
        Working precision of the blocks.
    lanes : int
        Waveforms per block.
    threads : int
        Worker threads (>= 1).

    Returns
    -------
    slots, status
        Hit slots (times in samples) and per-waveform status.
    """
    work = np.dtype(precision)
    n_waveforms, n_samples = raw.shape
    slots, status = allocate(n_waveforms, resolved.max_hits)
    if n_waveforms == 0:
        return slots, status
    q = block_params(resolved)
    rf_sos = resolved.rf_sos.astype(work)
    sos = resolved.shaping_sos.astype(work)
    n_blocks = -(-n_waveforms // lanes)
    threads = max(1, min(threads, n_blocks))
    per_thread = -(-n_blocks // threads) * lanes

    def task(first: int) -> None:
        xt = np.empty((n_samples, lanes), dtype=work)
        yt = np.empty((n_samples, lanes), dtype=work)
        last = min(first + per_thread, n_waveforms)
        fused_chain(
            raw,
            q,
            resolved.cos_t,
            resolved.sin_t,
            rf_sos,
            sos,
            resolved.analysis,
            xt,
            yt,
            slots,
            status,
            first,
            last,
        )

    starts = range(0, n_waveforms, per_thread)
    if threads == 1:
        for first in starts:
            task(first)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(task, starts))
    return slots, status
