"""Shaping filters: CR-RC^n, second-order sections, pole-zero, trapezoid, moving average.

Recursive filters are described as second-order sections (``sos``, shape ``(n_sections, 6)``,
rows ``[b0, b1, b2, 1, a1, a2]`` as in :func:`scipy.signal.sosfilt`) and run in direct form II
transposed from a zero state (waveforms are baseline-subtracted first). The design functions
discretise the analogue stages exactly at the sampling instants (impulse invariance of the
exponentials), so a CR-RC^n stage on samples 0.2 ns apart has the poles of the analogue network.

A cascade of first-order stages (a CR-RC^n shaper, a pole-zero correction) is also kept as
its stages, rows ``[b0, b1, a1]`` (:func:`crrc_stages`; :func:`pair_stages` gives its
sections), which the fused tier runs in strips with its states in registers
(``rfpmt.dsp._first_order``).

Two memory orders share the same recursion: :func:`sosfilt` runs along each row of a
``(n_waveforms, n_samples)`` array (the composable tier); :func:`sosfilt_row` advances a
sample-major block ``(n_samples, n_lanes)`` by one row with the lane loop innermost, so the
compiler turns the independent recursions of neighbouring waveforms into SIMD instructions (the
fused tier).
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel
from rfpmt.core.validation import check, integer, positive, quantity
from rfpmt.dsp.errors import DspValueError

Floats = TypeVar("Floats", npt.NDArray[np.float32], npt.NDArray[np.float64])
"""A float32 or float64 array; a kernel's output has the dtype of its input."""

_TIME = quantity("time", low=0.0, low_open=True, unit="ns")
"""A time constant or sample spacing: finite and > 0 (ns)."""


def crrc_stages(tau_diff: float, tau_int: float, order: int, dt: float) -> npt.NDArray[np.float64]:
    """First-order stages of a CR-RC^n shaper (one CR differentiator, n RC integrators).

    Each stage is discretised with the exact exponential of its time constant: an RC stage is
    ``y[k] = p y[k-1] + (1 - p) x[k]`` with ``p = exp(-dt / tau_int)`` (unit DC gain) and the CR
    stage is ``y[k] = p_d (y[k-1] + x[k] - x[k-1])`` with ``p_d = exp(-dt / tau_diff)`` (unit gain
    at high frequency). A ``tau_diff`` of ``inf`` leaves the differentiator out (RC^n).

    Parameters
    ----------
    tau_diff : float
        Differentiation time constant (ns), positive or ``inf``.
    tau_int : float
        Integration time constant (ns), positive.
    order : int
        Number of integrators n, 0 to 8.
    dt : float
        Sample spacing (ns).

    Returns
    -------
    ndarray, shape (n_stages, 3)
        Rows ``[b0, b1, a1]`` of ``y[k] = b0 x[k] + b1 x[k-1] - a1 y[k-1]``, the CR stage first.
    """
    check(dt, "dt", _TIME, error=DspValueError)
    check(tau_int, "tau_int", _TIME, error=DspValueError)
    if tau_diff != math.inf:
        check(tau_diff, "tau_diff", _TIME, error=DspValueError)
    check(order, "order", integer(0, 8), error=DspValueError)
    stages: list[tuple[float, float, float]] = []
    if tau_diff != math.inf:
        p = math.exp(-dt / tau_diff)
        stages.append((p, -p, -p))
    p = math.exp(-dt / tau_int)
    stages.extend([(1.0 - p, 0.0, -p)] * order)
    return np.array(stages, dtype=np.float64).reshape(-1, 3)


def crrc_sos(tau_diff: float, tau_int: float, order: int, dt: float) -> npt.NDArray[np.float64]:
    """Second-order sections of a CR-RC^n shaper: its :func:`crrc_stages` paired two by two.

    Parameters and errors are those of :func:`crrc_stages`.

    Returns
    -------
    ndarray, shape (n_sections, 6)
    """
    return pair_stages(crrc_stages(tau_diff, tau_int, order, dt))


