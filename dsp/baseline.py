"""Baseline and noise RMS of waveforms from their pre-trigger region.

Two estimators of the same pair (baseline, noise RMS): the mean and standard deviation, which
are optimal for Gaussian noise, and the median with the scaled median absolute deviation
(``1.4826 * MAD``), which ignores a stray pulse or spike in the pre-trigger region. Both take a
2-D array ``(n_waveforms, n_samples)`` of any real dtype and work in float64 accumulators.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel

MAD_TO_SIGMA = 1.482602218505602
"""``1 / Phi^-1(3/4)``: the MAD of a Gaussian times this is its standard deviation."""


@kernel()
def mean_rms(
    x: npt.NDArray[Any], start: int, stop: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Mean and standard deviation of samples ``start:stop`` of every waveform.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms (any real dtype), in input units (ADC counts or mV).
    start, stop : int
        Pre-trigger sample range, ``0 <= start < stop - 1 < n_samples``.

    Returns
    -------
    mean, rms : ndarray of float64, shape (n_waveforms,)
        Baseline and noise RMS (``n - 1`` normalisation), in input units.
    """
    n = x.shape[0]
    count = stop - start
    mean = np.empty(n)
    rms = np.empty(n)
    for i in range(n):
        total = 0.0
        for j in range(start, stop):
            total += float(x[i, j])
        m = total / count
        squares = 0.0
        for j in range(start, stop):
            d = float(x[i, j]) - m
            squares += d * d
        mean[i] = m
        rms[i] = np.sqrt(squares / (count - 1))
    return mean, rms


@kernel()
def median_mad(
    x: npt.NDArray[Any], start: int, stop: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Median and MAD-based sigma of samples ``start:stop`` of every waveform.

    Parameters
    ----------
    x : ndarray, shape (n_waveforms, n_samples)
        Waveforms (any real dtype), in input units.
    start, stop : int
        Pre-trigger sample range, ``0 <= start < stop <= n_samples``.

    Returns
    -------
    median, sigma : ndarray of float64, shape (n_waveforms,)
        Robust baseline and ``1.4826 * median(|x - median|)``, in input units.
    """
    n = x.shape[0]
    median = np.empty(n)
    sigma = np.empty(n)
    scratch = np.empty(stop - start)
    for i in range(n):
        for j in range(start, stop):
            scratch[j - start] = float(x[i, j])
        m = np.median(scratch)
        for j in range(stop - start):
            scratch[j] = abs(scratch[j] - m)
        median[i] = m
        sigma[i] = MAD_TO_SIGMA * np.median(scratch)
    return median, sigma
