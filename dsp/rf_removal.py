"""Removal of RF pickup at the known RF frequency.

The deflector's RF (612.25 MHz at MAMI) couples into the anode lines as a sinusoid of fixed
frequency and slowly varying amplitude and phase. Two methods remove it:

* **Least-squares fit** (default): fit ``a cos(w t) + b sin(w t) + c`` to the *pulse-free*
  samples of each waveform and subtract it everywhere. Samples within ``guard_before`` /
  ``guard_after`` of any excursion beyond ``threshold`` from the baseline are left out, so the
  pulses do not pull the fit. It costs a few multiply-adds per sample, adds no ringing and no
  delay, and reports the fitted pickup amplitude ``sqrt(a^2 + b^2)``.

  Small slow pulses (the far contact of a resistive anode for a single photoelectron) stay
  below ``threshold`` sample by sample and would be fitted as pickup, losing part of their
  charge. The fit is therefore done twice (:func:`fit_pickup`): the residual of the first fit
  is summed over tiles of :data:`MASK_TILE` samples and over pairs of neighbouring tiles
  (moving sums that raise the signal-to-noise ratio of a pulse of that width by up to
  ``sqrt(width)``), tiles whose residual sum exceeds ``threshold`` times its noise (estimated
  from the quiet tiles themselves, so correlated noise is accounted for) are left out as well,
  with the same guards, and the fit is repeated (:func:`quiet_tiles`). Where the second fit
  has too few samples the first one is kept.
* **IIR notch** (:func:`rfpmt.dsp.shaping.notch_sos`): a second-order notch run before the
  shaper; cheaper to configure, but it rings for ~Q periods after every pulse. Its residual
  pickup can be measured with :func:`rf_fit` on the notched waveform.

Kernels take 2-D arrays ``(n_waveforms, n_samples)`` and the basis ``cos(w t_k), sin(w t_k)`` of
:func:`rf_basis`; the tile masks (:func:`good_tiles`, :func:`quiet_tiles`) take tile-major
arrays ``(n_tiles, lanes)``, one waveform per column, so that they vectorise across waveforms,
and give masks of 64 tiles per 64-bit word (``(tile_words(n_tiles), lanes)``: bit ``j % 64``
of word ``j // 64`` is tile ``j``; :func:`pack_tiles`, :func:`unpack_tiles`), whose guards
are a few shifts per word (:func:`guard_words`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel
from rfpmt.dsp.errors import DspValueError
from rfpmt.dsp.hitfinding import WORD, tile_words

MASK_TILE = 16
"""Granularity (samples) of the pulse-free mask: excursions exclude whole tiles."""

MIN_FIT_SAMPLES = 16
"""Fewer pulse-free samples than this make the RF fit fail (flag ``RF_FIT_FAILED``)."""

MIN_NOISE_TILES = 4
"""Fewer quiet tiles than this leave the noise of the tile sums unknown: no second fit."""


def rf_basis(
    n_samples: int, dt: float, frequency: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Cosine and sine of the RF phase at every sample, ``cos(2 pi f k dt)``, ``sin(...)``.

    Parameters
    ----------
    n_samples : int
        Samples per waveform.
    dt : float
        Sample spacing (ns).
    frequency : float
        RF frequency in hepunits (``612.25 * MHz``), below the Nyquist frequency ``0.5 / dt``.

    Returns
    -------
    cos_t, sin_t : ndarray of float64, shape (n_samples,)
    """
    if not (math.isfinite(dt) and dt > 0):
        msg = f"dt={dt!r} must be a positive sample spacing (ns)"
        raise DspValueError(msg)
    if not 0 < frequency < 0.5 / dt:
        msg = f"frequency={frequency!r} must lie in (0, {0.5 / dt!r}) (below Nyquist, 1/ns)"
        raise DspValueError(msg)
    phase = 2.0 * np.pi * frequency * dt * np.arange(n_samples)
    return np.cos(phase), np.sin(phase)