def pole_zero_sos(tau: float, dt: float) -> npt.NDArray[np.float64]:
    """Section that cancels an exponential decay of time constant ``tau`` (pole-zero correction).

    ``y[k] = x[k] - p x[k-1]`` with ``p = exp(-dt / tau)`` turns ``exp(-t / tau)`` tails into a
    single sample, so a following integrator sees a step-free baseline.

    Parameters
    ----------
    tau : float
        Decay time constant to cancel (ns).
    dt : float
        Sample spacing (ns).

    Returns
    -------
    ndarray, shape (1, 6)
    """
    check(dt, "dt", _TIME, error=DspValueError)
    check(tau, "tau", _TIME, error=DspValueError)
    p = math.exp(-dt / tau)
    return np.array([[1.0, -p, 0.0, 1.0, 0.0, 0.0]])


def notch_sos(frequency: float, quality: float, dt: float) -> npt.NDArray[np.float64]:
    """Second-order IIR notch at ``frequency`` as one section (the filter of
    :func:`scipy.signal.iirnotch`).

    The bilinear transform of the analogue notch, prewarped at ``w0 = 2 pi f dt``:
    ``H(z) = g (1 - 2 cos(w0) z^-1 + z^-2) / (1 - 2 g cos(w0) z^-1 + (2 g - 1) z^-2)`` with
    ``g = 1 / (1 + tan(w0 / (2 Q)))``: unit gain at 0 and Nyquist, zero at ``w0``, and -3 dB
    at ``w0 / Q`` apart. Written out rather than imported: scipy.signal costs a second of
    start-up to every command that loads the chain.

    Parameters
    ----------
    frequency : float
        Notch frequency in hepunits (e.g. ``612.25 * MHz``), below the Nyquist frequency.
    quality : float
        Quality factor ``frequency / bandwidth`` (-3 dB), positive.
    dt : float
        Sample spacing (ns).

    Returns
    -------
    ndarray, shape (1, 6)
    """
    check(dt, "dt", _TIME, error=DspValueError)
    nyquist = 0.5 / dt
    if not 0 < frequency < nyquist:
        msg = f"frequency={frequency!r} must lie in (0, {nyquist!r}) (Nyquist, 1/ns)"
        raise DspValueError(msg)
    check(quality, "quality", positive(), error=DspValueError)
    w0 = 2.0 * math.pi * frequency * dt
    gain = 1.0 / (1.0 + math.tan(0.5 * w0 / quality))
    c = math.cos(w0)
    return np.array([[gain, -2.0 * gain * c, gain, 1.0, -2.0 * gain * c, 2.0 * gain - 1.0]])


