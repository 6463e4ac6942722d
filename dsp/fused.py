"""The fused kernel of the standard chain, on sample-major blocks of waveforms.

baseline -> RF pickup fit and subtraction (or notch) -> recursive shaping -> hits -> CFD or
leading-edge time -> amplitude, charge and flags, in one pass over the data per block.

A block of ``lanes`` waveforms (64-256) is transposed to ``(n_samples, lanes)`` in the working
precision (float32 or float64); every stage then loops over samples outside and waveforms
inside, so the recursions that are sequential in time run side by side for neighbouring
waveforms and LLVM emits SIMD code for them. The block stays in the L2 cache between stages.
Only the hit analysis (:func:`rfpmt.dsp.analysis.analyse_waveform`) runs per waveform, on the
columns of the block. The kernel releases the GIL; :func:`run_fused` spreads blocks over
threads. Results equal the composable chain of :mod:`rfpmt.dsp.pulses` to rounding.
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
from rfpmt.dsp.shaping import sosfilt_block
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
def subtract_baseline(
    block: npt.NDArray[Any],
    xt: npt.NDArray[np.floating[Any]],
    width: int,
    sign: float,
    base: npt.NDArray[np.floating[Any]],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    tile_abs: npt.NDArray[np.floating[Any]],
    partial: npt.NDArray[np.floating[Any]],
) -> None:
    """Transpose ``block`` into ``xt = sign * block.T - base``, tile by tile of :data:`TILE`
    rows (each tile is still in L1 when it is processed); per tile keep ``max |xt|`` and the
    partial sums ``xt cos``, ``xt sin``, ``xt`` of the RF fit.

    Parameters
    ----------
    block : ndarray, shape (width, n_samples)
        Raw waveforms (row-major).
    xt : ndarray, shape (n_samples, lanes)
        Sample-major output block.
    width : int
        Lanes in use.
    sign : float
        Polarity factor.
    base : ndarray, shape (lanes,)
        Baseline (after the sign flip).
    cos_w, sin_w : ndarray, shape (n_samples,)
        RF basis in the working precision.
    tile_abs : ndarray, shape (n_tiles, lanes)
        Output: largest ``|xt|`` per tile.
    partial : ndarray, shape (3, n_tiles, lanes)
        Output: per-tile sums of ``xt * cos``, ``xt * sin`` and ``xt``.
    """
    tile_abs[:] = 0.0
    partial[:] = 0.0
    sign_w = xt.dtype.type(sign)
    n_samples = xt.shape[0]
    for t0 in range(0, n_samples, TILE):
        t1 = min(t0 + TILE, n_samples)
        for w in range(width):
            for t in range(t0, t1):
                xt[t, w] = block[w, t]
        j = t0 // TILE
        for t in range(t0, t1):
            c = cos_w[t]
            s = sin_w[t]
            for w in range(width):
                v = sign_w * xt[t, w] - base[w]
                xt[t, w] = v
                # np.fmax, not max(): LLVM turns the conditional update of max() into
                # masked stores (vmaskmovps), microcoded and slow on Zen; fmax is a blend
                tile_abs[j, w] = np.fmax(tile_abs[j, w], abs(v))
                partial[0, j, w] += v * c
                partial[1, j, w] += v * s
                partial[2, j, w] += v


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


@kernel()
def fit_tiles(
    basis: npt.NDArray[np.float64],
    partial: npt.NDArray[np.floating[Any]],
    lane: int,
    good: npt.NDArray[np.bool_],
    sums: npt.NDArray[np.float64],
) -> tuple[float, float, float, bool]:
    """RF fit of one lane from the per-tile sums of the ``good`` tiles (:func:`solve_rf`).

    Parameters
    ----------
    basis : ndarray of float64, shape (6, n_tiles)
        Basis sums per tile (:func:`tile_basis_sums`).
    partial : ndarray, shape (3, n_tiles, lanes)
        Data sums per tile (:func:`subtract_baseline`).
    lane : int
    good : ndarray of bool, shape (n_tiles,)
    sums : ndarray of float64, shape (9,)
        Work space (overwritten).

    Returns
    -------
    a, b, c, ok
        As :func:`rfpmt.dsp.rf_removal.solve_rf`.
    """
    sums[:] = 0.0
    for j in range(good.shape[0]):
        if good[j]:
            for k in range(6):
                sums[k] += basis[k, j]
            for k in range(3):
                sums[6 + k] += partial[k, j, lane]
    return solve_rf(sums)


@kernel()
def subtract_and_shape(
    xt: npt.NDArray[np.floating[Any]],
    yt: npt.NDArray[np.floating[Any]],
    width: int,
    offset: npt.NDArray[np.floating[Any]],
    ca: npt.NDArray[np.floating[Any]],
    cb: npt.NDArray[np.floating[Any]],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    sos: npt.NDArray[np.floating[Any]],
    z1: npt.NDArray[np.floating[Any]],
    z2: npt.NDArray[np.floating[Any]],
    pre_start: int,
    pre_stop: int,
    s1: npt.NDArray[np.float64],
    s2: npt.NDArray[np.float64],
    tile_max: npt.NDArray[np.floating[Any]],
) -> None:
    """Subtract ``offset + ca cos + cb sin`` from ``xt`` in place and shape it into ``yt``.

    In the same pass, sums ``yt`` and ``yt^2`` over the pre-trigger rows into ``s1``, ``s2``
    and keeps the maximum of every lane over tiles of :data:`TILE` rows in ``tile_max``
    (shape ``(ceil(n_samples / TILE), lanes)``), which lets the hit finder skip quiet tiles.
    """
    z1[:] = 0.0
    z2[:] = 0.0
    s1[:] = 0.0
    s2[:] = 0.0
    tile_max[:] = -np.inf
    for t in range(xt.shape[0]):
        c = cos_w[t]
        s = sin_w[t]
        for w in range(width):
            v = xt[t, w] - (offset[w] + ca[w] * c + cb[w] * s)
            xt[t, w] = v
            yt[t, w] = v
        for k in range(sos.shape[0]):
            b0, b1, b2, a1, a2 = sos[k, 0], sos[k, 1], sos[k, 2], sos[k, 4], sos[k, 5]
            for w in range(width):
                v = yt[t, w]
                y = b0 * v + z1[k, w]
                z1[k, w] = b1 * v - a1 * y + z2[k, w]
                z2[k, w] = b2 * v - a2 * y
                yt[t, w] = y
        if pre_start <= t < pre_stop:
            for w in range(width):
                d = float(yt[t, w])
                s1[w] += d
                s2[w] += d * d
        j = t // TILE
        for w in range(width):
            tile_max[j, w] = np.fmax(tile_max[j, w], yt[t, w])  # no masked stores, as above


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
    lanes = xt.shape[1]
    work = xt.dtype.type
    z_rf1 = np.zeros((rf_sos.shape[0], lanes), dtype=xt.dtype)
    z_rf2 = np.zeros((rf_sos.shape[0], lanes), dtype=xt.dtype)
    z1 = np.zeros((sos.shape[0], lanes), dtype=xt.dtype)
    z2 = np.zeros((sos.shape[0], lanes), dtype=xt.dtype)
    n_tiles = (n_samples + TILE - 1) // TILE
    tile_abs = np.zeros((n_tiles, lanes), dtype=xt.dtype)
    partial = np.zeros((3, n_tiles, lanes), dtype=xt.dtype)
    good = np.zeros(n_tiles, dtype=np.bool_)
    quiet = np.zeros(n_tiles, dtype=np.bool_)
    residual = np.zeros(n_tiles)
    solved = np.zeros(9)
    basis = tile_basis_sums(cos_t, sin_t, TILE)
    norm = tile_norms(basis[5])
    base = np.zeros(lanes, dtype=xt.dtype)
    rms = np.zeros(lanes)
    offset = np.zeros(lanes, dtype=xt.dtype)
    ca = np.zeros(lanes, dtype=xt.dtype)
    cb = np.zeros(lanes, dtype=xt.dtype)
    s1 = np.zeros(lanes)
    s2 = np.zeros(lanes)
    tile_max = np.zeros(((n_samples + TILE - 1) // TILE, lanes), dtype=xt.dtype)
    cos_w = cos_t.astype(xt.dtype)
    sin_w = sin_t.astype(xt.dtype)
    n_pre = q.pre_stop - q.pre_start
    sign = work(q.sign)
    before = -(-q.guard_before // TILE)
    after = -(-q.guard_after // TILE)
    for w0 in range(first, last, lanes):
        width = min(lanes, last - w0)
        block = raw[w0 : w0 + width]
        # baseline and noise RMS of the pre-trigger region (row-major, contiguous)
        if q.robust:
            median, sigma = median_mad(block, q.pre_start, q.pre_stop)
            for w in range(width):
                base[w] = sign * median[w]
                rms[w] = sigma[w]
        else:
            for w in range(width):
                level, noise = pre_trigger_stats(block[w], q.pre_start, q.pre_stop)
                base[w] = sign * level
                rms[w] = noise
        for w in range(width):
            offset[w] = 0.0
            ca[w] = 0.0
            cb[w] = 0.0
            status.rf_amplitude[w0 + w] = 0.0
        # transpose to sample-major, baseline subtracted, pulses positive
        if width < lanes:
            xt[:, width:] = 0.0
        subtract_baseline(block, xt, width, q.sign, base, cos_w, sin_w, tile_abs, partial)
        if q.rf_fit:
            # least squares on the tiles away from every excursion, then again without the
            # tiles where the residual's tile sums show a small pulse
            for w in range(width):
                good_tiles(tile_abs[:, w], q.rf_threshold * rms[w], before, after, good)
                a, b, c0, ok = fit_tiles(basis, partial, w, good, solved)
                if ok:
                    for j in range(n_tiles):
                        residual[j] = float(partial[2, j, w]) - (
                            a * basis[3, j] + b * basis[4, j] + c0 * basis[5, j]
                        )
                    if quiet_tiles(residual, norm, good, q.rf_threshold, before, after, quiet):
                        a2, b2, c2, again = fit_tiles(basis, partial, w, quiet, solved)
                        if again:
                            a, b, c0 = a2, b2, c2
                    offset[w] = c0
                    ca[w] = a
                    cb[w] = b
                    status.rf_amplitude[w0 + w] = math.hypot(a, b)
                else:
                    status.flags[w0 + w] |= RF_FIT_FAILED
        if rf_sos.shape[0] > 0:
            sosfilt_block(rf_sos, xt, z_rf1, z_rf2)
        subtract_and_shape(
            xt,
            yt,
            width,
            offset,
            ca,
            cb,
            cos_w,
            sin_w,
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
            status.baseline[i] = q.sign * (float(base[w]) + float(offset[w]))
            status.rms[i] = rms[w]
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
