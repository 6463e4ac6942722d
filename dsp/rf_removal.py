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
:func:`rf_basis`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.dsp.errors import DspValueError
from rfpmt.numba_config import kernel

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


@kernel()
def good_tiles(
    tile_abs: npt.NDArray[Any],
    threshold: float,
    before: int,
    after: int,
    good: npt.NDArray[np.bool_],
) -> None:
    """Mark the tiles that lie at least ``before`` / ``after`` tiles from every excursion.

    Parameters
    ----------
    tile_abs : ndarray, shape (n_tiles,)
        Largest ``|x - baseline|`` per tile.
    threshold : float
        Excursion threshold.
    before, after : int
        Tiles left out before and after a tile with an excursion.
    good : ndarray of bool, shape (n_tiles,)
        Output.
    """
    n = tile_abs.shape[0]
    good[:] = True
    for j in range(n):
        if tile_abs[j] > threshold:
            for k in range(max(0, j - before), min(n, j + after + 1)):
                good[k] = False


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


@kernel()
def quiet_tiles(
    residual: npt.NDArray[np.float64],
    norm: npt.NDArray[np.float64],
    good: npt.NDArray[np.bool_],
    threshold: float,
    before: int,
    after: int,
    quiet: npt.NDArray[np.bool_],
) -> bool:
    """Narrow the pulse-free tiles with moving sums of the first fit's residual.

    The residual sum of a tile (and of a pair of neighbouring tiles), divided by the square
    root of its sample count, is compared with ``threshold`` times its noise. The noise is
    ``sqrt(pi / 2)`` times the mean absolute normalised sum over the tiles of ``good`` (the
    standard deviation for Gaussian noise, white or not), taken a second time over the tiles
    below 3 times the first estimate so that the small pulses do not inflate it. A tile beyond
    ``threshold`` times the noise, or a pair beyond it of which neither tile is (a pulse split
    by the tile boundary), and the tiles within ``before`` / ``after`` tiles of it, are left
    out of ``quiet``.

    Parameters
    ----------
    residual : ndarray of float64, shape (n_tiles,)
        Sum of ``x - baseline - (a cos + b sin + c)`` over each tile (input units).
    norm : ndarray of float64, shape (2, n_tiles)
        Normalisations of the sums (:func:`tile_norms`).
    good : ndarray of bool, shape (n_tiles,)
        Tiles of the first fit (:func:`good_tiles`).
    threshold : float
        Excursion threshold (noise RMS of the sums).
    before, after : int
        Tiles left out before and after an excursion.
    quiet : ndarray of bool, shape (n_tiles,)
        Output: ``good`` without the tiles near an excursion of the sums; equal to ``good``
        with fewer than :data:`MIN_NOISE_TILES` good tiles or zero residual noise.

    Returns
    -------
    bool
        True when ``quiet`` holds fewer tiles than ``good``.
    """
    n = residual.shape[0]
    total = 0.0
    used = 0
    for j in range(n):
        quiet[j] = good[j]
        if good[j]:
            total += abs(residual[j]) * norm[0, j]
            used += 1
    if used < MIN_NOISE_TILES or total == 0.0:
        return False
    # again without the tiles beyond 3 times that first estimate (the small pulses)
    cut = 3.0 * math.sqrt(0.5 * math.pi) * total / used
    total = 0.0
    used = 0
    for j in range(n):
        z = abs(residual[j]) * norm[0, j]
        if good[j] and z < cut:
            total += z
            used += 1
    if used < MIN_NOISE_TILES or total == 0.0:
        return False
    limit = threshold * math.sqrt(0.5 * math.pi) * total / used
    narrowed = False
    for j in range(n):
        following = min(j + 1, n - 1)
        if abs(residual[j]) * norm[0, j] > limit:
            last = j
        elif (
            abs(residual[following]) * norm[0, following] <= limit
            and abs(residual[j] + residual[following]) * norm[1, j] > limit
        ):
            last = following  # a pulse split by the tile boundary
        else:
            continue
        for k in range(max(0, j - before), min(n, last + after + 1)):
            narrowed |= quiet[k]
            quiet[k] = False
    return narrowed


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
    peak = np.zeros(n_tiles)
    good_tile = np.zeros(n_tiles, dtype=np.bool_)
    good = np.empty((n, m), dtype=np.bool_)
    for i in range(n):
        peak[:] = 0.0
        for j in range(m):
            peak[j // MASK_TILE] = max(peak[j // MASK_TILE], abs(float(x[i, j]) - baseline[i]))
        good_tiles(peak, threshold[i], before, after, good_tile)
        for j in range(m):
            good[i, j] = good_tile[j // MASK_TILE]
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
    residual = np.zeros(n_tiles)
    good_tile = np.zeros(n_tiles, dtype=np.bool_)
    quiet = np.zeros(n_tiles, dtype=np.bool_)
    refined = np.empty((n, m), dtype=np.bool_)
    for i in range(n):
        residual[:] = 0.0
        a = coefficients[i, 0]
        b = coefficients[i, 1]
        offset = baseline[i] + coefficients[i, 2]
        for j in range(m):
            residual[j // MASK_TILE] += float(x[i, j]) - offset - a * cos_t[j] - b * sin_t[j]
        for k in range(n_tiles):
            good_tile[k] = good[i, k * MASK_TILE]
        quiet_tiles(residual, norm, good_tile, threshold, before, after, quiet)
        for j in range(m):
            refined[i, j] = quiet[j // MASK_TILE]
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
