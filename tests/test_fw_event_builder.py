"""Event builder: dead time, FIFO overflow onset, link throughput and backpressure."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hepunits import MHz, ns
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.firmware_models import event_builder as eb
from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.readout import deadtime


def _poisson_ticks(rate_per_tick: float, n: int, seed: int) -> np.ndarray:
    gaps = np.random.default_rng(seed).exponential(1.0 / rate_per_tick, n)
    return np.floor(np.cumsum(gaps)).astype(np.int64)


class TestOverflowOnset:
    @pytest.mark.parametrize(
        ("depth", "word_bits", "link_bits", "words_per_hit", "period"),
        [
            (100, 64, 32, 1, 1),  # 1 word/tick in, 0.5 out: overflow after 200 ticks
            (1000, 64, 40, 1, 1),  # 0.625 out
            (256, 32, 24, 3, 2),  # 1.5 words/tick in, 0.75 out
            (4096, 64, 64, 2, 1),  # 2 in, 1 out
        ],
    )
    def test_periodic_input_overflows_where_the_arithmetic_says(
        self, depth: int, word_bits: int, link_bits: int, words_per_hit: int, period: int
    ) -> None:
        config = eb.EventBuilderConfig(
            fifo_depth=depth,
            word_bits=word_bits,
            link_bits_per_tick=link_bits,
            words_per_hit=words_per_hit,
        )
        ticks = np.arange(0, 40 * depth * period, period, dtype=np.int64)
        result = eb.build_events(ticks, config)
        onset = eb.overflow_onset(1.0 / (period * config.tick), config) / config.tick
        assert onset == pytest.approx(
            depth / (words_per_hit / period - link_bits / word_bits), rel=1e-12
        )
        # the fill level grows by (in - out) per tick, in steps of one hit and one word
        slack = period + (words_per_hit + 1) / (words_per_hit / period - link_bits / word_bits)
        assert abs(ticks[result.first_overflow] - onset) <= slack
        assert np.all(result.status[: result.first_overflow] == eb.ACCEPTED)
        assert result.occupancy.max() <= depth

    def test_input_below_drain_never_overflows(self) -> None:
        config = eb.EventBuilderConfig(fifo_depth=16, word_bits=64, link_bits_per_tick=40)
        ticks = np.arange(0, 200_000, 2, dtype=np.int64)  # 0.5 words/tick < 0.625
        result = eb.build_events(ticks, config)
        assert result.first_overflow == -1
        assert result.counts()["accepted"] == ticks.size
        assert result.occupancy.max() <= 1
        assert eb.overflow_onset(0.5 / config.tick, config) == math.inf

    def test_isolated_hit_latency(self) -> None:
        config = eb.EventBuilderConfig(word_bits=64, link_bits_per_tick=40, words_per_hit=3)
        result = eb.build_events(np.array([1000, 5000], dtype=np.int64), config)
        # 3 words x 64 bits at 40 bits per tick: ceil(192 / 40) = 5 ticks
        np.testing.assert_array_equal(result.departure, [1005, 5005])

    def test_saturated_throughput_is_the_link_bandwidth(self) -> None:
        config = eb.EventBuilderConfig(fifo_depth=512, word_bits=64, link_bits_per_tick=40)
        ticks = _poisson_ticks(1.2, 400_000, 21)  # 1.2 words/tick in, 0.625 out
        result = eb.build_events(ticks, config)
        accepted = result.counts()["accepted"]
        duration = ticks[-1] - ticks[0]
        # conservation: words out = drain x time, up to the FIFO content at either end
        assert abs(accepted - 0.625 * duration) <= config.fifo_depth + 2
        assert eb.link_bandwidth(config) * ns == pytest.approx(10.0)  # 10 Gbit/s

    def test_poisson_onset_near_arithmetic(self) -> None:
        depth = 4000
        config = eb.EventBuilderConfig(fifo_depth=depth, word_bits=64, link_bits_per_tick=32)
        rate = 1.0  # hits per tick, 0.5 words/tick drained: excess 0.5
        onsets = []
        for seed in range(8):
            ticks = _poisson_ticks(rate, 40_000, 100 + seed)
            result = eb.build_events(ticks, config)
            onsets.append(ticks[result.first_overflow])
        expected = depth / (rate - 0.5)
        # fill after t ticks: mean 0.5 t, variance ~ rate t (Poisson arrivals); the first
        # passage time to D has sd ~ sqrt(rate * T) / 0.5 with T = expected
        sigma = math.sqrt(rate * expected) / 0.5
        assert abs(np.mean(onsets) - expected) < 4 * sigma / math.sqrt(len(onsets)) + 2


class TestDeadTime:
    def test_nonparalyzable_matches_formula(self) -> None:
        tau = 1000
        config = eb.EventBuilderConfig(dead_time_ticks=tau, fifo_depth=1 << 20)
        rate = 1.0 / tau
        ticks = _poisson_ticks(rate, 200_000, 31)
        kept = eb.build_events(ticks, config).counts()["accepted"]
        p = float(deadtime.nonparalyzable_live_fraction(rate, tau))
        # hits consumed per kept hit: 1 + Poisson(n tau): Var(kept) ~ N x / (1 + x)^3
        x = rate * tau
        sigma = math.sqrt(ticks.size * x / (1 + x) ** 3)
        # flooring to ticks shortens gaps by < 1 tick: a bias below 1/tau relative
        assert abs(kept - ticks.size * p) < 4 * sigma + ticks.size * p / tau

    def test_paralyzable_matches_formula(self) -> None:
        tau = 1000
        config = eb.EventBuilderConfig(
            dead_time_ticks=tau, dead_time_model="paralyzable", fifo_depth=1 << 20
        )
        rate = 2.0 / tau
        ticks = _poisson_ticks(rate, 200_000, 32)
        counts = eb.build_events(ticks, config).counts()
        p = float(deadtime.paralyzable_live_fraction(rate, tau))
        sigma = math.sqrt(ticks.size * p * (1 - p))
        assert abs(counts["accepted"] - ticks.size * p) < 4 * sigma + ticks.size * p * 2 / tau
        assert counts["accepted"] + counts["dead"] == ticks.size


class TestBackpressure:
    def test_backpressure_turns_overflow_into_busy(self) -> None:
        common = {"fifo_depth": 64, "word_bits": 64, "link_bits_per_tick": 32, "words_per_hit": 2}
        ticks = _poisson_ticks(0.6, 50_000, 41)  # 1.2 words/tick in, 0.5 out
        free = eb.build_events(ticks, eb.EventBuilderConfig(**common))
        held = eb.build_events(ticks, eb.EventBuilderConfig(backpressure=True, **common))
        assert free.counts()["overflow"] > 0
        assert held.counts()["overflow"] == 0
        assert held.counts()["busy"] > 0
        assert held.occupancy.max() <= 64

    def test_hysteresis(self) -> None:
        config = eb.EventBuilderConfig(
            fifo_depth=100,
            word_bits=64,
            link_bits_per_tick=32,
            backpressure=True,
            high_watermark=50,
            low_watermark=10,
        )
        ticks = np.arange(0, 2000, dtype=np.int64)
        result = eb.build_events(ticks, config)
        status, occupancy = result.status, result.occupancy
        busy_runs = np.flatnonzero(np.diff((status == eb.BUSY).astype(int)) == -1) + 1
        assert busy_runs.size > 2
        # accepting resumes only once the FIFO has drained to the low watermark
        for i in busy_runs:
            assert occupancy[i - 1] <= 10 + 1
        assert occupancy.max() <= 50


class TestInterface:
    def test_kernel_matches_python(self) -> None:
        config = eb.EventBuilderConfig(
            fifo_depth=32, link_bits_per_tick=24, dead_time_ticks=3, backpressure=True
        )
        ticks = _poisson_ticks(0.7, 5000, 51)
        high, low = config.watermarks
        outputs = []
        for function in (eb._event_builder_kernel, eb._event_builder_kernel.py_func):
            arrays = (
                np.zeros(ticks.size, np.int8),
                np.zeros(ticks.size, np.int64),
                np.zeros(ticks.size, np.int64),
            )
            first = function(ticks, 3, False, 32, 1, 64, 24, True, high, low, *arrays)
            outputs.append((first, *arrays))
        assert outputs[0][0] == outputs[1][0]
        for a, b in zip(outputs[0][1:], outputs[1][1:], strict=True):
            np.testing.assert_array_equal(a, b)

    @given(
        gaps=st.lists(st.integers(min_value=0, max_value=20), min_size=1, max_size=300),
        depth=st.integers(min_value=1, max_value=40),
        link=st.integers(min_value=1, max_value=128),
        dead=st.integers(min_value=0, max_value=5),
        backpressure=st.booleans(),
    )
    def test_invariants(
        self, gaps: list[int], depth: int, link: int, dead: int, backpressure: bool
    ) -> None:
        config = eb.EventBuilderConfig(
            fifo_depth=depth,
            link_bits_per_tick=link,
            dead_time_ticks=dead,
            backpressure=backpressure,
        )
        ticks = np.cumsum(np.asarray(gaps, dtype=np.int64))
        result = eb.build_events(ticks, config)
        assert sum(result.counts().values()) == ticks.size
        assert np.all(result.occupancy <= depth)
        accepted = result.status == eb.ACCEPTED
        # first in, first out (a link faster than one word per tick sends several per tick)
        assert np.all(np.diff(result.departure[accepted]) >= 0)
        assert np.all(result.departure[accepted] > ticks[accepted])
        if backpressure:
            assert result.counts()["overflow"] == 0

    def test_exceptions(self) -> None:
        config = eb.EventBuilderConfig()
        with pytest.raises(FirmwareValueError, match="sorted"):
            eb.build_events(np.array([3, 2], dtype=np.int64), config)
        with pytest.raises(FirmwareValueError, match="integer array"):
            eb.build_events(np.array([0.5, 1.0]), config)
        with pytest.raises(FirmwareValueError, match="fifo_depth"):
            eb.EventBuilderConfig(fifo_depth=0)
        with pytest.raises(FirmwareValueError, match="dead_time_model"):
            eb.EventBuilderConfig(dead_time_model="sometimes")
        with pytest.raises(FirmwareValueError, match="watermarks"):
            eb.EventBuilderConfig(high_watermark=10, low_watermark=10)
        with pytest.raises(FirmwareValueError, match="hit_rate"):
            eb.overflow_onset(-1.0, config)
        with pytest.raises(FirmwareValueError, match="finite and >= 0 ns"):
            eb.ticks_from_times([-1.0], config)

    def test_ticks_from_times(self) -> None:
        config = eb.EventBuilderConfig(clock_frequency=250 * MHz)
        np.testing.assert_array_equal(
            eb.ticks_from_times([0.0, 3.9, 4.0, 8.1], config), [0, 0, 1, 2]
        )


def test_numpy_integers_are_stored_as_int() -> None:
    config = eb.EventBuilderConfig(fifo_depth=np.int64(16), words_per_hit=np.int32(2))
    assert type(config.fifo_depth) is int
    assert type(config.words_per_hit) is int
    assert json.loads(json.dumps(config.fifo_depth)) == 16
