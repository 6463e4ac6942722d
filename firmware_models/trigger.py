"""Streaming leading-edge discriminator and digital constant-fraction discriminators (CFD).

The model processes ADC samples one by one, as the FPGA does, with explicit state registers
that persist from one block of samples to the next (:class:`TriggerStream`); every value in the
datapath is an ``int64`` word of a declared width, so the hit records are bit-exact.

Modes
-----
``"cfd"``
    delay-and-subtract CFD: zero crossing of ``c[n] = f x[n] - x[n - delay]``.
``"fraction"``
    amplitude-fraction CFD, the algorithm of :func:`rfpmt.dsp.timing.cfd_time`: the peak of the
    window sets the threshold ``f * peak``, and the last upward crossing of it before the peak
    is interpolated (the firmware searches back through a history buffer).
``"le"``
    leading-edge discriminator at ``threshold``.

Datapath, per sample clock tick ``n``
-------------------------------------
1. ``x[n] = polarity * (adc[n] - baseline)``, fitted to ``sample_bits`` signed bits. A ring of
   ``window + delay`` registers keeps the history of ``x``.
2. The attenuation ``f_q = round(fraction * 2**fraction_bits)`` is an unsigned
   ``fraction_bits`` integer; the products ``f_q * x[n] - 2**fraction_bits * x[n - delay]``
   (``"cfd"``) and ``f_q * peak`` (``"fraction"``) are exact, then ``fraction_bits -
   cfd_frac_bits`` LSBs are dropped (``rounding``) and the result is fitted to ``cfd_bits``
   signed bits (``overflow``).
3. Arming: ``x[n-1] < threshold <= x[n]`` while idle.
4. Crossing: ``"cfd"``: the first ``n`` after arming with ``c[n-1] > 0 >= c[n]``; ``"le"``: the
   arming sample; ``"fraction"``: searching back from the peak, the last ``n`` with ``x[n-1] <
   f_q peak <= x[n]`` (down to ``delay`` samples before arming).
5. Interpolation: the fine time ``s[n-1] * 2**fine_bits / (s[n-1] - s[n])`` of the falling
   discriminator signal ``s`` (``c``, or the threshold minus ``x``) is an integer division
   rounded with ``rounding``; a result of ``2**fine_bits`` carries into the tick.
6. The peak of ``x`` over ``window`` samples from arming (the first maximum) is the
   amplitude; the hit record is emitted when the window closes, and the discriminator
   re-arms once ``x`` is below ``threshold - hysteresis`` (so that a noisy tail does not
   trigger again).

Hit record (:data:`HIT_DTYPE`), as the firmware emits it
--------------------------------------------------------
``timestamp``
    ``timestamp_bits`` (default 48) unsigned: sample tick ``n - 1`` before the crossing,
    modulo ``2**timestamp_bits``.
``fine``
    ``fine_bits`` unsigned: fraction of a tick after ``timestamp``, LSB ``2**-fine_bits``.
``amplitude``
    ``sample_bits`` signed: peak of ``x`` over the window.
``flags``
    4 bits: :data:`FLAG_NO_CROSSING`, :data:`FLAG_PILEUP`, :data:`FLAG_OVERFLOW`,
    :data:`FLAG_ADC_RANGE`.

The record appears :func:`latency_cycles` clock cycles after the arming sample.

Quantisation bound
------------------
Against the same algorithm in float64 on the unquantised samples (:func:`trigger_float`, and
for ``"fraction"`` also :func:`rfpmt.dsp.timing.cfd_time`), the fixed-point time of a hit
differs by at most (:func:`quantisation_bound`)

.. math:: |\\delta t| \\le \\frac{E}{\\Delta - 2E} + \\rho\\, 2^{-fine\\_bits}
          \\quad\\text{samples},

where ``Delta`` is the smallest fall per sample of the float discriminator signal over the
crossing segment and its neighbours, ``rho`` the rounding bound of one operation (1 LSB
truncating, 1/2 rounding to nearest), and ``E`` the largest error of the discriminator signal
at a sample, in input LSBs,

.. math:: E_{cfd} = E_{fraction} = (f_q + 1)\\,\\rho_{in} + |f_q - f|\\,x_{peak}
          + \\rho\\,2^{-cfd\\_frac\\_bits}, \\qquad E_{le} = \\rho_{in},

``rho_in`` being the rounding bound of the digitisation (the last term only when bits are
dropped). It holds exactly, not only to first order, for a crossing of the piecewise-linear
interpolant while ``E < Delta/2``, the same crossing is selected and no word overflows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import check, integer
from rfpmt.firmware_models.errors import FirmwareValueError, FixedPointOverflowError
from rfpmt.firmware_models.fixed_point import (
    MAX_BITS,
    Overflow,
    Rounding,
    divide_round,
    fit_word,
    rounding_error_bound,
    shift_round,
)

__all__ = [
    "FLAG_ADC_RANGE",
    "FLAG_BITS",
    "FLAG_NO_CROSSING",
    "FLAG_OVERFLOW",
    "FLAG_PILEUP",
    "HIT_DTYPE",
    "PIPELINE_REGISTERS",
    "FloatHits",
    "TriggerConfig",
    "TriggerStream",
    "hit_record_layout",
    "hit_times",
    "latency_cycles",
    "quantisation_bound",
    "trigger_float",
]

FLAG_NO_CROSSING: Final = 1
"""CFD found no zero crossing in the window; the timestamp is the arming tick, fine = 0."""
FLAG_PILEUP: Final = 2
"""The signal fell below ``threshold - hysteresis`` and rose again inside the window."""
FLAG_OVERFLOW: Final = 4
"""A datapath word saturated or wrapped inside the window."""
FLAG_ADC_RANGE: Final = 8
"""A sample of the window sat at the limit of the input word (amplitude clipped)."""
FLAG_BITS: Final = 4
"""Width of the ``flags`` field."""

HIT_DTYPE: Final = np.dtype(
    [("timestamp", np.int64), ("fine", np.int64), ("amplitude", np.int64), ("flags", np.int64)]
)
"""Hit record: field widths in :func:`hit_record_layout`, meaning in the module docstring."""

PIPELINE_REGISTERS: Final = 3
"""Registers between the ADC word and the divider input (input, product, difference)."""

# parameter vector of the kernel
_P_MODE, _P_POLARITY, _P_BASELINE, _P_SAMPLE_BITS, _P_DELAY, _P_FRACTION = range(6)
_P_FRACTION_BITS, _P_CFD_SHIFT, _P_CFD_BITS, _P_FINE_BITS, _P_THRESHOLD = range(6, 11)
_P_WINDOW, _P_ROUNDING, _P_WRAP, _P_TIMESTAMP_BITS, _P_REARM = range(11, 16)
_N_PARAMS = 16
# state registers
_S_TICK, _S_PHASE, _S_ARM_TICK, _S_AMPLITUDE, _S_FOUND, _S_CROSS_TICK = range(6)
_S_CROSS_FINE, _S_PREV_X, _S_PREV_C, _S_FLAGS, _S_BELOW, _S_RING_POS = range(6, 12)
_S_OVERFLOWS, _S_PEAK_TICK = 12, 13
_N_STATE = 14
_IDLE, _ARMED, _WAIT_LOW = 0, 1, 2
_MODE_LE, _MODE_CFD, _MODE_FRACTION = 0, 1, 2
_MODES: Final = {"le": _MODE_LE, "cfd": _MODE_CFD, "fraction": _MODE_FRACTION}


@dataclass(frozen=True)
class TriggerConfig:
    """Registers of the trigger firmware.

    Attributes
    ----------
    threshold : int
        Arming threshold on ``x``, input LSBs (> 0).
    hysteresis : int
        Re-arming needs ``x < threshold - hysteresis``, input LSBs (0 to ``threshold``).
    mode : {"cfd", "fraction", "le"}
        Delay-and-subtract CFD, amplitude-fraction CFD or leading-edge discriminator.
    sample_bits : int
        Signed width of the input word ``x`` (2 to 24).
    delay : int
        CFD delay, samples (>= 1); in ``"fraction"`` mode the samples kept before arming for
        the backward search.
    fraction : float
        CFD attenuation in (0, 1); quantised to ``fraction_bits``.
    fraction_bits : int
        Bits of the attenuation multiplier (1 to 16).
    cfd_frac_bits : int or None
        Fractional bits kept of the CFD signal (0 to ``fraction_bits``); ``None`` keeps all.
    cfd_bits : int or None
        Signed width of the CFD signal word; ``None`` is the width that cannot overflow,
        ``sample_bits + cfd_frac_bits + 1``.
    fine_bits : int
        Bits of the interpolated fine time (1 to 16).
    window : int
        Samples from arming to the emission of the record (2 to 4096); the crossing must
        fall inside it.
    baseline : int
        Baseline register subtracted from the ADC codes.
    polarity : {1, -1}
        -1 for negative pulses.
    rounding : Rounding
        Rounding of the CFD signal and of the fine-time division.
    overflow : Overflow
        ``SATURATE`` or ``WRAP`` set :data:`FLAG_OVERFLOW`; ``RAISE`` also raises
        :class:`FixedPointOverflowError` at the end of the block.
    timestamp_bits : int
        Width of the timestamp counter (1 to 62).
    fraction_code : int
        The attenuation register ``round(fraction * 2**fraction_bits)`` (derived, with
        ``rounding``; clipped to ``[1, 2**fraction_bits - 1]``).
    """

    threshold: int
    hysteresis: int = 0
    mode: Literal["cfd", "fraction", "le"] = "cfd"
    sample_bits: int = 12
    delay: int = 2
    fraction: float = 0.5
    fraction_bits: int = 8
    cfd_frac_bits: int | None = None
    cfd_bits: int | None = None
    fine_bits: int = 8
    window: int = 16
    baseline: int = 0
    polarity: int = 1
    rounding: Rounding = Rounding.TRUNCATE
    overflow: Overflow = Overflow.SATURATE
    timestamp_bits: int = 48
    fraction_code: int = field(init=False)

    def __post_init__(self) -> None:
        check(self.sample_bits, "sample_bits", integer(2, 24), error=FirmwareValueError)
        check(self.delay, "delay", integer(1, 4096), error=FirmwareValueError)
        check(self.fraction_bits, "fraction_bits", integer(1, 16), error=FirmwareValueError)
        check(self.fine_bits, "fine_bits", integer(1, 16), error=FirmwareValueError)
        check(self.window, "window", integer(2, 4096), error=FirmwareValueError)
        check(self.timestamp_bits, "timestamp_bits", integer(1, MAX_BITS), error=FirmwareValueError)
        check(
            self.threshold,
            "threshold",
            integer(1, (1 << (self.sample_bits - 1)) - 1),
            error=FirmwareValueError,
        )
        check(self.hysteresis, "hysteresis", integer(0, self.threshold), error=FirmwareValueError)
        check(self.baseline, "baseline", integer(-(1 << 30), 1 << 30), error=FirmwareValueError)
        if self.mode not in _MODES:
            msg = f"mode={self.mode!r} must be one of {sorted(_MODES)}"
            raise FirmwareValueError(msg)
        if self.polarity not in (1, -1):
            msg = f"polarity={self.polarity!r} must be 1 or -1"
            raise FirmwareValueError(msg)
        if not (0.0 < float(self.fraction) < 1.0):
            msg = f"fraction={self.fraction!r} must be in (0, 1)"
            raise FirmwareValueError(msg)
        object.__setattr__(self, "rounding", Rounding(self.rounding))
        object.__setattr__(self, "overflow", Overflow(self.overflow))
        if self.cfd_frac_bits is None:
            object.__setattr__(self, "cfd_frac_bits", self.fraction_bits)
        check(
            self.cfd_frac_bits,
            "cfd_frac_bits",
            integer(0, self.fraction_bits),
            error=FirmwareValueError,
        )
        if self.cfd_bits is None:
            object.__setattr__(self, "cfd_bits", self.sample_bits + self.cfd_word_frac + 1)
        check(
            self.cfd_bits,
            "cfd_bits",
            integer(2, MAX_BITS - self.fine_bits - 1),
            error=FirmwareValueError,
        )
        scaled = float(self.fraction) * (1 << self.fraction_bits)
        code = {
            Rounding.TRUNCATE: np.floor(scaled),
            Rounding.HALF_UP: np.floor(scaled + 0.5),
            Rounding.HALF_EVEN: np.rint(scaled),
        }[self.rounding]
        code = int(min(max(code, 1), (1 << self.fraction_bits) - 1))
        object.__setattr__(self, "fraction_code", code)

    @property
    def cfd_word_frac(self) -> int:
        """Fractional bits of the CFD signal word (``cfd_frac_bits`` resolved)."""
        return int(self.cfd_frac_bits if self.cfd_frac_bits is not None else self.fraction_bits)

    @property
    def fraction_quantised(self) -> float:
        """The attenuation the firmware applies, ``fraction_code / 2**fraction_bits``."""
        return self.fraction_code / (1 << self.fraction_bits)

    def _params(self) -> IntArray:
        params = np.zeros(_N_PARAMS, dtype=np.int64)
        params[_P_MODE] = _MODES[self.mode]
        params[_P_POLARITY] = self.polarity
        params[_P_BASELINE] = self.baseline
        params[_P_SAMPLE_BITS] = self.sample_bits
        params[_P_DELAY] = self.delay
        params[_P_FRACTION] = self.fraction_code
        params[_P_FRACTION_BITS] = self.fraction_bits
        params[_P_CFD_SHIFT] = self.fraction_bits - self.cfd_word_frac
        params[_P_CFD_BITS] = int(self.cfd_bits or 0)
        params[_P_FINE_BITS] = self.fine_bits
        params[_P_THRESHOLD] = self.threshold
        params[_P_REARM] = self.threshold - self.hysteresis
        params[_P_WINDOW] = self.window
        params[_P_ROUNDING] = int(self.rounding)
        params[_P_WRAP] = 1 if self.overflow == Overflow.WRAP else 0
        params[_P_TIMESTAMP_BITS] = self.timestamp_bits
        return params


def hit_record_layout(config: TriggerConfig) -> dict[str, int]:
    """Width in bits of each field of the hit record, in emission order (sum: record width)."""
    return {
        "timestamp": config.timestamp_bits,
        "fine": config.fine_bits,
        "amplitude": config.sample_bits,
        "flags": FLAG_BITS,
    }


def latency_cycles(config: TriggerConfig) -> int:
    """Clock cycles from the arming sample to the hit record at the output.

    ``window - 1`` samples to close the amplitude window, :data:`PIPELINE_REGISTERS`, and
    ``fine_bits`` stages of the pipelined divider (the crossing may be the last sample of the
    window); in ``"fraction"`` mode also the backward search, one history register per cycle
    (at most ``window + delay``).
    """
    search = config.window + config.delay if config.mode == "fraction" else 0
    return config.window - 1 + PIPELINE_REGISTERS + config.fine_bits + search


@kernel()
def _interpolate(num: int, den: int, fine_bits: int, rounding: int, tick: int) -> tuple[int, int]:
    """Fine time ``num / den`` of a tick in ``fine_bits``; a full tick carries over."""
    fine = divide_round(num << fine_bits, den, rounding)
    if fine >= 1 << fine_bits:
        return tick + 1, fine - (1 << fine_bits)
    return tick, fine


@kernel()
def _trigger_kernel(
    adc: IntArray, params: IntArray, state: IntArray, ring: IntArray, out: IntArray
) -> int:
    """Run the trigger state machine over one block of samples.

    Parameters
    ----------
    adc : ndarray of int64, shape (n,)
        ADC codes.
    params : ndarray of int64
        Register values (see ``TriggerConfig._params``).
    state : ndarray of int64
        State registers, updated in place.
    ring : ndarray of int64, shape (window + delay,)
        History registers of ``x``, updated in place.
    out : ndarray of int64, shape (>= n // window + 2, 4)
        Hit records (timestamp, fine, amplitude, flags) written from row 0.

    Returns
    -------
    int
        Number of records written.
    """
    mode = params[_P_MODE]
    polarity = params[_P_POLARITY]
    baseline = params[_P_BASELINE]
    sample_bits = params[_P_SAMPLE_BITS]
    delay = params[_P_DELAY]
    f_code = params[_P_FRACTION]
    f_bits = params[_P_FRACTION_BITS]
    cfd_shift = params[_P_CFD_SHIFT]
    cfd_bits = params[_P_CFD_BITS]
    fine_bits = params[_P_FINE_BITS]
    threshold = params[_P_THRESHOLD]
    rearm = params[_P_REARM]
    window = params[_P_WINDOW]
    rounding = params[_P_ROUNDING]
    wrap = params[_P_WRAP] == 1
    ts_mask = (1 << params[_P_TIMESTAMP_BITS]) - 1
    size = ring.size
    x_max = (1 << (sample_bits - 1)) - 1
    x_min = -x_max - 1
    cfd_scale = f_bits - cfd_shift
    tick = state[_S_TICK]
    phase = state[_S_PHASE]
    arm_tick = state[_S_ARM_TICK]
    amplitude = state[_S_AMPLITUDE]
    peak_tick = state[_S_PEAK_TICK]
    found = state[_S_FOUND]
    cross_tick = state[_S_CROSS_TICK]
    cross_fine = state[_S_CROSS_FINE]
    prev_x = state[_S_PREV_X]
    prev_c = state[_S_PREV_C]
    flags = state[_S_FLAGS]
    below = state[_S_BELOW]
    pos = state[_S_RING_POS]
    overflows = state[_S_OVERFLOWS]
    n_out = 0
    for i in range(adc.size):
        x, overflow = fit_word(polarity * (adc[i] - baseline), sample_bits, True, wrap)
        ring[pos] = x
        c = 0
        if mode == _MODE_CFD:
            x_delayed = ring[pos - delay if pos >= delay else pos - delay + size]
            c, over_c = fit_word(
                shift_round(f_code * x - (x_delayed << f_bits), cfd_shift, rounding),
                cfd_bits,
                True,
                wrap,
            )
            overflow = overflow or over_c
        if overflow:
            overflows += 1
        if phase == _IDLE:
            if prev_x < threshold <= x:
                phase = _ARMED
                arm_tick = tick
                amplitude = x
                peak_tick = tick
                flags = 0
                below = 0
                found = 0
                if mode == _MODE_LE:
                    cross_tick, cross_fine = _interpolate(
                        threshold - prev_x, x - prev_x, fine_bits, rounding, tick - 1
                    )
                    found = 1
        elif phase == _ARMED:
            if x > amplitude:
                amplitude = x
                peak_tick = tick
            if x < rearm:
                below = 1
            elif below == 1:
                flags |= FLAG_PILEUP
            if mode == _MODE_CFD and found == 0 and prev_c > 0 >= c:
                cross_tick, cross_fine = _interpolate(
                    prev_c, prev_c - c, fine_bits, rounding, tick - 1
                )
                found = 1
        elif x < rearm:
            phase = _IDLE
        if phase == _ARMED:
            if overflow:
                flags |= FLAG_OVERFLOW
            if x in (x_max, x_min):
                flags |= FLAG_ADC_RANGE
            if tick - arm_tick + 1 >= window:
                if mode == _MODE_FRACTION:
                    level, over_t = fit_word(
                        shift_round(f_code * amplitude, cfd_shift, rounding), cfd_bits, True, wrap
                    )
                    if over_t:
                        overflows += 1
                        flags |= FLAG_OVERFLOW
                    # search back from the peak through the history ring
                    k = peak_tick - 1
                    while k >= max(tick - size + 1, 0) and found == 0:
                        low = ring[k % size] << cfd_scale
                        high = ring[(k + 1) % size] << cfd_scale
                        if low < level <= high:
                            cross_tick, cross_fine = _interpolate(
                                level - low, high - low, fine_bits, rounding, k
                            )
                            found = 1
                        k -= 1
                if found == 1:
                    out[n_out, 0] = cross_tick & ts_mask
                    out[n_out, 1] = cross_fine
                else:
                    out[n_out, 0] = arm_tick & ts_mask
                    out[n_out, 1] = 0
                    flags |= FLAG_NO_CROSSING
                out[n_out, 2] = amplitude
                out[n_out, 3] = flags
                n_out += 1
                phase = _IDLE if x < rearm else _WAIT_LOW
        prev_x = x
        prev_c = c
        tick += 1
        pos = pos + 1 if pos + 1 < size else 0
    state[_S_TICK] = tick
    state[_S_PHASE] = phase
    state[_S_ARM_TICK] = arm_tick
    state[_S_AMPLITUDE] = amplitude
    state[_S_PEAK_TICK] = peak_tick
    state[_S_FOUND] = found
    state[_S_CROSS_TICK] = cross_tick
    state[_S_CROSS_FINE] = cross_fine
    state[_S_PREV_X] = prev_x
    state[_S_PREV_C] = prev_c
    state[_S_FLAGS] = flags
    state[_S_BELOW] = below
    state[_S_RING_POS] = pos
    state[_S_OVERFLOWS] = overflows
    return n_out


class TriggerStream:
    """The trigger firmware with its state registers, fed block by block.

    Splitting a sample stream into blocks of any size gives the same records as feeding it
    at once (the state persists across :meth:`process` calls).

    Parameters
    ----------
    config : TriggerConfig
        Register values.
    """

    def __init__(self, config: TriggerConfig) -> None:
        self.config = config
        self._params = config._params()
        self._state = np.zeros(_N_STATE, dtype=np.int64)
        self._ring = np.zeros(config.window + config.delay, dtype=np.int64)

    @property
    def tick(self) -> int:
        """Number of samples processed so far (the untruncated timestamp counter)."""
        return int(self._state[_S_TICK])

    @property
    def overflow_count(self) -> int:
        """Samples so far at which a datapath word saturated or wrapped."""
        return int(self._state[_S_OVERFLOWS])

    def process(self, adc: npt.ArrayLike) -> npt.NDArray[np.void]:
        """Feed a block of ADC codes and return the hit records emitted meanwhile.

        Parameters
        ----------
        adc : array_like of int, shape (n,)
            ADC codes in sample order.

        Returns
        -------
        ndarray of :data:`HIT_DTYPE`, shape (n_hits,)
            Records in emission order.

        Raises
        ------
        FirmwareValueError
            If ``adc`` is not a 1-d integer array.
        FixedPointOverflowError
            With ``overflow=RAISE``, if a word overflowed in this block (the state has then
            advanced past the block, as the hardware would have).
        """
        codes = np.asarray(adc)
        if codes.ndim != 1 or codes.dtype.kind not in "iu":
            msg = f"adc must be a 1-d array of integer codes; got shape {codes.shape}, "
            msg += f"dtype {codes.dtype}"
            raise FirmwareValueError(msg)
        before = self.overflow_count
        out = np.zeros((codes.size // self.config.window + 2, 4), dtype=np.int64)
        n_hits = _trigger_kernel(
            np.ascontiguousarray(codes, dtype=np.int64), self._params, self._state, self._ring, out
        )
        if self.config.overflow == Overflow.RAISE and self.overflow_count > before:
            msg = (
                f"trigger datapath overflowed at {self.overflow_count - before} sample(s) of "
                f"this block (sample_bits={self.config.sample_bits}, "
                f"cfd_bits={self.config.cfd_bits}); widen the words or lower the input range"
            )
            raise FixedPointOverflowError(msg)
        records = np.zeros(n_hits, dtype=HIT_DTYPE)
        for index, name in enumerate(HIT_DTYPE.names or ()):
            records[name] = out[:n_hits, index]
        return records


def hit_times(records: npt.NDArray[np.void], config: TriggerConfig) -> FloatArray:
    """Hit times in sample ticks, ``timestamp + fine / 2**fine_bits`` (float64 at the edge)."""
    return records["timestamp"].astype(np.float64) + np.ldexp(
        records["fine"].astype(np.float64), -config.fine_bits
    )


@dataclass(frozen=True)
class FloatHits:
    """Hits of the float reference (:func:`trigger_float`).

    Attributes
    ----------
    times : ndarray of float64
        Crossing time, samples from the first sample.
    amplitudes : ndarray of float64
        Peak of ``x`` over the window, input LSBs.
    around : ndarray of float64, shape (n_hits, 4)
        Discriminator signal at the samples ``crossing - 2 .. crossing + 1``, input LSBs: ``c``
        for the CFD, the threshold minus ``x`` otherwise (zeros where no crossing was found).
    found : ndarray of bool
        Whether a crossing was found in the window (else ``times`` is the arming sample).
    arms : ndarray of int64
        Arming sample of each hit (the window is ``arms[i] : arms[i] + window``).
    """

    times: FloatArray
    amplitudes: FloatArray
    around: FloatArray
    found: npt.NDArray[np.bool_]
    arms: IntArray


def trigger_float(x: npt.ArrayLike, config: TriggerConfig) -> FloatHits:
    """The trigger algorithm of :class:`TriggerStream` in float64 (the reference chain).

    Same arming, window and re-arming logic, the same crossing selection and the same linear
    interpolation, with exact arithmetic in float64: no digitisation, the exact ``fraction``, no
    rounding. The CFD signal is computed with numpy over the whole stream; only the
    arming decisions loop, once per hit.

    Parameters
    ----------
    x : array_like of float, shape (n,)
        Baseline-subtracted, polarity-corrected samples in input LSBs (unquantised).
    config : TriggerConfig
        Registers (``threshold``, ``hysteresis``, ``mode``, ``delay``, ``fraction``,
        ``window``).

    Returns
    -------
    FloatHits
        One entry per hit, in time order.
    """
    samples = np.asarray(x, dtype=np.float64)
    threshold = float(config.threshold)
    rearm = threshold - float(config.hysteresis)
    low_samples = np.flatnonzero(samples < rearm)
    fraction = float(config.fraction)
    previous = np.concatenate(([0.0], samples[:-1]))
    cfd = None
    if config.mode == "cfd":
        delayed = np.concatenate((np.zeros(config.delay), samples))[: samples.size]
        cfd = fraction * samples - delayed
    edges = np.flatnonzero((previous < threshold) & (samples >= threshold))
    times: list[float] = []
    amplitudes: list[float] = []
    around: list[FloatArray] = []
    found: list[bool] = []
    arms: list[int] = []
    next_allowed = 0
    for arm in edges.tolist():
        if arm < next_allowed:
            continue
        end = arm + config.window
        if end > samples.size:
            break
        # idle again after the first sample below the re-arm level from the window's last on
        first_low = int(np.searchsorted(low_samples, end - 1))
        has_low = first_low < low_samples.size
        next_allowed = int(low_samples[first_low]) + 1 if has_low else samples.size
        arms.append(arm)
        peak = arm + int(np.argmax(samples[arm:end]))
        amplitudes.append(float(samples[peak]))
        # discriminator signal s falling through zero at the crossing: t = n - 1 + s0 / (s0 - s1)
        level = 0.0
        if cfd is not None:
            hits = np.flatnonzero((cfd[arm : end - 1] > 0.0) & (cfd[arm + 1 : end] <= 0.0))
            crossing = arm + 1 + int(hits[0]) if hits.size else -1
        else:
            level = threshold if config.mode == "le" else fraction * float(samples[peak])
            crossing = arm
            if config.mode == "fraction":
                low = max(arm - config.delay, 0)
                back = np.flatnonzero(
                    (samples[low:peak] < level) & (samples[low + 1 : peak + 1] >= level)
                )
                crossing = low + 1 + int(back[-1]) if back.size else -1
        found.append(bool(crossing >= 0))
        if crossing < 0:
            times.append(float(arm))
            around.append(np.zeros(4))
            continue
        # samples crossing-2 .. crossing+1: x = 0 (reset) before the stream, the last after it
        index = np.arange(crossing - 2, crossing + 2)
        inside = np.clip(index, 0, samples.size - 1)
        if cfd is not None:
            local = np.where(index < 0, 0.0, cfd[inside])
        else:
            local = level - np.where(index < 0, 0.0, samples[inside])
        around.append(local)
        times.append(crossing - 1 + local[1] / (local[1] - local[2]))
    return FloatHits(
        times=np.asarray(times, dtype=np.float64),
        amplitudes=np.asarray(amplitudes, dtype=np.float64),
        around=np.asarray(around, dtype=np.float64).reshape(-1, 4),
        found=np.asarray(found, dtype=np.bool_),
        arms=np.asarray(arms, dtype=np.int64),
    )


def quantisation_bound(
    config: TriggerConfig, hits: FloatHits, input_rounding: Rounding
) -> FloatArray:
    """Bound of ``|t_fixed - t_float|`` per hit, samples (formula in the module docstring).

    ``Delta`` is the fall of the float discriminator signal over the crossing segment, and
    over a neighbouring segment too where the perturbed crossing may move into it (the shared
    sample lies within ``E`` of zero).

    Parameters
    ----------
    config : TriggerConfig
        Registers of the fixed-point model.
    hits : FloatHits
        The float reference hits (:func:`trigger_float` on the unquantised samples).
    input_rounding : Rounding
        Rounding of the digitisation that produced the ADC codes.

    Returns
    -------
    ndarray of float64, shape (n_hits,)
        The bound; ``inf`` where ``E >= Delta / 2`` or no crossing was found (the bound does
        not apply there).
    """
    rho_in = rounding_error_bound(input_rounding)
    rho = rounding_error_bound(config.rounding)
    if config.mode == "le":
        error = np.full(hits.times.shape, rho_in)
    else:
        f_q = config.fraction_quantised
        dropped = config.cfd_word_frac < config.fraction_bits
        error = (
            (f_q + 1.0) * rho_in
            + abs(f_q - float(config.fraction)) * hits.amplitudes
            + (rho * 2.0**-config.cfd_word_frac if dropped else 0.0)
        )
    s = hits.around
    falls = -np.diff(s, axis=1)
    delta = falls[:, 1].copy()
    delta = np.where(s[:, 1] <= error, np.minimum(delta, falls[:, 0]), delta)
    delta = np.where(s[:, 2] >= -error, np.minimum(delta, falls[:, 2]), delta)
    usable = hits.found & (delta > 2.0 * error)
    bound: FloatArray = np.full(hits.times.shape, np.inf)
    bound[usable] = error[usable] / (delta[usable] - 2.0 * error[usable])
    return bound + rho * 2.0**-config.fine_bits
