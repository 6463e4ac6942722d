r"""Analytic dead-time, pile-up and pulse-pair formulas for a Poisson hit train.

For true (input) rate :math:`n` and dead time :math:`\tau`:

*Non-paralyzable* (a hit during the dead time is lost and does not extend it):
:math:`m = n/(1 + n\tau)`, inverse :math:`n = m/(1 - m\tau)` for :math:`m\tau < 1`.

*Paralyzable* (every hit, recorded or not, restarts the dead time; equivalently a hit is kept
only if the previous hit is more than :math:`\tau` earlier): :math:`m = n e^{-n\tau}`. The
observed rate peaks at :math:`1/(e\tau)` for :math:`n = 1/\tau`; below that, the inverse is
:math:`n = -W_0(-m\tau)/\tau` with :math:`W_0` the principal Lambert W branch.

*Pile-up*: in a Poisson train the number of other hits in a window of length :math:`w` is
Poisson with mean :math:`nw`; a hit is *isolated* in a window :math:`[t - a, t + b]` with
probability :math:`e^{-n(a+b)}` (:func:`isolated_probability`). Clustering hits whose gaps
are below :math:`\tau` (pulses that merge) gives clusters at the paralyzable rate, and a hit
is the first of a cluster of exactly :math:`k` hits with probability
:math:`e^{-n\tau}(1-e^{-n\tau})^{k-1}` (:func:`cluster_size_probability`).

*Pulse-pair resolution* of a CR-RC\ :sup:`n` shaper: the smallest separation at which the
sum of two equal pulses still shows two maxima (:func:`pulse_pair_resolution`).

Units: rates in 1/ns and times in ns (hepunits); results are arrays of float64.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import optimize, special

from rfpmt.core.typing import FloatArray
from rfpmt.readout.errors import ReadoutValueError
from rfpmt.readout.frontend import Shaper

__all__ = [
    "cluster_size_probability",
    "isolated_probability",
    "merged_hit_fraction",
    "nonparalyzable_live_fraction",
    "nonparalyzable_rate",
    "nonparalyzable_true_rate",
    "paralyzable_live_fraction",
    "paralyzable_rate",
    "paralyzable_true_rate",
    "pileup_probability",
    "pileup_time",
    "poisson_probability",
    "pulse_pair_resolution",
]


def _rates(rate: npt.ArrayLike, name: str = "rate") -> FloatArray:
    values = np.asarray(rate, dtype=np.float64)
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        msg = f"{name} must be finite and >= 0 (1/ns); got {values!r}"
        raise ReadoutValueError(msg)
    return values


def _time(value: float, name: str) -> float:
    if not (math.isfinite(value) and value >= 0):
        msg = f"{name}={value!r} must be a finite time >= 0 (ns)"
        raise ReadoutValueError(msg)
    return float(value)


def nonparalyzable_rate(rate: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Observed rate :math:`m = n/(1 + n\\tau)` of a non-paralyzable counter.

    Parameters
    ----------
    rate : array_like
        True rate :math:`n` (1/ns), >= 0.
    dead_time : float
        :math:`\\tau` in ns, >= 0.
    """
    n = _rates(rate)
    return np.asarray(n / (1.0 + n * _time(dead_time, "dead_time")))


