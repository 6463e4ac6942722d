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
  is summed over tiles of ``MASK_TILE`` samples and over pairs of neighbouring tiles
  (moving sums that raise the signal-to-noise ratio of a pulse of that width by up to
  ``sqrt(width)``), tiles whose residual sum exceeds ``threshold`` times its noise (estimated
  from the quiet tiles themselves, so correlated noise is accounted for) are left out as well,
  with the same guards, and the fit is repeated (``rfpmt.dsp._rf_tiles.quiet_tiles``). Where the
  second fit has too few samples the first one is kept.
* **IIR notch** (:func:`rfpmt.dsp.shaping.notch_sos`): a second-order notch run before the
  shaper; cheaper to configure, but it rings for ~Q periods after every pulse. Its residual
  pickup can be measured with :func:`rf_fit` on the notched waveform.

Kernels take 2-D arrays ``(n_waveforms, n_samples)`` (input units) and the basis
``cos(w t_k), sin(w t_k)`` of :func:`rf_basis`; the tile masks and tile sums they build on
are in ``rfpmt.dsp._rf_tiles``. This is the readable reference of the fit; the fused tier
computes the same fit from per-tile sums (``rfpmt.dsp._fused``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel
from rfpmt.dsp._rf_tiles import (
    MASK_TILE,
    good_tiles,
    pack_tiles,
    quiet_tiles,
    tile_norms,
    unpack_tiles,
)
from rfpmt.dsp.errors import DspValueError
from rfpmt.dsp.hitfinding import tile_words

MIN_FIT_SAMPLES = 16
"""Fewer pulse-free samples than this make the RF fit fail (flag ``RF_FIT_FAILED``)."""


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
def pulse_free_mask(
    x: npt.NDArray[Any],
    baseline: npt.NDArray[np.float64],
    threshold: npt.NDArray[np.float64],
    guard_before: int,
    guard_after: int,
) -> npt.NDArray[np.bool_]:
    """Mark the samples that lie away from every excursion of the waveform.

    The record is cut into tiles of ``MASK_TILE`` samples; a tile holding an excursion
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

    Sums the residual ``x - baseline - (a cos + b sin + c)`` over tiles of ``MASK_TILE``
    samples and narrows the mask with ``rfpmt.dsp._rf_tiles.quiet_tiles``.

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
