r"""Ballistic deficit of charge division in the DSP's finite integration window (a model).

The DSP integrates each channel's pulse from ``pre`` before its arm crossing to ``post`` after
its disarm crossing (:mod:`rfpmt.dsp.analysis`). The resistive line's current at the far
contact is slow (diffusion, slowest mode :math:`RC/\pi^2`) and the window closes earlier for
small pulses (the disarm crossing follows the peak sooner), so a fraction of the charge is
left out, differently at the two contacts, and the measured fraction
:math:`Q_1/(Q_0+Q_1)` deviates from the line position :math:`u`.

:func:`window_fraction_bias` computes that deviation per record: the noiseless pulse of each
contact is the line current (the charge per time bin from
:func:`~rfpmt.readout.resistive_anode.rc_line_charge`) convolved with the front end's impulse response (:class:`~rfpmt.readout.frontend.Shaper`);
the arm and disarm crossings of a pulse of the record's charge against the measured noise
give the window, and the collected charges its fraction. The DSP's own light smoothing of
the hit-finding waveform is left out (its time constant is a fraction of the front end's).

Units are hepunits: ns; charges in any common unit (``ADC*ns``), noise in the matching
amplitude unit (``ADC``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from hepunits import ns

from rfpmt.core.errors import ConfigError
from rfpmt.core.typing import FloatArray
from rfpmt.readout.frontend import Shaper
from rfpmt.readout.resistive_anode import ResistiveRing, rc_line_charge


def contact_pulses(
    u: float, ring: ResistiveRing, shaper: Shaper, step: float, span: float
) -> tuple[FloatArray, FloatArray]:
    """Noiseless front-end pulses at both contacts per unit injected charge.

    Parameters
    ----------
    u : float
        Line position in [0, 1].
    ring : ResistiveRing
        The line (its ``line_rc``).
    shaper : Shaper
        The front end (only the shape of its impulse response matters).
    step, span : float
        Time step and length of the grid (ns) starting at the injection.

    Returns
    -------
    p0, p1 : ndarray, shape (n,)
        Pulses in 1/ns, normalised so that their integrals over the grid are the collected
        charge fractions (:math:`1-u` and :math:`u` for a long enough grid).
    """
    n = round(span / step)
    edges = np.arange(n + 1) * step
    # exact charge per time bin (the near contact's onset is far sharper than any step)
    q0, q1 = rc_line_charge([u], edges, ring.line_rc)
    h = shaper.impulse_response((np.arange(n) + 0.5) * step)
    h = h / np.sum(h)
    p0 = np.convolve(np.diff(q0[0]), h)[:n] / step
    p1 = np.convolve(np.diff(q1[0]), h)[:n] / step
    return p0, p1


def _collected(
    pulse: FloatArray, charge: FloatArray, arm: float, disarm: float, pre: int, post: int
) -> FloatArray:
    """Charge collected in the DSP window of pulses ``charge * pulse`` (1/step units)."""
    peak = int(np.argmax(pulse))
    cumulative = np.concatenate(([0.0], np.cumsum(pulse)))
    rising = np.maximum.accumulate(pulse[: peak + 1])
    falling = np.minimum.accumulate(pulse[peak:])  # non-increasing
    scale = np.maximum(charge, np.finfo(np.float64).tiny)
    start = np.searchsorted(rising, arm / scale, side="left")
    stop = peak + np.searchsorted(-falling, -disarm / scale, side="right")
    low = np.clip(start - pre, 0, pulse.size)
    high = np.clip(stop + post, 0, pulse.size)
    found = start <= peak
    return np.where(found, cumulative[high] - cumulative[low], cumulative[-1])


def window_fraction_bias(
    u: float,
    charge: npt.ArrayLike,
    noise: tuple[float, float],
    ring: ResistiveRing,
    shaper: Shaper,
    *,
    arm: float,
    disarm: float,
    pre: float,
    post: float,
    step: float = 0.01 * ns,
) -> FloatArray:
    """Measured minus true fraction of records at line position ``u`` (see the module notes).

    Parameters
    ----------
    u : float
        Line position in [0, 1] (the species' mean fraction).
    charge : array_like, shape (n,)
        Total charge of each record, :math:`Q_0 + Q_1` (e.g. ``ADC*ns``).
    noise : (float, float)
        Noise RMS of the hit-finding waveform on channels 0 and 1 (e.g. ``ADC``).
    ring, shaper : ResistiveRing, Shaper
        The line and the front end.
    arm, disarm : float
        Hit-finding thresholds in multiples of the noise RMS.
    pre, post : float
        Integration window before the arm and after the disarm crossing (ns).
    step : float
        Time step of the model (ns).

    Returns
    -------
    ndarray, shape (n,)
        Fraction bias per record (records whose pulse on a channel stays below the arm
        threshold are counted with the full charge on that channel).

    Raises
    ------
    ConfigError
        If ``u`` is outside [0, 1] or a threshold, window or noise is negative.
    """
    if not 0.0 <= u <= 1.0:
        msg = f"u={u!r} is out of range; valid: 0 to 1"
        raise ConfigError(msg)
    if not (arm >= disarm >= 0.0 and pre >= 0.0 and post >= 0.0 and min(noise) >= 0.0):
        msg = (
            f"arm={arm!r}, disarm={disarm!r}, pre={pre!r}, post={post!r}, noise={noise!r}: "
            "need arm >= disarm >= 0 and non-negative windows and noise"
        )
        raise ConfigError(msg)
    q = np.asarray(charge, dtype=np.float64)
    span = 2.0 * ring.line_rc + 12.0 * shaper.order * shaper.tau + pre + post
    p0, p1 = contact_pulses(u, ring, shaper, step, span)
    rows = round(pre / step), round(post / step)
    c0 = _collected(p0 * step, q, arm * noise[0] * step, disarm * noise[0] * step, *rows)
    c1 = _collected(p1 * step, q, arm * noise[1] * step, disarm * noise[1] * step, *rows)
    total = c0 + c1
    fraction = np.divide(c1, total, out=np.full(q.shape, u), where=total > 0)
    return np.asarray(fraction - u, dtype=np.float64)


def sampled_noise(rms: FloatArray) -> float:
    """A channel's noise RMS from the per-waveform values (their median; 0 if none)."""
    return float(np.median(rms)) if rms.size else 0.0


__all__ = ["contact_pulses", "sampled_noise", "window_fraction_bias"]
