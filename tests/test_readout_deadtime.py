"""Analytic dead-time, pile-up and pulse-pair formulas, checked against Poisson simulations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hepunits import ns
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from rfpmt.readout import deadtime
from rfpmt.readout.errors import ReadoutValueError
from rfpmt.readout.frontend import Shaper
from rfpmt.readout.rate_models import dead_time_keep


def _poisson_times(rate: float, duration: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rate * duration * 1.2 + 10 * math.sqrt(rate * duration) + 10)
    times = np.cumsum(rng.exponential(1.0 / rate, n))
    assert times[-1] > duration
    return times[times < duration]


class TestFormulas:
    def test_basic_values(self) -> None:
        # n tau = 1: m = n/2 (non-paralyzable), n/e (paralyzable)
        assert deadtime.nonparalyzable_rate(0.01, 100.0) == pytest.approx(0.005)
        assert deadtime.paralyzable_rate(0.01, 100.0) == pytest.approx(0.01 / math.e)
        assert deadtime.nonparalyzable_live_fraction(0.0, 100.0) == 1.0
        assert deadtime.paralyzable_live_fraction(0.0, 100.0) == 1.0

    def test_paralyzable_peaks_at_one_over_tau(self) -> None:
        tau = 50.0
        n = np.linspace(0.001, 0.1, 20001)
        m = deadtime.paralyzable_rate(n, tau)
        assert n[np.argmax(m)] == pytest.approx(1 / tau, rel=1e-3)
        assert m.max() == pytest.approx(1 / (math.e * tau), rel=1e-6)

    @given(
        x=st.floats(min_value=0.0, max_value=50.0),
        tau=st.floats(min_value=1e-3, max_value=1e6),
    )
    def test_nonparalyzable_round_trip(self, x: float, tau: float) -> None:
        n = x / tau
        back = deadtime.nonparalyzable_true_rate(deadtime.nonparalyzable_rate(n, tau), tau)
        assert back == pytest.approx(n, rel=1e-9, abs=1e-300)

    @given(
        x=st.floats(min_value=0.0, max_value=0.999),
        tau=st.floats(min_value=1e-3, max_value=1e6),
    )
    def test_paralyzable_round_trip_low_branch(self, x: float, tau: float) -> None:
        n = x / tau
        back = deadtime.paralyzable_true_rate(deadtime.paralyzable_rate(n, tau), tau)
        assert back == pytest.approx(n, rel=1e-7, abs=1e-300)

    def test_poisson_probabilities_sum_to_one(self) -> None:
        mean = np.array([0.1, 1.0, 4.0])
        total = sum(deadtime.poisson_probability(mean, k) for k in range(60))
        np.testing.assert_allclose(total, 1.0, rtol=1e-12)
        np.testing.assert_allclose(deadtime.poisson_probability(mean, 1), mean * np.exp(-mean))

    def test_cluster_sizes_sum_to_one(self) -> None:
        total = sum(deadtime.cluster_size_probability(0.02, 30.0, k) for k in range(1, 400))
        assert total == pytest.approx(1.0, rel=1e-12)

    def test_exceptions(self) -> None:
        with pytest.raises(ReadoutValueError, match="dead_time"):
            deadtime.nonparalyzable_rate(1.0, -1.0)
        with pytest.raises(ReadoutValueError, match="rate must be finite"):
            deadtime.paralyzable_rate([-1.0], 1.0)
        with pytest.raises(ReadoutValueError, match="< 1"):
            deadtime.nonparalyzable_true_rate(0.02, 100.0)
        with pytest.raises(ReadoutValueError, match="1/e"):
            deadtime.paralyzable_true_rate(0.004, 100.0)
        with pytest.raises(ReadoutValueError, match="k=0 must be >= 1"):
            deadtime.cluster_size_probability(0.01, 1.0, 0)
        with pytest.raises(ReadoutValueError, match="fraction"):
            deadtime.pileup_time(Shaper(), 1.5)


class TestAgainstSimulation:
    """Poisson trains through a single channel: counts within 4 sigma of the formulas."""

    @pytest.mark.parametrize("x", [0.2, 1.0, 3.0])
    def test_nonparalyzable(self, x: float) -> None:
        tau = 100 * ns
        rate = x / tau
        duration = 400_000 / rate
        kept = int(dead_time_keep(_poisson_times(rate, duration, 11), tau, False).sum())
        expected = float(deadtime.nonparalyzable_rate(rate, tau)) * duration
        # renewal process: interval mean tau + 1/n, variance 1/n^2 -> Fano factor 1/(1+x)^2
        sigma = math.sqrt(expected) / (1 + x)
        assert abs(kept - expected) < 4 * sigma + 1

    @pytest.mark.parametrize("x", [0.2, 1.0, 3.0])
    def test_paralyzable(self, x: float) -> None:
        tau = 100 * ns
        rate = x / tau
        times = _poisson_times(rate, 400_000 / rate, 12)
        kept = int(dead_time_keep(times, tau, True).sum())
        # a hit is kept iff the gap before it exceeds tau: i.i.d. Bernoulli(e^-x) per hit
        p = float(deadtime.paralyzable_live_fraction(rate, tau))
        sigma = math.sqrt(times.size * p * (1 - p))
        assert abs(kept - times.size * p) < 4 * sigma + 1

    def test_isolated_probability(self) -> None:
        rate, before, after = 0.01, 30.0, 70.0
        gaps = np.random.default_rng(13).exponential(1 / rate, 400_001)
        # hit i has gap gaps[i] before and gaps[i + 1] after; even hits share no gap
        isolated = (gaps[0:-1:2] > before) & (gaps[1::2] > after)
        p = float(deadtime.isolated_probability(rate, before, after))
        sigma = math.sqrt(isolated.size * p * (1 - p))
        assert abs(isolated.sum() - isolated.size * p) < 4 * sigma

    def test_cluster_sizes(self) -> None:
        rate, resolution = 0.02, 40.0
        gaps = np.random.default_rng(14).exponential(1 / rate, 300_000)
        starts = np.flatnonzero(gaps >= resolution)
        sizes = np.diff(starts)
        for k in (1, 2, 3):
            p = float(deadtime.cluster_size_probability(rate, resolution, k))
            sigma = math.sqrt(sizes.size * p * (1 - p))
            assert abs(np.count_nonzero(sizes == k) - sizes.size * p) < 4 * sigma

    def test_kernel_matches_python(self) -> None:
        times = np.sort(np.random.default_rng(15).uniform(0, 1e4, 2000))
        for paralyzable in (False, True):
            np.testing.assert_array_equal(
                dead_time_keep(times, 7.0, paralyzable),
                dead_time_keep.py_func(times, 7.0, paralyzable),
            )


class TestPulseShapes:
    @pytest.mark.parametrize("order", [1, 2, 4])
    def test_pulse_pair_resolution_against_find_peaks(self, order: int) -> None:
        shaper = Shaper(tau=2 * ns, order=order)
        resolution = deadtime.pulse_pair_resolution(shaper)
        t = np.linspace(0, 60 * shaper.tau, 200_001)

        def n_peaks(separation: float) -> int:
            v = shaper.impulse_response(t) + shaper.impulse_response(t - separation)
            return len(signal.find_peaks(v)[0])

        assert n_peaks(1.01 * resolution) == 2
        assert n_peaks(0.99 * resolution) == 1
        assert shaper.tau < resolution < 4 * shaper.peak_time

    def test_pulse_pair_resolution_scales_with_tau(self) -> None:
        a = deadtime.pulse_pair_resolution(Shaper(tau=1 * ns))
        b = deadtime.pulse_pair_resolution(Shaper(tau=10 * ns))
        assert b == pytest.approx(10 * a, rel=1e-3)

    @pytest.mark.parametrize("fraction", [0.3, 1e-2, 1e-5])
    def test_pileup_time_is_where_the_tail_falls_to_fraction(self, fraction: float) -> None:
        shaper = Shaper(tau=3 * ns, order=3)
        after = deadtime.pileup_time(shaper, fraction)
        peak = shaper.impulse_response(shaper.peak_time)
        tail = shaper.impulse_response(shaper.peak_time + after)
        assert tail / peak == pytest.approx(fraction, rel=1e-8)
