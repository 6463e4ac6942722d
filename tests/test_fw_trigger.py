"""Streaming fixed-point trigger: bit-exact behaviour, float references, overflow, latency."""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rfpmt.dsp.timing import cfd_time
from rfpmt.firmware_models.errors import FirmwareValueError, FixedPointOverflowError
from rfpmt.firmware_models.fixed_point import FixedFormat, Overflow, Rounding, quantize
from rfpmt.firmware_models.synthetic_pulses import PulseTrain, pulse_train
from rfpmt.firmware_models.trigger import (
    FLAG_NO_CROSSING,
    FLAG_OVERFLOW,
    FLAG_PILEUP,
    HIT_DTYPE,
    TriggerConfig,
    TriggerStream,
    _interpolate,
    _trigger_kernel,
    hit_record_layout,
    hit_times,
    latency_cycles,
    quantisation_bound,
    trigger_float,
)

Mode = Literal["cfd", "fraction", "le"]
BITS = 12
ADC = FixedFormat(BITS, BITS - 1, rounding=Rounding.HALF_EVEN)


@pytest.fixture(scope="module")
def train() -> PulseTrain:
    amplitudes = np.random.default_rng(7).uniform(0.15, 0.8, 300)
    return pulse_train(
        300,
        sample_period=1.0,
        shaping=1.5,
        amplitude=amplitudes,
        noise=0.001,
        spacing=48,
        seed=11,
    )


def _codes(train: PulseTrain) -> npt.NDArray[np.int64]:
    codes, _ = quantize(train.samples, ADC)
    return codes


def _ramp(step: int, start: int, n: int) -> npt.NDArray[np.int64]:
    """Integer ramp: 0 up to sample ``start``, then ``step`` per sample, then flat at 1500."""
    ramp = np.clip(step * (np.arange(n) - start), 0, 1500)
    return np.asarray(ramp, dtype=np.int64)


class TestAgainstFloatReference:
    @pytest.mark.parametrize("mode", ["cfd", "fraction", "le"])
    @pytest.mark.parametrize("rounding", list(Rounding))
    def test_within_documented_bound(
        self, train: PulseTrain, mode: Mode, rounding: Rounding
    ) -> None:
        config = TriggerConfig(
            threshold=150,
            mode=mode,
            sample_bits=BITS,
            delay=3,
            fraction=0.3,
            fraction_bits=7,
            cfd_frac_bits=4,
            fine_bits=9,
            window=16,
            rounding=rounding,
        )
        records = TriggerStream(config).process(_codes(train))
        reference = trigger_float(train.samples * 2.0 ** (BITS - 1), config)
        assert records.size == reference.times.size == 300
        assert np.all(reference.found)
        assert not np.any(records["flags"] & FLAG_NO_CROSSING)
        bound = quantisation_bound(config, reference, ADC.rounding)
        assert np.all(np.isfinite(bound))
        assert np.all(np.abs(hit_times(records, config) - reference.times) <= bound)
        # the bound is a few fine LSBs here, not a vacuous number
        assert np.max(bound) < 8 * 2.0**-config.fine_bits + 0.01

    def test_fraction_mode_float_chain_is_dsp_cfd(self, train: PulseTrain) -> None:
        config = TriggerConfig(
            threshold=150, mode="fraction", sample_bits=BITS, delay=3, fraction=0.3
        )
        x = train.samples * 2.0 ** (BITS - 1)
        reference = trigger_float(x, config)
        dsp = np.array(
            [
                cfd_time(x, a, a + config.window, 0.3, cubic=False, parabola=False)[0]
                for a in reference.arms
            ]
        )
        np.testing.assert_allclose(reference.times, dsp, rtol=0.0, atol=1e-9)
        records = TriggerStream(config).process(_codes(train))
        bound = quantisation_bound(config, reference, ADC.rounding)
        assert np.all(np.abs(hit_times(records, config) - dsp) <= bound)


