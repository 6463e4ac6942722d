"""Choice of the CFD word width: timing resolution and bias of the fixed-point trigger versus
the float chain, on the same synthetic pulses.

For each input word width ``W`` the analog pulse train is digitised to ``W`` bits (full scale
+-1, rounding to nearest), streamed through :class:`~rfpmt.firmware_models.trigger.TriggerStream`,
and each pulse's fixed-point time is compared with the float chain on the unquantised samples:
:func:`rfpmt.dsp.timing.cfd_time` for the amplitude-fraction CFD (``mode="fraction"``), the
float form of the same algorithm (:func:`~rfpmt.firmware_models.trigger.trigger_float`) for the
delay-and-subtract CFD and the leading edge. The *extra resolution* is the standard deviation
of ``t_fixed - t_float`` (what the firmware adds in quadrature to the float chain), the *bias*
its mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from rfpmt.core.typing import FloatArray
from rfpmt.core.validation import check, integer, quantity
from rfpmt.dsp.timing import cfd_time
from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.firmware_models.fixed_point import FixedFormat, Rounding, quantize
from rfpmt.firmware_models.synthetic_pulses import PulseTrain
from rfpmt.firmware_models.trigger import (
    FLAG_NO_CROSSING,
    FLAG_OVERFLOW,
    TriggerConfig,
    TriggerStream,
    hit_times,
    trigger_float,
)

__all__ = [
    "WidthResult",
    "narrowest_width",
    "width_study",
]


_TIME = quantity("time", 0.0, low_open=True, unit="ns")


@dataclass(frozen=True)
class WidthResult:
    """Timing of the fixed-point trigger at one word width.

    Attributes
    ----------
    bits : int
        Input word width.
    n_pulses : int
        Pulses timed by both chains.
    resolution : float
        RMS of ``t_fixed - t_true`` (mean removed), ns.
    float_resolution : float
        RMS of ``t_float - t_true`` (mean removed), ns.
    extra_resolution : float
        Standard deviation of ``t_fixed - t_float``, ns.
    bias : float
        Mean of ``t_fixed - t_float``, ns.
    max_difference : float
        Largest ``|t_fixed - t_float|``, ns.
    """

    bits: int
    n_pulses: int
    resolution: float
    float_resolution: float
    extra_resolution: float
    bias: float
    max_difference: float


def _float_chain(train: PulseTrain, config: TriggerConfig) -> FloatArray:
    """Float-chain time (ns) of every pulse, NaN where the pulse gave no hit."""
    x = train.samples * 2.0 ** (config.sample_bits - 1)
    reference = trigger_float(x, config)
    if config.mode == "fraction":
        times = np.array(
            [
                cfd_time(
                    x,
                    int(arm),
                    int(arm) + config.window,
                    float(config.fraction),
                    cubic=False,
                    parabola=False,
                )[0]
                for arm in reference.arms
            ],
            dtype=np.float64,
        )
    else:
        times = reference.times
    return _per_pulse(train, times[reference.found] * train.sample_period)


def _per_pulse(train: PulseTrain, times: FloatArray) -> FloatArray:
    """The first hit time (ns) of each pulse, NaN for a pulse without a hit.

    A hit belongs to a pulse from a quarter of the pulse spacing before its start (linear
    interpolation over the onset can place a leading edge before the true start) to a quarter
    spacing before the next pulse.
    """
    out = np.full(train.start_times.size, np.nan)
    gap = float(np.min(np.diff(train.start_times))) if train.start_times.size > 1 else np.inf
    edges = train.start_times - 0.25 * min(gap, 4.0 * train.start_times[0])
    index = np.asarray(np.searchsorted(edges, times, side="right") - 1, np.int64)
    pulses, first = np.unique(index, return_index=True)
    keep = pulses >= 0
    out[pulses[keep]] = times[first[keep]]
    return out


def width_study(
    train: PulseTrain,
    config: TriggerConfig,
    bits: Sequence[int],
    *,
    threshold: float,
    hysteresis: float = 0.0,
) -> list[WidthResult]:
    """Resolution and bias of the fixed-point trigger for several input word widths.

    Parameters
    ----------
    train : PulseTrain
        Synthetic pulses (amplitudes in full-scale units).
    config : TriggerConfig
        Registers of the trigger; ``sample_bits`` and ``threshold`` are replaced per width.
    bits : sequence of int
        Input word widths to study (4 to 24).
    threshold : float
        Arming threshold, full-scale units, in (0, 1).
    hysteresis : float
        Re-arming hysteresis, full-scale units (at most ``threshold``).

    Returns
    -------
    list of WidthResult
        One per width, in the order given.

    Raises
    ------
    FirmwareValueError
        For a bad width or threshold, or a width at which no pulse was timed.
    """
    if not 0.0 < threshold < 1.0:
        msg = f"threshold={threshold!r} must be in (0, 1) of the full scale"
        raise FirmwareValueError(msg)
    results = []
    for width in bits:
        check(width, "bits", integer(4, 24), error=FirmwareValueError)
        code = max(1, round(threshold * 2 ** (width - 1)))
        rearm = round(hysteresis * 2 ** (width - 1))
        cfg = replace(
            config, sample_bits=width, threshold=code, hysteresis=min(rearm, code), cfd_bits=None
        )
        float_times = _float_chain(train, cfg)
        codes, _ = quantize(
            train.samples, FixedFormat(width, width - 1, rounding=Rounding.HALF_EVEN)
        )
        records = TriggerStream(cfg).process(codes)
        good = (records["flags"] & (FLAG_NO_CROSSING | FLAG_OVERFLOW)) == 0
        fixed_times = _per_pulse(train, hit_times(records[good], cfg) * train.sample_period)
        both = np.isfinite(fixed_times) & np.isfinite(float_times)
        n = int(np.count_nonzero(both))
        if n < 2:
            msg = f"bits={width}: only {n} pulse(s) timed by both chains; lower the threshold"
            raise FirmwareValueError(msg)
        truth = train.start_times[both]
        difference = fixed_times[both] - float_times[both]
        results.append(
            WidthResult(
                bits=width,
                n_pulses=n,
                resolution=float(np.std(fixed_times[both] - truth)),
                float_resolution=float(np.std(float_times[both] - truth)),
                extra_resolution=float(np.std(difference)),
                bias=float(np.mean(difference)),
                max_difference=float(np.max(np.abs(difference))),
            )
        )
    return results


def narrowest_width(results: Sequence[WidthResult], max_extra: float) -> WidthResult | None:
    """The narrowest width whose extra resolution is at most ``max_extra`` (ns), or None."""
    check(max_extra, "max_extra", _TIME, error=FirmwareValueError)
    passing = [r for r in results if r.extra_resolution <= max_extra]
    return min(passing, key=lambda r: r.bits) if passing else None