def pair_stages(stages: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Second-order sections of a cascade of first-order stages, paired in order.

    Parameters
    ----------
    stages : ndarray, shape (n_stages, 3)
        Rows ``[b0, b1, a1]`` (:func:`crrc_stages`).

    Returns
    -------
    ndarray, shape (ceil(n_stages / 2), 6)
        The product of stages ``2 i`` and ``2 i + 1`` (the last one alone for an odd count).
    """
    sections = []
    for index in range(0, len(stages), 2):
        b0, b1, a1 = stages[index]
        if index + 1 < len(stages):
            c0, c1, d1 = stages[index + 1]
            sections.append([b0 * c0, b0 * c1 + b1 * c0, b1 * c1, 1.0, a1 + d1, a1 * d1])
        else:
            sections.append([b0, b1, 0.0, 1.0, a1, 0.0])
    return np.array(sections, dtype=np.float64).reshape(-1, 6)


@kernel()
def sosfilt(sos: npt.NDArray[np.float64], x: Floats) -> Floats:
    """Filter every row of ``x`` with second-order sections (direct form II transposed).

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        Sections ``[b0, b1, b2, 1, a1, a2]``.
    x : ndarray of float32 or float64, shape (n_waveforms, n_samples)
        Input waveforms.

    Returns
    -------
    ndarray, same shape and dtype as ``x``
        Filtered waveforms, from a zero initial state.
    """
    out = x.copy()
    for i in range(x.shape[0]):
        for s in range(sos.shape[0]):
            b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
            z1 = 0.0
            z2 = 0.0
            for j in range(x.shape[1]):
                v = out[i, j]
                y = b0 * v + z1
                z1 = b1 * v - a1 * y + z2
                z2 = b2 * v - a2 * y
                out[i, j] = y
    return out


@kernel(inline="always")  # inlined into the row loop of the fused kernel
def sosfilt_row(sos: Floats, xt: Floats, t: int, width: int, z1: Floats, z2: Floats) -> None:
    """Filter row ``t`` of a sample-major block in place: one step of every section.

    Called for ``t = 0, 1, ...`` from zero states, it equals :func:`sosfilt` along every
    column. One loop over the lanes per section: the coefficients stay scalars and the loop
    touches few arrays, which the vectoriser needs (loops over more arrays make it give up on
    the run-time alias checks). A first-order section (``b2 = a2 = 0``) keeps one state: a
    store and two multiplications less per sample; a zero ``b1`` of a first-order section
    (an RC stage) or ``b2`` of a second-order one (a CR and an RC stage paired) saves one
    more (the multiply-adds bound this loop; the results are the same, ``0 v`` being 0).

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        Sections, in the dtype of ``xt`` (float32 sections run the whole recursion in float32).
    xt : ndarray of float32 or float64, shape (n_samples, n_lanes)
        One waveform per column; row ``t`` is overwritten by its filtered values.
    t : int
        Row (sample) to filter.
    width : int
        Lanes in use (``<= n_lanes``).
    z1, z2 : ndarray, shape (n_sections, n_lanes)
        Filter states (same dtype as ``xt``), zero before the first row.
    """
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
        if b2 == 0.0 and a2 == 0.0:  # first order (the odd stage of a CR-RC^n): z2 stays 0
            if b1 == 0.0:  # an RC stage: no b1 v term
                for w in range(width):
                    y = b0 * xt[t, w] + z1[s, w]
                    z1[s, w] = -a1 * y
                    xt[t, w] = y
                continue
            for w in range(width):
                v = xt[t, w]
                y = b0 * v + z1[s, w]
                z1[s, w] = b1 * v - a1 * y
                xt[t, w] = y
            continue
        if b2 == 0.0:  # a CR and an RC stage paired: no b2 v term
            for w in range(width):
                v = xt[t, w]
                y = b0 * v + z1[s, w]
                z1[s, w] = b1 * v - a1 * y + z2[s, w]
                z2[s, w] = -a2 * y
                xt[t, w] = y
            continue
        for w in range(width):
            v = xt[t, w]
            y = b0 * v + z1[s, w]
            z1[s, w] = b1 * v - a1 * y + z2[s, w]
            z2[s, w] = b2 * v - a2 * y
            xt[t, w] = y


@kernel()
def moving_average(x: Floats, length: int) -> Floats:
    """Causal moving average of ``length`` samples along every row (running sum).

    Parameters
    ----------
    x : ndarray of float, shape (n_waveforms, n_samples)
    length : int
        Window length in samples, >= 1. The first ``length - 1`` outputs average the samples
        seen so far padded with zeros (the input is baseline-subtracted).

    Returns
    -------
    ndarray, same shape and dtype as ``x``
    """
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        total = 0.0
        for j in range(x.shape[1]):
            total += x[i, j]
            if j >= length:
                total -= x[i, j - length]
            out[i, j] = total / length
    return out


@kernel()
def trapezoid(x: Floats, rise: int, flat: int) -> Floats:
    """Trapezoidal filter: mean of the last ``rise`` samples minus the mean of the ``rise``
    samples that end ``flat`` samples earlier, along every row.

    A step of height h becomes a trapezoid of height h with ramps of ``rise`` samples and a
    flat top of ``flat + 1`` samples; a pulse of area q becomes a pulse of area ~0 whose
    positive lobe holds q.

    Parameters
    ----------
    x : ndarray of float, shape (n_waveforms, n_samples)
    rise : int
        Ramp length in samples, >= 1.
    flat : int
        Flat-top gap in samples, >= 0.

    Returns
    -------
    ndarray, same shape and dtype as ``x``
    """
    out = np.empty_like(x)
    lag = rise + flat
    for i in range(x.shape[0]):
        total = 0.0
        for j in range(x.shape[1]):
            total += x[i, j]
            if j >= rise:
                total -= x[i, j - rise]
            if j >= lag:
                total -= x[i, j - lag]
            if j >= lag + rise:
                total += x[i, j - lag - rise]
            out[i, j] = total / rise
    return out