class TestExactCases:
    def test_leading_edge_on_integer_ramp(self) -> None:
        config = TriggerConfig(threshold=25, mode="le", fine_bits=8, window=4)
        records = TriggerStream(config).process(_ramp(10, 2, 40))
        # x = 0, 0, 0, 10, 20, 30: threshold 25 is crossed at 4 + 5/10 samples
        assert records.tolist() == [(4, 128, 60, 0)]

    def test_cfd_on_integer_ramp_crosses_at_delay_over_one_minus_fraction(self) -> None:
        # f x(t) = x(t - D) on x = a (t - t0): t = t0 + D / (1 - f) = 10 + 2 / 0.5 = 14
        config = TriggerConfig(threshold=20, mode="cfd", delay=2, fraction=0.5, window=12)
        records = TriggerStream(config).process(_ramp(16, 10, 60))
        assert records["timestamp"].tolist() == [14]
        assert records["fine"].tolist() == [0]

    def test_truncating_fine_time(self) -> None:
        # (25 - 20) / 30 = 1/6 of a tick: 42.67 / 256 truncates to 42, rounds to 43
        ramp = np.array([0, 0, 20, 50, 80, 110, 140, 170], dtype=np.int64)
        for rounding, fine in ((Rounding.TRUNCATE, 42), (Rounding.HALF_UP, 43)):
            config = TriggerConfig(threshold=25, mode="le", window=4, rounding=rounding)
            assert TriggerStream(config).process(ramp)["fine"].tolist() == [fine]

    def test_timestamp_wraps_at_its_width(self) -> None:
        config = TriggerConfig(threshold=25, mode="le", window=4, timestamp_bits=8)
        stream = TriggerStream(config)
        stream.process(np.zeros(1000, dtype=np.int64))
        records = stream.process(_ramp(10, 2, 40))
        assert records["timestamp"].tolist() == [(1000 + 4) % 256]
        assert stream.tick == 1040

    def test_pileup_and_missing_crossing_flags(self) -> None:
        pulse = np.array([0, 100, 200, 300, 0, 0, 300, 300, 300, 300, 0, 0], dtype=np.int64)
        config = TriggerConfig(threshold=50, mode="cfd", delay=2, fraction=0.5, window=10)
        records = TriggerStream(config).process(np.tile(pulse, 3))
        assert np.all(records["flags"] & FLAG_PILEUP)
        short = TriggerConfig(threshold=50, mode="cfd", delay=4, fraction=0.5, window=2)
        flagged = TriggerStream(short).process(_ramp(16, 10, 60))
        assert flagged["flags"].tolist() == [FLAG_NO_CROSSING]
        # no zero crossing inside a 2-sample window: the record carries the arming sample
        assert flagged["timestamp"].tolist() == [14]  # x[13] = 48 < 50 <= x[14] = 64