@kernel(inline="always")
def has_tile(words: npt.NDArray[np.uint64], j: int, w: int) -> bool:
    """Whether tile ``j`` of lane ``w`` is set in the tile mask ``words``."""
    return bool((words[j // WORD, w] >> np.uint64(j % WORD)) & np.uint64(1))


@kernel()
def pack_tiles(mask: npt.NDArray[np.bool_], words: npt.NDArray[np.uint64]) -> None:
    """The tile mask ``words`` (shape ``(tile_words(n_tiles), lanes)``) of a boolean
    ``mask`` of shape ``(n_tiles, lanes)``."""
    words[:] = 0
    zero = np.uint64(0)
    for j in range(mask.shape[0]):
        bit = np.uint64(1) << np.uint64(j % WORD)
        for w in range(mask.shape[1]):
            words[j // WORD, w] |= bit if mask[j, w] else zero


@kernel()
def unpack_tiles(words: npt.NDArray[np.uint64], n_tiles: int) -> npt.NDArray[np.bool_]:
    """The boolean mask ``(n_tiles, lanes)`` of the tile mask ``words`` (:func:`pack_tiles`)."""
    mask = np.zeros((n_tiles, words.shape[1]), dtype=np.bool_)
    for j in range(n_tiles):
        for w in range(words.shape[1]):
            mask[j, w] = has_tile(words, j, w)
    return mask


@kernel()
def guard_words(
    flags: npt.NDArray[np.uint64],
    n_tiles: int,
    before: int,
    after: int,
    clear: npt.NDArray[np.uint64],
) -> None:
    """Mark the tiles with no flagged tile within ``before`` / ``after`` tiles of them.

    A flagged tile ``j`` rules out the tiles ``j - before`` to ``j + after``, so tile ``k`` is
    clear when no tile of ``k - after`` to ``k + before`` (within the record) is flagged:
    the flags shifted by each of those offsets, across the words, are taken off the mask of
    all ``n_tiles`` tiles. Tile-major, one waveform per column: the loops over the lanes
    are vectorised (64-bit shifts by the same count in every lane).

    Parameters
    ----------
    flags : ndarray of uint64, shape (tile_words(n_tiles), lanes)
        Flagged tiles (bit ``j % 64`` of word ``j // 64``; no bits past ``n_tiles``).
    n_tiles : int
        Tiles per record.
    before, after : int
        Tiles ruled out before and after a flagged tile (>= 0).
    clear : ndarray of uint64, shape (tile_words(n_tiles), lanes)
        Output.
    """
    n_words, lanes = flags.shape
    zero = np.uint64(0)
    for k in range(n_words):
        top = n_tiles - k * WORD
        valid = ~zero if top >= WORD else (np.uint64(1) << np.uint64(top)) - np.uint64(1)
        for w in range(lanes):
            clear[k, w] = valid
        for offset in range(-after, before + 1):  # bit i: the flag of tile 64 k + i + offset
            low = k + offset // WORD
            shift = offset % WORD
            for w in range(lanes):
                a = flags[low, w] if 0 <= low < n_words else zero
                if shift == 0:
                    clear[k, w] &= ~a
                    continue
                b = flags[low + 1, w] if 0 <= low + 1 < n_words else zero
                clear[k, w] &= ~((a >> np.uint64(shift)) | (b << np.uint64(WORD - shift)))


@kernel()
def good_tiles(
    tile_abs: npt.NDArray[Any],
    threshold: npt.NDArray[np.float64],
    before: int,
    after: int,
    good: npt.NDArray[np.uint64],
) -> None:
    """Mark the tiles that lie at least ``before`` / ``after`` tiles from every excursion.

    A tile with ``tile_abs > threshold`` and the ``before`` tiles before and ``after`` tiles
    after it are not good. Tile-major, one waveform per column (a lane): the inner loops run
    over the lanes without branches, for the compiler to vectorise.

    Parameters
    ----------
    tile_abs : ndarray of float, shape (n_tiles, lanes)
        Largest ``|x - baseline|`` per tile (input units).
    threshold : ndarray of float64, shape (lanes,)
        Excursion threshold of each lane (input units).
    before, after : int
        Tiles left out before and after a tile with an excursion (>= 0).
    good : ndarray of uint64, shape (tile_words(n_tiles), lanes)
        Output: the tile mask (:func:`pack_tiles`).
    """
    n_tiles, lanes = tile_abs.shape
    flags = np.zeros((tile_words(n_tiles), lanes), dtype=np.uint64)
    zero = np.uint64(0)
    for j in range(n_tiles):
        bit = np.uint64(1) << np.uint64(j % WORD)
        for w in range(lanes):
            flags[j // WORD, w] |= bit if tile_abs[j, w] > threshold[w] else zero
    guard_words(flags, n_tiles, before, after, good)


@kernel()
def tile_norms(counts: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Normalisations ``1 / sqrt(samples)`` of the tile sums and of the sums of tile pairs.

    Parameters
    ----------
    counts : ndarray of float64, shape (n_tiles,)
        Samples in each tile (> 0).

    Returns
    -------
    ndarray of float64, shape (2, n_tiles)
        Row 0: ``1 / sqrt(counts[j])``; row 1: ``1 / sqrt(counts[j] + counts[j + 1])`` (0 for
        the last tile, which has no pair).
    """
    n = counts.shape[0]
    norm = np.zeros((2, n))
    for j in range(n):
        norm[0, j] = 1.0 / math.sqrt(counts[j])
        if j + 1 < n:
            norm[1, j] = 1.0 / math.sqrt(counts[j] + counts[j + 1])
    return norm


SUM_GROUP = 8
"""Tiles per group of :func:`sums_below` (a constant trip count, unrolled)."""


@kernel()
def sums_below(
    values: npt.NDArray[np.float64],
    cut: npt.NDArray[np.float64],
    total: npt.NDArray[np.float64],
    used: npt.NDArray[np.float64],
) -> None:
    """Add the values below ``cut`` of every lane to its ``total`` and count them in ``used``.

    The tiles run innermost, :data:`SUM_GROUP` at a time, so that a lane's sums stay in
    registers while LLVM vectorises across the lanes; each lane adds its tiles in order.

    Parameters
    ----------
    values : ndarray of float64, shape (n_tiles, lanes)
    cut : ndarray of float64, shape (lanes,)
    total, used : ndarray of float64, shape (lanes,)
        Updated in place (``used`` counts in float64: exact, and one vector width with
        ``total``).
    """
    n_tiles, lanes = values.shape
    whole = n_tiles // SUM_GROUP * SUM_GROUP
    for j0 in range(0, whole, SUM_GROUP):
        for w in range(lanes):
            subtotal = total[w]
            count = used[w]
            for j in range(j0, j0 + SUM_GROUP):
                below = values[j, w] < cut[w]
                subtotal += values[j, w] if below else 0.0
                count += 1.0 if below else 0.0
            total[w] = subtotal
            used[w] = count
    for j in range(whole, n_tiles):
        for w in range(lanes):
            below = values[j, w] < cut[w]
            total[w] += values[j, w] if below else 0.0
            used[w] += 1.0 if below else 0.0


@kernel()
def quiet_tiles(
    residual: npt.NDArray[np.float64],
    norm: npt.NDArray[np.float64],
    good: npt.NDArray[np.uint64],
    threshold: float,
    before: int,
    after: int,
    quiet: npt.NDArray[np.uint64],
    narrowed: npt.NDArray[np.bool_],
) -> None:
    """Narrow the pulse-free tiles with moving sums of the first fit's residual.

    The residual sum of a tile (and of a pair of neighbouring tiles), divided by the square
    root of its sample count, is compared with ``threshold`` times its noise. The noise is
    ``sqrt(pi / 2)`` times the mean absolute normalised sum over the tiles of ``good`` (the
    standard deviation for Gaussian noise, white or not), taken a second time over the tiles
    below 3 times the first estimate so that the small pulses do not inflate it. A tile beyond
    ``threshold`` times the noise, or a pair beyond it of which neither tile is (a pulse split
    by the tile boundary; the last tile pairs with itself), and the tiles within ``before`` /
    ``after`` tiles of it, are left out of ``quiet``.

    Tile-major, one waveform per column (a lane); every column is treated on its own and the
    sums run in tile order, so a column's result does not depend on the other lanes. The inner
    loops run over the lanes without branches, for the compiler to vectorise.

    Parameters
    ----------
    residual : ndarray of float64, shape (n_tiles, lanes)
        Sum of ``x - baseline - (a cos + b sin + c)`` over each tile (input units).
    norm : ndarray of float64, shape (2, n_tiles)
        Normalisations of the sums (:func:`tile_norms`).
    good : ndarray of uint64, shape (tile_words(n_tiles), lanes)
        Tile mask of the first fit (:func:`good_tiles`).
    threshold : float
        Excursion threshold (noise RMS of the sums).
    before, after : int
        Tiles left out before and after an excursion (>= 0).
    quiet : ndarray of uint64, shape (tile_words(n_tiles), lanes)
        Output tile mask: ``good`` without the tiles near an excursion of the sums; equal to
        ``good`` in a lane with fewer than :data:`MIN_NOISE_TILES` good tiles or zero
        residual noise.
    narrowed : ndarray of bool, shape (lanes,)
        Output: True where ``quiet`` holds fewer tiles than ``good``.
    """
    n_tiles, lanes = residual.shape
    scale = math.sqrt(0.5 * math.pi)
    z = np.empty((n_tiles, lanes))  # the normalised sums' magnitudes
    noise_z = np.empty((n_tiles, lanes))  # those of the tiles of good, inf for the others
    for j in range(n_tiles):
        for w in range(lanes):
            magnitude = abs(residual[j, w]) * norm[0, j]
            z[j, w] = magnitude
            noise_z[j, w] = magnitude if has_tile(good, j, w) else math.inf
    total = np.zeros(lanes)
    used = np.zeros(lanes)
    cut = np.full(lanes, math.inf)
    sums_below(noise_z, cut, total, used)
    # again without the tiles beyond 3 times that first estimate (the small pulses); a lane
    # with fewer than MIN_NOISE_TILES good tiles, or with a zero total (a cut at 0), has fewer
    # still in this pass, so its test below is that of both passes
    for w in range(lanes):
        cut[w] = 3.0 * scale * total[w] / max(used[w], 1.0)
    total[:] = 0.0
    used[:] = 0.0
    sums_below(noise_z, cut, total, used)
    # no excursion beyond an infinite limit: the lanes without a noise estimate keep ``good``
    limit = np.empty(lanes)
    for w in range(lanes):
        known = (used[w] >= MIN_NOISE_TILES) & (total[w] != 0.0)
        limit[w] = threshold * scale * total[w] / max(used[w], 1.0) if known else math.inf
    # a pair beyond the limit, neither tile of it beyond: excursions at both tiles
    flags = np.zeros(good.shape, dtype=np.uint64)
    pair_before = np.zeros(lanes, dtype=np.bool_)  # the pair of tiles j - 1 and j
    zero = np.uint64(0)
    for j in range(n_tiles):
        following = min(j + 1, n_tiles - 1)
        bit = np.uint64(1) << np.uint64(j % WORD)
        for w in range(lanes):
            single = z[j, w] > limit[w]
            pair_after = (
                (not single)
                & (z[following, w] <= limit[w])
                & (abs(residual[j, w] + residual[following, w]) * norm[1, j] > limit[w])
            )
            flags[j // WORD, w] |= bit if single | pair_after | pair_before[w] else zero
            pair_before[w] = pair_after
    guard_words(flags, n_tiles, before, after, quiet)
    narrowed[:] = False
    for k in range(good.shape[0]):
        for w in range(lanes):
            kept = good[k, w]
            narrowed[w] |= (kept & ~quiet[k, w]) != zero
            quiet[k, w] &= kept


@kernel()
def pulse_free_mask(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    threshold: npt.NDArray[np.float64],
    guard_before: int,
    guard_after: int,
) -> npt.NDArray[np.bool_]:
    """Mark the samples that lie away from every excursion of the waveform.

    The record is cut into tiles of :data:`MASK_TILE` samples; a tile holding an excursion
    ``|x - baseline| > threshold`` and the tiles within ``guard_before`` / ``guard_after``
    samples (rounded up to whole tiles) before / after it are left out.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms in input units.
    baseline, threshold : ndarray of float64, shape (n_waveforms,)
        Baseline and excursion threshold (input units).
    guard_before, guard_after : int
        Guard lengths in samples.

    Returns
    -------
    ndarray of bool, shape (n_waveforms, n_samples)
        True where the sample may enter the RF fit.
    """
    n, m = x.shape
    n_tiles = (m + MASK_TILE - 1) // MASK_TILE
    before = -(-guard_before // MASK_TILE)
    after = -(-guard_after // MASK_TILE)
    row_peak = np.zeros(n_tiles)
    peak = np.empty((n_tiles, n))
    for i in range(n):
        row_peak[:] = 0.0
        for j in range(m):
            row_peak[j // MASK_TILE] = max(
                row_peak[j // MASK_TILE], abs(float(x[i, j]) - baseline[i])
            )
        peak[:, i] = row_peak
    words = np.empty((tile_words(n_tiles), n), dtype=np.uint64)
    good_tiles(peak, threshold, before, after, words)
    good_tile = unpack_tiles(words, n_tiles)
    row_good = np.empty(n_tiles, dtype=np.bool_)
    good = np.empty((n, m), dtype=np.bool_)
    for i in range(n):
        row_good[:] = good_tile[:, i]
        for j in range(m):
            good[i, j] = row_good[j // MASK_TILE]
    return good


@kernel()
def solve_rf(sums: npt.NDArray[np.float64]) -> tuple[float, float, float, bool]:
    """Solve the 3x3 normal equations of the fit ``a cos + b sin + c``.

    Parameters
    ----------
    sums : ndarray of float64, shape (9,)
        ``[S_cc, S_cs, S_ss, S_c, S_s, S_1, X_c, X_s, X_1]``: sums over the fitted samples of
        the basis products and of the data times ``cos``, ``sin`` and 1.

    Returns
    -------
    a, b, c : float
        Fitted coefficients (input units); zero when the fit fails.
    ok : bool
        False with fewer than :data:`MIN_FIT_SAMPLES` samples or a singular system.
    """
    scc, scs, sss, sc, ss, s1, xc, xs, x1 = (
        sums[0],
        sums[1],
        sums[2],
        sums[3],
        sums[4],
        sums[5],
        sums[6],
        sums[7],
        sums[8],
    )
    m00 = sss * s1 - ss * ss
    m01 = ss * sc - scs * s1
    m02 = scs * ss - sss * sc
    det = scc * m00 + scs * m01 + sc * m02
    if s1 < MIN_FIT_SAMPLES or not abs(det) > 1e-9 * s1 * s1 * s1:
        return 0.0, 0.0, 0.0, False
    m11 = scc * s1 - sc * sc
    m12 = scs * sc - scc * ss
    m22 = scc * sss - scs * scs
    a = (m00 * xc + m01 * xs + m02 * x1) / det
    b = (m01 * xc + m11 * xs + m12 * x1) / det
    c = (m02 * xc + m12 * xs + m22 * x1) / det
    return a, b, c, True


@kernel()
def rf_fit(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    good: npt.NDArray[np.bool_],
    cos_t: npt.NDArray[np.float64],
    sin_t: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Least-squares fit of ``a cos + b sin + c`` to the good samples of ``x - baseline``.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms in input units.
    baseline : ndarray of float64, shape (n_waveforms,)
        Baseline subtracted before the fit (``c`` is the remaining offset).
    good : ndarray of bool, shape (n_waveforms, n_samples)
        Samples that enter the fit (:func:`pulse_free_mask`).
    cos_t, sin_t : ndarray of float64, shape (n_samples,)
        The RF basis (:func:`rf_basis`).

    Returns
    -------
    coefficients : ndarray of float64, shape (n_waveforms, 3)
        ``a, b, c`` per waveform (input units); zeros where the fit failed.
    ok : ndarray of bool, shape (n_waveforms,)
    """
    n, m = x.shape
    coefficients = np.zeros((n, 3))
    ok = np.zeros(n, dtype=np.bool_)
    sums = np.zeros(9)
    for i in range(n):
        sums[:] = 0.0
        for j in range(m):
            if good[i, j]:
                c = cos_t[j]
                s = sin_t[j]
                d = float(x[i, j]) - baseline[i]
                sums[0] += c * c
                sums[1] += c * s
                sums[2] += s * s
                sums[3] += c
                sums[4] += s
                sums[5] += 1.0
                sums[6] += d * c
                sums[7] += d * s
                sums[8] += d
        a, b, c0, fitted = solve_rf(sums)
        coefficients[i, 0] = a
        coefficients[i, 1] = b
        coefficients[i, 2] = c0
        ok[i] = fitted
    return coefficients, ok


@kernel()
def refine_mask(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    good: npt.NDArray[np.bool_],
    coefficients: npt.NDArray[np.float64],
    cos_t: npt.NDArray[np.float64],
    sin_t: npt.NDArray[np.float64],
    threshold: float,
    guard_before: int,
    guard_after: int,
) -> npt.NDArray[np.bool_]:
    """Leave out of a tile mask the small pulses that a first fit left in its residual.

    Sums the residual ``x - baseline - (a cos + b sin + c)`` over tiles of :data:`MASK_TILE`
    samples and narrows the mask with :func:`quiet_tiles`.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms in input units.
    baseline : ndarray of float64, shape (n_waveforms,)
    good : ndarray of bool, shape (n_waveforms, n_samples)
        Mask of the first fit, constant over each tile (:func:`pulse_free_mask`).
    coefficients : ndarray of float64, shape (n_waveforms, 3)
        First fit (:func:`rf_fit`).
    cos_t, sin_t : ndarray of float64, shape (n_samples,)
    threshold : float
        Excursion threshold in noise RMS of the residual sums.
    guard_before, guard_after : int
        Guard lengths in samples.

    Returns
    -------
    ndarray of bool, shape (n_waveforms, n_samples)
        True where the sample may enter the second fit.
    """
    n, m = x.shape
    n_tiles = (m + MASK_TILE - 1) // MASK_TILE
    before = -(-guard_before // MASK_TILE)
    after = -(-guard_after // MASK_TILE)
    counts = np.zeros(n_tiles)
    for j in range(m):
        counts[j // MASK_TILE] += 1.0
    norm = tile_norms(counts)
    row_residual = np.zeros(n_tiles)
    residual = np.empty((n_tiles, n))
    good_tile = np.empty((n_tiles, n), dtype=np.bool_)
    for i in range(n):
        row_residual[:] = 0.0
        a = coefficients[i, 0]
        b = coefficients[i, 1]
        offset = baseline[i] + coefficients[i, 2]
        for j in range(m):
            row_residual[j // MASK_TILE] += float(x[i, j]) - offset - a * cos_t[j] - b * sin_t[j]
        for k in range(n_tiles):
            residual[k, i] = row_residual[k]
            good_tile[k, i] = good[i, k * MASK_TILE]
    good_words = np.empty((tile_words(n_tiles), n), dtype=np.uint64)
    pack_tiles(good_tile, good_words)
    quiet_words = np.empty_like(good_words)
    narrowed = np.empty(n, dtype=np.bool_)
    quiet_tiles(residual, norm, good_words, threshold, before, after, quiet_words, narrowed)
    quiet = unpack_tiles(quiet_words, n_tiles)
    row_quiet = np.empty(n_tiles, dtype=np.bool_)
    refined = np.empty((n, m), dtype=np.bool_)
    for i in range(n):
        row_quiet[:] = quiet[:, i]
        for j in range(m):
            refined[i, j] = row_quiet[j // MASK_TILE]
    return refined


def fit_pickup(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    rms: npt.NDArray[np.float64],
    threshold: float,
    guard_before: int,
    guard_after: int,
    cos_t: npt.NDArray[np.float64],
    sin_t: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """The two-pass pickup fit of the chain (see the module notes).

    First fit on the samples away from excursions beyond ``threshold * rms``
    (:func:`pulse_free_mask`, :func:`rf_fit`); second fit with the tiles near excursions of the
    first residual's tile sums left out as well (:func:`refine_mask`). Waveforms whose second
    fit fails keep the first.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms in input units.
    baseline, rms : ndarray of float64, shape (n_waveforms,)
        Baseline and noise RMS (input units).
    threshold : float
        Excursion threshold (noise RMS), of the samples and of the tile sums.
    guard_before, guard_after : int
        Guard lengths in samples.
    cos_t, sin_t : ndarray of float64, shape (n_samples,)
        The RF basis (:func:`rf_basis`).

    Returns
    -------
    coefficients : ndarray of float64, shape (n_waveforms, 3)
        ``a, b, c`` per waveform (input units); zeros where both fits failed.
    ok : ndarray of bool, shape (n_waveforms,)
        False where the first fit failed (flag ``RF_FIT_FAILED``).
    """
    good = pulse_free_mask(x, baseline, threshold * rms, guard_before, guard_after)
    first, ok = rf_fit(x, baseline, good, cos_t, sin_t)
    refined = refine_mask(
        x, baseline, good, first, cos_t, sin_t, threshold, guard_before, guard_after
    )
    second, again = rf_fit(x, baseline, refined, cos_t, sin_t)
    use = ok & again
    return np.where(use[:, None], second, first), ok


@kernel()
def rf_subtract(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    coefficients: npt.NDArray[np.float64],
    cos_t: npt.NDArray[np.float64],
    sin_t: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Subtract baseline and fitted pickup: ``x - baseline - (a cos + b sin + c)``.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
    baseline : ndarray of float64, shape (n_waveforms,)
    coefficients : ndarray of float64, shape (n_waveforms, 3)
        From :func:`rf_fit`.
    cos_t, sin_t : ndarray of float64, shape (n_samples,)

    Returns
    -------
    ndarray of float64, shape (n_waveforms, n_samples)
    """
    n, m = x.shape
    out = np.empty((n, m))
    for i in range(n):
        a = coefficients[i, 0]
        b = coefficients[i, 1]
        offset = baseline[i] + coefficients[i, 2]
        for j in range(m):
            out[i, j] = float(x[i, j]) - offset - a * cos_t[j] - b * sin_t[j]
    return out
