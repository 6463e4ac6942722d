"""Synthetic anode waveforms with known truth, for tests and benchmarks of the chain.

A realistic front end in a few lines: an MCP current pulse with ~200 ps rise (a gamma-2 shape)
through a CR-RC^n shaper of a few ns (impulse response ``(t/tau)^n exp(-t/tau)``), sampled at
an arbitrary phase, plus white noise, RF pickup at a fixed frequency and a baseline, quantised
to ADC codes. The pulse template is built on a fine grid (1 ps) and interpolated, so pulse
times are exact to far below a femtosecond of template error.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from hepunits import ns, ps

from rfpmt.calib.cycles import DEFAULT_RF_FREQUENCY


class Template(NamedTuple):
    """A pulse shape on a fine grid: ``value`` at times ``step * k`` after the pulse start."""

    step: float
    """Grid spacing (ns)."""
    value: npt.NDArray[np.float64]
    """Pulse shape, peak 1 (dimensionless)."""

    def __call__(self, t: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Pulse value at times ``t`` (ns) after the pulse start (0 before it)."""
        k = np.asarray(t, dtype=np.float64) / self.step
        return np.interp(k, np.arange(self.value.size), self.value, left=0.0, right=0.0)


def mcp_template(
    rise: float = 200 * ps, tau: float = 1.0 * ns, order: int = 2, step: float = 1 * ps
) -> Template:
    """Pulse of an MCP current (10-90 % rise ``~rise``) through a CR-RC^n shaper.

    Parameters
    ----------
    rise : float
        10-90 % rise time of the MCP current pulse (ns); the current is ``t exp(-t/tau_m)``
        with ``tau_m = rise / 1.4`` (its 10-90 % rise is ``1.40 tau_m``).
    tau : float
        Shaping time constant (ns).
    order : int
        Integrators of the shaper (response ``(t/tau)^n exp(-t/tau)``).
    step : float
        Grid spacing (ns).

    Returns
    -------
    Template
        Peak-normalised pulse; its start is the start of the current pulse.
    """
    tau_m = rise / 1.4
    length = 10 * tau_m + (order + 12) * tau
    t = np.arange(0.0, length, step)
    current = t / tau_m * np.exp(-t / tau_m)
    response = (t / tau) ** order * np.exp(-t / tau)
    shaped = np.convolve(current, response)[: t.size]
    return Template(step, shaped / shaped.max())


def waveforms(
    template: Template,
    n_samples: int,
    dt: float,
    start: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    *,
    noise: float = 0.0,
    pickup: float = 0.0,
    pickup_phase: npt.ArrayLike = 0.0,
    frequency: float = DEFAULT_RF_FREQUENCY,
    baseline: float = 0.0,
    polarity: int = -1,
    rng: np.random.Generator | None = None,
) -> npt.NDArray[np.float64]:
    """Sampled pulses with noise and RF pickup (float64, input units such as ADC counts).

    Parameters
    ----------
    template : Template
    n_samples : int
        Samples per waveform.
    dt : float
        Sample spacing (ns).
    start : array_like, shape (n,)
        Pulse start (template origin) of each waveform, ns after the first sample.
    amplitude : array_like, shape (n,) or scalar
        Pulse peak heights (positive; ``polarity`` sets the sign).
    noise : float
        White-noise RMS.
    pickup : float
        Pickup amplitude.
    pickup_phase : array_like, shape (n,) or scalar
        Pickup phase (radians) at the first sample: ``pickup cos(2 pi f t + phase)``.
    frequency : float
        Pickup frequency (hepunits, 1/ns).
    baseline : float
        Constant offset.
    polarity : {-1, 1}
        Sign of the pulses.
    rng : numpy.random.Generator, optional
        Required when ``noise > 0``.

    Returns
    -------
    ndarray of float64, shape (n, n_samples)
    """
    starts = np.atleast_1d(np.asarray(start, dtype=np.float64))
    t = np.arange(n_samples) * dt
    heights = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), starts.shape)
    phases = np.broadcast_to(np.asarray(pickup_phase, dtype=np.float64), starts.shape)
    out = polarity * heights[:, None] * template(t[None, :] - starts[:, None]) + baseline
    if pickup:
        out += pickup * np.cos(2 * math.pi * frequency * t[None, :] + phases[:, None])
    if noise:
        if rng is None:
            msg = "rng is required when noise > 0"
            raise ValueError(msg)
        out += rng.normal(0.0, noise, out.shape)
    return out


def quantise(values: npt.NDArray[np.float64], bits: int = 12) -> npt.NDArray[np.int16]:
    """Round to ADC codes clipped to ``[0, 2^bits - 1]`` (int16)."""
    return np.clip(np.round(values), 0, 2**bits - 1).astype(np.int16)
