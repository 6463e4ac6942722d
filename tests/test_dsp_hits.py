"""Hit finding: hysteresis intervals (hypothesis), pile-up, saturation and status flags."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from hepunits import ns
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rfpmt.dsp import find_pulses, flags, synthetic
from rfpmt.dsp.hitfinding import active_words, find_hits, next_active
from rfpmt.dsp.pulses import process_waveforms

DT = 0.2 * ns
TEMPLATE = synthetic.mcp_template()
EVERYTHING = np.ones(1, np.uint64)  # one tile of the whole record, active


def _hits(y: np.ndarray, arm: float, disarm: float, min_gap: int, capacity: int = 64) -> tuple:
    starts = np.zeros(capacity, np.int64)
    stops = np.zeros(capacity, np.int64)
    bits = np.zeros(capacity, np.uint32)
    peaks = np.zeros(capacity, np.int64)
    n, overflow = find_hits(
        y, EVERYTHING, y.size, arm, disarm, min_gap, 1e9, 0, starts, stops, bits, peaks
    )
    return starts[:n], stops[:n], bits[:n], peaks[:n], overflow


@given(
    y=arrays(np.float64, st.integers(1, 300), elements=st.floats(-5, 20)),
    arm=st.floats(1, 10),
    hysteresis=st.floats(0, 5),
    min_gap=st.integers(0, 12),
)
def test_hit_intervals(y: np.ndarray, arm: float, hysteresis: float, min_gap: int) -> None:
    disarm = arm - hysteresis
    starts, stops, bits, peaks, overflow = _hits(y, arm, disarm, min_gap, capacity=y.size)
    assert not overflow
    # the peak of each hit is the first maximum of its interval, as numpy finds it
    assert [a + int(np.argmax(y[a:b])) for a, b in zip(starts, stops, strict=True)] == list(peaks)
    # sorted, disjoint, separated by at least min_gap
    assert np.all(starts < stops)
    assert np.all(starts[1:] - stops[:-1] >= max(min_gap, 1))
    # a hit starts at an arm crossing and ends at the first sample below disarm
    assert np.all(y[starts] >= arm)
    inside = stops < y.size
    assert np.all(y[stops[inside]] < disarm)
    assert np.array_equal(bits & flags.TRUNCATED > 0, ~inside)
    # every sample at or above arm is inside a hit
    covered = np.zeros(y.size, bool)
    for a, b in zip(starts, stops, strict=True):
        covered[a:b] = True
    assert np.all(covered[y >= arm])
    # between hits nothing reaches arm; with min_gap = 0 nothing inside a hit is below disarm
    if min_gap <= 1:
        for a, b in zip(starts, stops, strict=True):
            assert np.all(y[a:b] >= disarm)


@given(
    y=arrays(np.float64, st.integers(1, 200), elements=st.floats(-5, 20)),
    capacity=st.integers(1, 4),
)
def test_overflow_keeps_the_first_hits(y: np.ndarray, capacity: int) -> None:
    all_starts, all_stops, _, _, _ = _hits(y, 6.0, 3.0, 2, capacity=y.size)
    starts, stops, _, _, overflow = _hits(y, 6.0, 3.0, 2, capacity=capacity)
    assert overflow == (all_starts.size > capacity)
    assert np.array_equal(starts, all_starts[:capacity])
    assert np.array_equal(stops, all_stops[:capacity])


def test_noisy_tail_is_one_hit() -> None:
    # a pulse whose tail wiggles around the arm threshold: hysteresis plus min_gap keep it one
    y = np.zeros(200)
    y[50:60] = 40.0
    y[60:100] = 5.0 + 3.0 * np.sin(np.arange(40) * 1.3)  # crosses arm = 5 many times
    starts, stops, _, _, _ = _hits(y, 5.0, 1.0, 5)
    assert starts.size == 1
    assert starts[0] == 50
    assert stops[0] == 100
    # without hysteresis (disarm = arm) and no gap the same tail gives many hits
    assert _hits(y, 5.0, 5.0, 0)[0].size > 5


def _record(starts: list[float], amplitude: float = 200.0, n: int = 1024) -> np.ndarray:
    rng = np.random.default_rng(5)
    x = sum(
        synthetic.waveforms(TEMPLATE, n, DT, np.array([s]), amplitude, noise=0.0) for s in starts
    )
    return synthetic.quantise(2000 + x + rng.normal(0, 2, (1, n)))


def test_one_isolated_pulse_gives_one_hit_over_many_records() -> None:
    rng = np.random.default_rng(9)
    starts = 60 * ns + rng.uniform(0, 100 * ns, 300)
    amplitude = rng.uniform(30, 2000, 300)
    x = synthetic.waveforms(
        TEMPLATE, 1024, DT, starts, amplitude, noise=2.0, baseline=2000, rng=rng
    )
    pulses = find_pulses(synthetic.quantise(x), DT)
    assert np.array_equal(pulses["wf"], np.arange(300))
    assert np.all(pulses["flags"] == 0)


def test_close_pulses_are_pileup_far_ones_are_not() -> None:
    close = find_pulses(_record([60 * ns, 63 * ns]), DT)
    assert close.size >= 1
    assert np.all(close["flags"] & flags.PILEUP)
    far = find_pulses(_record([60 * ns, 120 * ns]), DT)
    assert far.size == 2
    assert np.all(far["flags"] == 0)
    # a second pulse in the integration window of the first (resolution = pre + post)
    near = find_pulses(_record([60 * ns, 66 * ns]), DT)
    assert np.all(near["flags"] & flags.PILEUP)


def test_saturation_truncation_and_status_flags() -> None:
    saturated = _record([60 * ns], amplitude=2500.0)  # 2000 - 2500 clips at code 0
    pulses = find_pulses(saturated, DT, {"saturation": {"low": 0, "high": 4095}})
    assert pulses.size == 1
    assert pulses["flags"][0] & flags.SATURATED
    assert not find_pulses(_record([60 * ns]), DT, {"saturation": {"low": 0, "high": 4095}})[
        "flags"
    ].any()
    # a clipped pulse and a small one in the same record: only the clipped one's window holds
    # a saturated sample, in both engines
    big = _record([60 * ns], amplitude=2500.0) - 2000
    mixed = _record([150 * ns]) + big
    for engine in ("fused", "composable"):
        config = {"engine": engine, "saturation": {"low": 0, "high": 4095}}
        pulses = find_pulses(np.clip(mixed, 0, 4095), DT, config)
        assert pulses.size == 2
        assert pulses["flags"][0] & flags.SATURATED
        assert not pulses["flags"][1] & flags.SATURATED
    truncated = find_pulses(_record([203 * ns]), DT)
    assert truncated.size == 1
    assert truncated["flags"][0] & flags.TRUNCATED
    many = _record([60 * ns, 90 * ns, 120 * ns, 150 * ns])
    pulses, status = process_waveforms(many, DT, {"hits": {"max_hits": 2}})
    assert pulses.size == 2
    assert status["flags"][0] & flags.TOO_MANY_HITS
    assert np.all(pulses["flags"] & flags.TOO_MANY_HITS)
    quiet = synthetic.quantise(2000 + np.random.default_rng(1).normal(0, 2, (3, 1024)))
    pulses, status = process_waveforms(quiet, DT)
    assert pulses.size == 0
    assert np.all(status["flags"] == flags.NO_PULSE)
    masked = {"rf": {"guard_before": "300 ns", "guard_after": "300 ns"}}
    pulses, status = process_waveforms(_record([60 * ns]), DT, masked)
    assert status["flags"][0] & flags.RF_FIT_FAILED
    assert pulses["flags"][0] & flags.RF_FIT_FAILED
    assert status["rf_amplitude"][0] == 0.0


def test_flag_counts() -> None:
    counts = flags.count_flags([flags.PILEUP | flags.SATURATED, flags.PILEUP, 0])
    assert counts["pileup"] == 2
    assert counts["saturated"] == 1
    assert counts["no_pulse"] == 0


@given(
    y=arrays(np.float64, st.integers(1, 300), elements=st.floats(-5, 20)),
    tile=st.integers(1, 40),
    arm=st.floats(1, 10),
    hysteresis=st.floats(0, 5),
    min_gap=st.integers(0, 12),
    prominence=st.floats(0.5, 30),
)
def test_tile_skipping_finds_the_same_hits(
    y: np.ndarray, tile: int, arm: float, hysteresis: float, min_gap: int, prominence: float
) -> None:
    # the tile masks only let the scan skip tiles that cannot arm: any tile size (a ragged
    # last tile included, records of more than one 64-tile word) gives the hits of the scan
    # of every sample
    n_tiles = -(-y.size // tile)
    padded = np.full(n_tiles * tile, -np.inf)
    padded[: y.size] = y
    tile_max = padded.reshape(n_tiles, tile).max(axis=1)
    words = np.zeros((-(-n_tiles // 64), 1), np.uint64)
    active_words(tile_max[:, None], np.array([arm]), 1, words)
    results = []
    for bounds, size in ((EVERYTHING, y.size), (words[:, 0], tile)):
        starts = np.zeros(8, np.int64)
        stops = np.zeros(8, np.int64)
        bits = np.zeros(8, np.uint32)
        peaks = np.zeros(8, np.int64)
        n, overflow = find_hits(
            y,
            bounds,
            size,
            arm,
            arm - hysteresis,
            min_gap,
            prominence,
            3,
            starts,
            stops,
            bits,
            peaks,
        )
        results.append((n, overflow, *(a[:n].tolist() for a in (starts, stops, bits, peaks))))
    assert results[0] == results[1]


@given(
    tile_max=arrays(np.float64, st.integers(1, 200), elements=st.floats(-5, 20)),
    arm=st.floats(-5, 20),
    j=st.integers(-1, 200),
)
def test_active_words_and_next_active(
    tile_max: np.ndarray, arm: float, j: int, compiled_vs_python: Callable[..., Any]
) -> None:
    # the masks hold exactly the tiles at or above arm; next_active is the first such tile
    # after j, or 64 times the number of words
    n_tiles = tile_max.size
    words = np.zeros((-(-n_tiles // 64), 3), np.uint64)
    tiles = np.repeat(tile_max[:, None], 3, axis=1)
    _, (*_, words) = compiled_vs_python(active_words, tiles, np.full(3, arm), 2, words)
    assert not words[:, 2].any()  # lanes beyond width are left at zero
    bits = [(int(words[k // 64, 0]) >> (k % 64)) & 1 for k in range(64 * words.shape[0])]
    assert bits[:n_tiles] == (tile_max >= arm).astype(int).tolist()
    assert not any(bits[n_tiles:])
    later = [k for k in range(j + 1, n_tiles) if tile_max[k] >= arm]
    expected = later[0] if later else 64 * words.shape[0]
    assert compiled_vs_python(next_active, words[:, 0], j)[0] == expected
