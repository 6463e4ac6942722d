"""Tests of the MCP chevron model: pulse-height spectra, timing and local gain sag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hepunits import MHz, kHz, mm, ms, ns
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.readout.errors import ReadoutValueError
from rfpmt.readout.frontend import PICOCOULOMB
from rfpmt.readout.mcp import (
    FWHM_PER_SIGMA,
    MCPChevron,
    RateSag,
    _sag_kernel,
    periodic_sag_depletion,
    polya_fwhm,
    polya_shape_for_fwhm,
    single_electron_peak_current,
)

N = 200_000


def test_single_plate_spectrum_is_exponential() -> None:
    mcp = MCPChevron(mean_gain=1e6, shape=1.0)
    g = mcp.sample_gain(N, np.random.default_rng(1))
    # exponential: mean = std = G; P(g > G) = 1/e. 4-sigma bounds for N samples.
    assert np.mean(g) == pytest.approx(1e6, rel=4 / math.sqrt(N))
    assert np.std(g) == pytest.approx(1e6, rel=4 * math.sqrt(2) / math.sqrt(N))
    p = math.exp(-1)
    assert np.mean(g > 1e6) == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / N))


def test_saturated_chevron_is_peaked_with_requested_fwhm() -> None:
    mcp = MCPChevron(mean_gain=5e6)
    assert polya_fwhm(mcp.shape) == pytest.approx(0.35, rel=1e-9)
    g = mcp.sample_gain(N, np.random.default_rng(2)) / 5e6
    # gamma(k, 1/k): variance 1/k (4 sigma, kurtosis ~3 so var-of-var ~ 2/N)
    assert np.var(g) == pytest.approx(1 / mcp.shape, rel=4 * math.sqrt(2 / N) * 1.1)
    counts, edges = np.histogram(g, bins=200, range=(0, 2))
    mode = edges[np.argmax(counts)]
    assert mode == pytest.approx((mcp.shape - 1) / mcp.shape, abs=0.03)


def test_polya_fwhm_limits() -> None:
    assert polya_fwhm(1.0) == pytest.approx(math.log(2))
    # large k: a Gaussian of sigma 1/sqrt(k); relative correction O(1/k)
    assert polya_fwhm(1e4) == pytest.approx(FWHM_PER_SIGMA / 100, rel=1e-3)


@given(st.floats(min_value=0.05, max_value=0.6))
def test_polya_shape_round_trip(fwhm: float) -> None:
    assert polya_fwhm(polya_shape_for_fwhm(fwhm)) == pytest.approx(fwhm, rel=1e-8)


def test_transit_time_and_peak_current() -> None:
    mcp = MCPChevron(transit_time=0.4 * ns, transit_jitter=30e-3 * ns)
    t = mcp.sample_transit(N, np.random.default_rng(3))
    assert np.mean(t) == pytest.approx(0.4 * ns, abs=4 * 30e-3 * ns / math.sqrt(N))
    assert np.std(t) == pytest.approx(30e-3 * ns, rel=4 / math.sqrt(2 * N))
    # Gaussian pulse: integral = G e
    sigma = mcp.pulse_sigma
    assert single_electron_peak_current(mcp) * sigma * math.sqrt(2 * math.pi) == pytest.approx(
        mcp.mean_gain
    )


class TestRateSag:
    def test_synchronized_source_sags_to_analytic_steady_state(self) -> None:
        mcp = MCPChevron()
        sag = RateSag(mcp)
        period = 1 / (2 * MHz)
        n = 4000
        times = period * np.arange(n)
        q = np.full(n, 0.8 * PICOCOULOMB)
        delivered = sag.apply(times, np.full(n, 3 * mm), np.zeros(n), q)
        d_star = periodic_sag_depletion(mcp, float(q[0]), period)
        # contraction E(1 - a) per hit ~ 0.92: converged to machine precision after 4000 hits
        assert delivered[-1] / q[-1] == pytest.approx(1 - d_star, rel=1e-9)
        assert delivered[-1] / q[-1] < 0.05  # a MHz spot on one cell loses >95 % of its gain
        assert delivered[0] == q[0]

    def test_low_rate_and_other_cells_do_not_sag(self) -> None:
        mcp = MCPChevron()
        sag = RateSag(mcp)
        n = 100
        times = np.arange(n) / (1 * kHz)
        q = np.full(n, 5e6)
        delivered = sag.apply(times, np.zeros(n), np.zeros(n), q)
        # 1 kHz: E = e^-1, a = 0.08 -> d* = a E/(1 - E + a E) = 0.045 (analytic, exact)
        assert delivered[-1] / 5e6 == pytest.approx(
            1 - periodic_sag_depletion(mcp, 5e6, 1 / kHz), rel=1e-9
        )
        # a hit on a cell 5 mm away sees the full gain
        far = sag.apply([times[-1] + 1 * ns], [5 * mm], [0.0], [5e6])
        assert far[0] == 5e6

    def test_recovery_after_pause(self) -> None:
        mcp = MCPChevron()
        sag = RateSag(mcp)
        sag.apply(np.arange(2000) * 500 * ns, np.zeros(2000), np.zeros(2000), np.full(2000, 5e6))
        cell = sag.cell_index(0.0, 0.0)
        d = float(sag.depletion[cell])
        later = float(sag.latest) + 3 * mcp.recharge_time
        out = sag.apply([later], [0.0], [0.0], [1.0])
        assert out[0] == pytest.approx(1 - d * math.exp(-3), rel=1e-12)

    def test_time_order_enforced(self) -> None:
        sag = RateSag(MCPChevron())
        sag.apply([10.0, 20.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0])
        with pytest.raises(ReadoutValueError, match="sorted"):
            sag.apply([5.0], [0.0], [0.0], [1.0])
        with pytest.raises(ReadoutValueError, match="sorted"):
            RateSag(MCPChevron()).apply([2.0, 1.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0])

    def test_kernel_matches_python(self) -> None:
        rng = np.random.default_rng(7)
        n = 500
        times = np.sort(rng.uniform(0, 1 * ms, n))
        cells = rng.integers(0, 4, n)
        charges = rng.gamma(40, 5e6 / 40, n)
        outputs = []
        for func in (_sag_kernel, _sag_kernel.py_func):
            depletion = np.zeros(4)
            last = np.full(4, -np.inf)
            out = np.empty(n)
            func(times, cells, charges, depletion, last, 0.1 * ms, 2e8, out)
            outputs.append((out, depletion))
        np.testing.assert_allclose(outputs[0][0], outputs[1][0], rtol=1e-12)
        np.testing.assert_allclose(outputs[0][1], outputs[1][1], rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mean_gain": 0.0}, "mean_gain"),
        ({"shape": 0.5}, "shape"),
        ({"cloud_sigma": 0.0}, "cloud_sigma"),
        ({"recharge_time": -1.0}, "recharge_time"),
    ],
)
def test_bad_mcp(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ReadoutValueError, match=match):
        MCPChevron(**kwargs)


def test_bad_fwhm() -> None:
    with pytest.raises(ReadoutValueError, match="fwhm"):
        polya_shape_for_fwhm(0.9)
    with pytest.raises(ReadoutValueError, match="shape"):
        polya_fwhm(0.5)
