"""Synthetic pulse *streams* for the firmware trigger models, from the dsp/ pulse model.

The firmware sees one continuous sample stream, not records. This module lays the synthetic
waveforms of :mod:`rfpmt.dsp.synthetic` end to end: each pulse is the MCP current pulse through
a CR-RC^n shaper (:func:`rfpmt.dsp.synthetic.mcp_template`) at a random sub-sample phase, one
every ``spacing`` samples, on a zero baseline with white Gaussian noise, so that the
fixed-point models and the float chain of dsp/ are tested on the same pulses. Amplitudes are in
units of the digitiser's positive full scale, so that a word of ``W`` bits with ``W - 1``
fractional bits (:class:`~rfpmt.firmware_models.fixed_point.FixedFormat`) digitises them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hepunits import ns, ps

from rfpmt.core.typing import FloatArray
from rfpmt.core.validation import check, integer, quantity
from rfpmt.dsp.synthetic import mcp_template, waveforms
from rfpmt.firmware_models.errors import FirmwareValueError

__all__ = [
    "PulseTrain",
    "pulse_train",
]


@dataclass(frozen=True)
class PulseTrain:
    """A sampled pulse stream and its truth.

    Attributes
    ----------
    samples : ndarray of float64, shape (n_samples,)
        Analog sample values in units of the positive full scale, noise included.
    start_times : ndarray of float64, shape (n_pulses,)
        True start time (template origin) of each pulse, ns, from the first sample.
    amplitudes : ndarray of float64, shape (n_pulses,)
        Peak height of each pulse (full-scale units).
    sample_period : float
        Sampling period, ns.
    """

    samples: FloatArray
    start_times: FloatArray
    amplitudes: FloatArray
    sample_period: float


_TIME = quantity("time", 0.0, low_open=True, unit="ns")


def pulse_train(
    n_pulses: int,
    *,
    sample_period: float,
    rise_time: float = 200.0 * ps,
    shaping: float = 1.0 * ns,
    order: int = 2,
    amplitude: float | npt.ArrayLike = 0.5,
    noise: float = 0.0,
    spacing: int = 48,
    seed: int = 0,
) -> PulseTrain:
    """Generate a stream of shaped MCP pulses at random sub-sample phases.

    Parameters
    ----------
    n_pulses : int
        Number of pulses (>= 1).
    sample_period : float
        Sampling period, ns (> 0).
    rise_time : float
        10-90 % rise time of the MCP current pulse, ns.
    shaping : float
        Shaper time constant, ns; the shaped pulse peaks about ``order * shaping`` after the
        start and its leading edge takes about ``shaping`` (the ns rise of the anode signal).
    order : int
        Integrators of the CR-RC^n shaper (1 to 8).
    amplitude : float or array_like, shape (n_pulses,)
        Peak height(s), full-scale units (> 0).
    noise : float
        RMS of the white Gaussian noise, full-scale units (>= 0).
    spacing : int
        Samples from one pulse to the next (>= 8); a pulse starts ``spacing // 4`` samples plus
        a uniform random phase into its slot and is cut at the end of the slot, so choose the
        slot long against the pulse.
    seed : int
        Seed of the random phases and noise.

    Returns
    -------
    PulseTrain
        Samples and truth.

    Raises
    ------
    FirmwareValueError
        For a non-positive count, period, time constant or amplitude, negative noise, a bad
        order or a spacing below 8 samples.
    """
    check(n_pulses, "n_pulses", integer(1, 1 << 40), error=FirmwareValueError)
    check(spacing, "spacing", integer(8, 1 << 40), error=FirmwareValueError)
    check(order, "order", integer(1, 8), error=FirmwareValueError)
    period = float(check(sample_period, "sample_period", _TIME, error=FirmwareValueError))
    template = mcp_template(
        rise=float(check(rise_time, "rise_time", _TIME, error=FirmwareValueError)),
        tau=float(check(shaping, "shaping", _TIME, error=FirmwareValueError)),
        order=order,
    )
    if not (np.isfinite(noise) and noise >= 0.0):
        msg = f"noise={noise!r} must be finite and >= 0 (full-scale units)"
        raise FirmwareValueError(msg)
    amplitudes = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), (n_pulses,)).copy()
    if not np.all(np.isfinite(amplitudes) & (amplitudes > 0.0)):
        msg = f"amplitude must be finite and > 0; got {amplitudes[~(amplitudes > 0.0)][:1]!r}"
        raise FirmwareValueError(msg)
    rng = np.random.default_rng(seed)
    offsets = (spacing // 4 + rng.uniform(0.0, 1.0, n_pulses)) * period
    records = waveforms(
        template,
        spacing,
        period,
        offsets,
        amplitudes,
        noise=float(noise),
        polarity=1,
        rng=rng,
    )
    starts = spacing * period * np.arange(n_pulses) + offsets
    return PulseTrain(
        samples=np.ascontiguousarray(records.ravel()),
        start_times=starts,
        amplitudes=amplitudes,
        sample_period=period,
    )