class TestStreaming:
    def test_kernel_matches_py_func(self, train: PulseTrain) -> None:
        config = TriggerConfig(threshold=150, mode="fraction", delay=3, fraction=0.3)
        codes = _codes(train)[:2000]
        results = []
        for func in (_trigger_kernel, _trigger_kernel.py_func):
            state = np.zeros(14, dtype=np.int64)
            ring = np.zeros(config.window + config.delay, dtype=np.int64)
            out = np.zeros((codes.size // config.window + 2, 4), dtype=np.int64)
            n = func(codes, config._params(), state, ring, out)
            results.append((n, out[:n].tolist(), state.tolist(), ring.tolist()))
        assert results[0] == results[1]
        assert results[0][0] > 30

    def test_interpolate_matches_py_func(self) -> None:
        for num, den in ((1, 3), (2, 4), (3, 3), (5, 7)):
            for mode in Rounding:
                args = (num, den, 8, int(mode), 100)
                assert _interpolate(*args) == _interpolate.py_func(*args)
        assert _interpolate(3, 3, 8, 0, 100) == (101, 0)  # a full tick carries

    @settings(max_examples=25)
    @given(cuts=st.lists(st.integers(0, 4000), max_size=8), mode=st.sampled_from(["cfd", "le"]))
    def test_blocks_give_the_same_records(self, cuts: list[int], mode: Mode) -> None:
        codes = _codes(_shared_train())[:4000]
        config = TriggerConfig(threshold=150, mode=mode, delay=3, fraction=0.3)
        whole = TriggerStream(config).process(codes)
        stream = TriggerStream(config)
        parts = [stream.process(block) for block in np.split(codes, sorted(cuts))]
        assert np.concatenate(parts).tolist() == whole.tolist()

    def test_record_is_emitted_when_the_window_closes(self) -> None:
        config = TriggerConfig(threshold=25, mode="le", window=6)
        ramp = _ramp(10, 2, 40)
        stream = TriggerStream(config)
        arm = 5  # first sample >= 25
        assert stream.process(ramp[: arm + config.window - 1]).size == 0
        assert stream.process(ramp[arm + config.window - 1 : arm + config.window]).size == 1
        assert latency_cycles(config) == config.window - 1 + 3 + config.fine_bits

    def test_layout(self) -> None:
        config = TriggerConfig(threshold=25, sample_bits=14, fine_bits=10)
        assert hit_record_layout(config) == {
            "timestamp": 48,
            "fine": 10,
            "amplitude": 14,
            "flags": 4,
        }
        assert TriggerStream(config).process(np.zeros(0, dtype=np.int64)).dtype == HIT_DTYPE


_TRAIN_CACHE: list[PulseTrain] = []


def _shared_train() -> PulseTrain:
    if not _TRAIN_CACHE:
        _TRAIN_CACHE.append(pulse_train(100, sample_period=1.0, shaping=1.5, noise=0.002))
    return _TRAIN_CACHE[0]


class TestOverflow:
    # f = 1/2 (128 / 256): c = 12800, 32000, 6400, -32000 from sample 2 on (wide word: the
    # crossing is at 4 + 1/6). In 12 bits saturation keeps the signs, wrap-around does not.
    pulse = np.array([0, 0, 100, 250, 250, 250, 100, 0, 0, 0, 0, 0, 0, 0], dtype=np.int64)

    def _config(self, overflow: Overflow, cfd_bits: int | None) -> TriggerConfig:
        return TriggerConfig(
            threshold=50, delay=2, fraction=0.5, window=8, cfd_bits=cfd_bits, overflow=overflow
        )

    def test_wide_word_never_overflows(self) -> None:
        stream = TriggerStream(self._config(Overflow.RAISE, None))
        records = stream.process(np.tile(self.pulse, 4))
        assert stream.overflow_count == 0
        assert not np.any(records["flags"] & FLAG_OVERFLOW)

    def test_saturate_flags_and_keeps_the_crossing(self) -> None:
        wide = TriggerStream(self._config(Overflow.SATURATE, None)).process(self.pulse)
        stream = TriggerStream(self._config(Overflow.SATURATE, 12))
        narrow = stream.process(self.pulse)
        assert stream.overflow_count > 0
        assert narrow["flags"].tolist() == [FLAG_OVERFLOW]
        # the sign of c survives saturation: the crossing sample is unchanged
        assert narrow["timestamp"].tolist() == wide["timestamp"].tolist()

    def test_wrap_flags_and_corrupts(self) -> None:
        stream = TriggerStream(self._config(Overflow.WRAP, 12))
        records = stream.process(self.pulse)
        wide = TriggerStream(self._config(Overflow.WRAP, None)).process(self.pulse)
        assert stream.overflow_count > 0
        assert records.size == 1
        assert records["flags"][0] & FLAG_OVERFLOW
        assert wide["timestamp"].tolist() == [4]
        assert records["timestamp"].tolist() == [2]  # c[3] wrapped to -768: a false crossing

    def test_raise(self) -> None:
        stream = TriggerStream(self._config(Overflow.RAISE, 12))
        with pytest.raises(FixedPointOverflowError, match=r"overflowed at \d+ sample"):
            stream.process(self.pulse)

    def test_input_word_saturates(self) -> None:
        config = TriggerConfig(threshold=50, sample_bits=8, mode="le", window=4, baseline=-20)
        records = TriggerStream(config).process(np.array([0, 0, 200, 200, 0, 0, 0, 0]))
        assert records["amplitude"].tolist() == [127]
        assert records["flags"][0] & FLAG_OVERFLOW


class TestExceptions:
    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"threshold": 0}, r"threshold=0 is out of range: allowed integers 1 to 2047"),
            ({"threshold": 10, "mode": "dcfd"}, "mode='dcfd' must be one of"),
            ({"threshold": 10, "fraction": 1.0}, r"fraction=1.0 must be in \(0, 1\)"),
            ({"threshold": 10, "delay": 0}, "delay=0"),
            ({"threshold": 10, "window": 1}, "window=1"),
            ({"threshold": 10, "polarity": 0}, "polarity=0"),
            (
                {"threshold": 10, "cfd_frac_bits": 9},
                r"cfd_frac_bits=9 is out of range: allowed integers 0 to 8",
            ),
        ],
    )
    def test_bad_config(self, kwargs: dict[str, object], match: str) -> None:
        with pytest.raises(FirmwareValueError, match=match):
            TriggerConfig(**kwargs)

    def test_bad_samples(self) -> None:
        stream = TriggerStream(TriggerConfig(threshold=10))
        with pytest.raises(FirmwareValueError, match="integer codes"):
            stream.process(np.zeros(5))


class TestHysteresis:
    def test_noisy_tail_triggers_once_with_hysteresis(self) -> None:
        rng = np.random.default_rng(12)
        # a slow ramp through the threshold with noise of 10 codes: many crossings without
        # hysteresis, one per ramp with a hysteresis of 6 noise sigmas
        ramp = np.concatenate((np.linspace(0.0, 200.0, 200), np.linspace(200.0, 0.0, 200)))
        x = np.rint(np.tile(ramp, 5) + rng.normal(0.0, 10.0, 2000)).astype(np.int64)
        counts = {}
        for hysteresis in (0, 60):
            config = TriggerConfig(threshold=100, hysteresis=hysteresis, mode="le", window=4)
            records = TriggerStream(config).process(x)
            reference = trigger_float(x.astype(np.float64), config)
            # integer input: the float reference makes the same decisions, same crossings
            assert records.size == reference.times.size
            np.testing.assert_allclose(
                hit_times(records, config), reference.times, atol=2.0**-config.fine_bits
            )
            counts[hysteresis] = records.size
        assert counts[60] == 5
        assert counts[0] > 10

    def test_bad_hysteresis(self) -> None:
        with pytest.raises(
            FirmwareValueError, match=r"hysteresis=11 is out of range: allowed integers 0 to 10"
        ):
            TriggerConfig(threshold=10, hysteresis=11)