def paralyzable_rate(rate: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Observed rate :math:`m = n e^{-n\\tau}` of a paralyzable counter (1/ns)."""
    n = _rates(rate)
    return np.asarray(n * np.exp(-n * _time(dead_time, "dead_time")))


def nonparalyzable_live_fraction(rate: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Fraction of hits recorded, :math:`1/(1 + n\\tau)`."""
    n = _rates(rate)
    return np.asarray(1.0 / (1.0 + n * _time(dead_time, "dead_time")))


def paralyzable_live_fraction(rate: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Fraction of hits recorded, :math:`e^{-n\\tau}`."""
    n = _rates(rate)
    return np.asarray(np.exp(-n * _time(dead_time, "dead_time")))


def nonparalyzable_true_rate(observed: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Invert the non-paralyzable formula: :math:`n = m/(1 - m\\tau)`.

    Raises
    ------
    ReadoutValueError
        If :math:`m\\tau \\ge 1` (no true rate gives that observed rate).
    """
    m = _rates(observed, "observed")
    tau = _time(dead_time, "dead_time")
    if np.any(m * tau >= 1.0):
        msg = (
            f"observed rate times dead_time must be < 1; got max {np.max(m * tau):g} "
            f"(dead_time={tau:g} ns)"
        )
        raise ReadoutValueError(msg)
    return np.asarray(m / (1.0 - m * tau))


def paralyzable_true_rate(observed: npt.ArrayLike, dead_time: float) -> FloatArray:
    """Invert the paralyzable formula on its low-rate branch: :math:`n = -W_0(-m\\tau)/\\tau`.

    Raises
    ------
    ReadoutValueError
        If :math:`m\\tau > 1/e`, above the maximum observable rate.
    """
    m = _rates(observed, "observed")
    tau = _time(dead_time, "dead_time")
    if tau == 0.0:
        return m.copy()
    if np.any(m * tau > math.exp(-1.0)):
        msg = (
            f"observed rate times dead_time must be <= 1/e = {math.exp(-1.0):.6f} (the maximum "
            f"of a paralyzable counter); got max {np.max(m * tau):g}"
        )
        raise ReadoutValueError(msg)
    return np.asarray(-np.real(special.lambertw(-m * tau, 0)) / tau)


def poisson_probability(mean: npt.ArrayLike, k: int) -> FloatArray:
    """Probability of exactly ``k`` Poisson counts of the given mean, :math:`\\mu^k e^{-\\mu}/k!`."""
    mu = _rates(mean, "mean")
    if k < 0:
        msg = f"k={k} must be >= 0"
        raise ReadoutValueError(msg)
    return np.asarray(np.exp(special.xlogy(k, mu) - mu - special.gammaln(k + 1)))


def isolated_probability(rate: npt.ArrayLike, before: float, after: float) -> FloatArray:
    """Probability that a hit has no other hit within ``before`` ns before and ``after`` after.

    :math:`e^{-n(a + b)}`: one minus this is the pile-up probability of that window.
    """
    n = _rates(rate)
    window = _time(before, "before") + _time(after, "after")
    return np.asarray(np.exp(-n * window))


def pileup_probability(rate: npt.ArrayLike, before: float, after: float) -> FloatArray:
    """Probability :math:`1 - e^{-n(a+b)}` of at least one other hit in the window."""
    return np.asarray(1.0 - isolated_probability(rate, before, after))


def cluster_size_probability(rate: npt.ArrayLike, resolution: float, k: int) -> FloatArray:
    """Probability that a cluster of hits with gaps below ``resolution`` holds exactly ``k`` hits.

    Cluster sizes are geometric: :math:`p_k = e^{-n\\tau}(1 - e^{-n\\tau})^{k-1}`, ``k`` >= 1.
    The fraction of *hits* that end up in clusters of two or more (merged pulses) is
    :func:`merged_hit_fraction`.
    """
    if k < 1:
        msg = f"k={k} must be >= 1"
        raise ReadoutValueError(msg)
    q = paralyzable_live_fraction(rate, resolution)
    return np.asarray(q * (1.0 - q) ** (k - 1))


def merged_hit_fraction(rate: npt.ArrayLike, resolution: float) -> FloatArray:
    """Fraction of hits sharing their pulse with another hit: :math:`1 - e^{-2n\\tau}`.

    A hit stays alone only if neither neighbour lies within ``resolution`` (ns).
    """
    return pileup_probability(rate, resolution, resolution)


def _two_pulse_dips(shaper: Shaper, separation: float) -> bool:
    """True if the sum of two equal unit pulses ``separation`` ns apart has a local minimum."""
    t = np.linspace(0.0, separation + shaper.tail_time(1e-3), 4001)
    v = shaper.impulse_response(t) + shaper.impulse_response(t - separation)
    slope = np.diff(v)
    rising = slope > 0
    return bool(np.any(rising[1:] & ~rising[:-1]))


def pulse_pair_resolution(shaper: Shaper) -> float:
    """Smallest separation (ns) at which two equal pulses through ``shaper`` show two maxima.

    The sum :math:`h(t) + h(t - \\Delta)` of two CR-RC\\ :sup:`n` pulses has a dip between
    them once :math:`\\Delta` exceeds a threshold of order the peak time :math:`n\\tau`;
    below it the hit finder sees one pulse (two hits merge). Found by bisection to 1e-4 of
    the shaping time.
    """
    low, high = 0.0, 2.0 * shaper.tail_time(1e-3)
    while high - low > 1e-4 * shaper.tau:
        mid = 0.5 * (low + high)
        if _two_pulse_dips(shaper, mid):
            high = mid
        else:
            low = mid
    return high


def pileup_time(shaper: Shaper, fraction: float) -> float:
    """Time (ns) after a pulse's peak at which its tail falls below ``fraction`` of the peak.

    A later hit within this time reads the earlier pulse's tail as an amplitude error larger
    than ``fraction`` of the earlier amplitude. ``fraction`` in (0, 1).
    """
    if not 0.0 < fraction < 1.0:
        msg = f"fraction={fraction!r} must lie in (0, 1)"
        raise ReadoutValueError(msg)
    n = shaper.order

    def excess(x: float) -> float:
        return float(n * math.log(x / n) + n - x - math.log(fraction))

    x = float(optimize.brentq(excess, n, n + 50.0 * max(1.0, -math.log(fraction))))
    return x * shaper.tau - shaper.peak_time
