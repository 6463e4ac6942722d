"""Every DSP kernel: compiled versus pure-Python form, and against independent references."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import pytest
from scipy import signal

from rfpmt.dsp import _fused as fused
from rfpmt.dsp import _rf_tiles as rf_tiles
from rfpmt.dsp import _simd as simd
from rfpmt.dsp import analysis, baseline, hitfinding, rf_removal, shaping, timing
from rfpmt.dsp._lanes import LANES
from rfpmt.dsp.chain import load_chain, resolve
from rfpmt.dsp.errors import DspValueError
from rfpmt.dsp.flags import NO_PULSE, SATURATED

RNG_SEED = 20261213
FLOATS = [np.float32, np.float64]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


def _close(a: object, b: object, dtype: type = np.float64) -> None:
    rtol = 2e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=rtol)


class TestBaseline:
    @pytest.mark.parametrize("dtype", [np.int16, *FLOATS])
    def test_mean_rms_compiled_python_numpy(
        self, rng: np.random.Generator, dtype: type, compiled_vs_python: Callable[..., Any]
    ) -> None:
        x = (rng.normal(2000, 5, (6, 300))).astype(dtype)
        (mean, rms), _ = compiled_vs_python(baseline.mean_rms, x, 10, 210, rtol=1e-12, atol=1e-12)
        _close(mean, x[:, 10:210].astype(float).mean(axis=1))
        _close(rms, x[:, 10:210].astype(float).std(axis=1, ddof=1))

    def test_median_mad_ignores_a_spike(
        self, rng: np.random.Generator, compiled_vs_python: Callable[..., Any]
    ) -> None:
        x = rng.normal(100, 2, (4, 401))
        x[:, 50:60] += 500  # a pulse in the pre-trigger region
        (median, sigma), _ = compiled_vs_python(
            baseline.median_mad, x, 0, 401, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(median, np.median(x, axis=1))
        # 401 samples: the MAD sigma has ~5 % relative spread; 4 sigma is 20 %
        assert np.all(np.abs(sigma / 2 - 1) < 0.2)
        assert np.all(np.abs(median - 100) < 4 * 2 * 1.25 / math.sqrt(401) + 2 * 10 / 401)

    @pytest.mark.parametrize("dtype", [np.float32, np.int16, np.uint16, np.int8])
    def test_fused_pre_trigger_stats(
        self, rng: np.random.Generator, dtype: type, compiled_vs_python: Callable[..., Any]
    ) -> None:
        if dtype is np.float32:
            row = rng.normal(1500, 3, 500).astype(np.float32)
        else:  # ADC codes over the whole range: deviations up to 2^16 - 1, exact integer sums
            info = np.iinfo(dtype)
            row = rng.integers(info.min, info.max, 500, endpoint=True).astype(dtype)
            row[0], row[1] = info.min, info.max
        assert fused.narrow_integers(row) == (dtype is not np.float32)
        for start, stop in ((0, 400), (37, 500)):  # from the first sample, and to the last
            # fastmath reorders the float64 sums: agreement to rounding of ~1e-12 per term
            got, _ = compiled_vs_python(fused.pre_trigger_stats, row, start, stop, rtol=1e-8)
            ref = baseline.mean_rms(row[None, :], start, stop)
            np.testing.assert_allclose(got, [ref[0][0], ref[1][0]], rtol=1e-8)


class TestShaping:
    def test_crrc_matches_analytic_impulse_response(self) -> None:
        dt, tau = 0.2, 1.0
        sos = shaping.crrc_sos(math.inf, tau, 2, dt)
        x = np.zeros((1, 200))
        x[0, 0] = 1.0
        y = shaping.sosfilt(sos, x)[0]
        p = math.exp(-dt / tau)
        k = np.arange(200)
        # two exact RC stages: (1 - p)^2 (k + 1) p^k
        np.testing.assert_allclose(y, (1 - p) ** 2 * (k + 1) * p**k, rtol=1e-12, atol=1e-15)

    def test_cr_stage_step_response(self) -> None:
        dt, tau = 0.2, 5.0
        sos = shaping.crrc_sos(tau, 1.0, 0, dt)
        y = shaping.sosfilt(sos, np.ones((1, 100)))[0]
        np.testing.assert_allclose(y, np.exp(-dt / tau) ** (np.arange(100) + 1), rtol=1e-12)

    @pytest.mark.parametrize(
        ("frequency", "quality", "dt"), [(0.61225, 20.0, 0.2), (0.1, 3.0, 1.0), (0.3, 100.0, 0.5)]
    )
    def test_notch_equals_scipy_and_has_its_response(
        self, frequency: float, quality: float, dt: float
    ) -> None:
        sos = shaping.notch_sos(frequency, quality, dt)
        b, a = signal.iirnotch(frequency, quality, fs=1.0 / dt)
        np.testing.assert_allclose(sos[0], np.concatenate([b, a]), rtol=1e-12, atol=1e-15)
        # zero at the notch, unit gain at DC and Nyquist, and -3 dB at two frequencies exactly
        # w0 / Q apart whose centre wc has cos(wc) = cos(w0) cos(w0 / 2Q) (the bilinear map)
        w0 = 2 * np.pi * frequency * dt
        width = w0 / quality
        centre = np.arccos(np.cos(w0) * np.cos(width / 2))
        points = [0.0, w0, np.pi, centre - width / 2, centre + width / 2]
        _, h = signal.sosfreqz(sos, worN=points)
        np.testing.assert_allclose(np.abs(h) ** 2, [1.0, 0.0, 1.0, 0.5, 0.5], atol=1e-12)

    @pytest.mark.parametrize("dtype", FLOATS)
    def test_sosfilt_against_scipy_and_python(
        self, rng: np.random.Generator, dtype: type, compiled_vs_python: Callable[..., Any]
    ) -> None:
        sos = np.concatenate(
            [shaping.crrc_sos(20.0, 0.4, 3, 0.2), shaping.notch_sos(0.61225, 10.0, 0.2)]
        )
        x = rng.normal(0, 1, (3, 400)).astype(dtype)
        tolerance = 2e-5 if dtype == np.float32 else 1e-12
        y, _ = compiled_vs_python(shaping.sosfilt, sos, x, rtol=tolerance, atol=tolerance)
        _close(y, signal.sosfilt(sos, x.astype(float), axis=1), dtype)
        b, a = signal.sos2tf(sos)
        _close(y, signal.lfilter(b, a, x.astype(float), axis=1), dtype)

    @pytest.mark.parametrize("dtype", FLOATS)
    @pytest.mark.parametrize(
        "sections",
        [
            "crrc2",  # a CR and an RC stage paired (b2 = 0), an RC stage (b1 = 0)
            "cr_notch",  # a CR stage (first order, b1 != 0), a notch (b2 != 0)
            "rc3",  # RC stages paired (b1 = b2 = 0 but a2 != 0) and a single one
        ],
    )
    def test_sosfilt_row_equals_rows(
        self, rng: np.random.Generator, dtype: type, sections: str
    ) -> None:
        sos = {
            "crrc2": shaping.crrc_sos(50.0, 0.3, 2, 0.2),
            "cr_notch": np.concatenate(
                [shaping.crrc_sos(50.0, 0.3, 0, 0.2), shaping.notch_sos(0.61225, 10.0, 0.2)]
            ),
            "rc3": shaping.crrc_sos(math.inf, 0.3, 3, 0.2),
        }[sections]
        x = rng.normal(0, 1, (5, 300))
        xt = np.zeros((300, 7), dtype)  # two lanes more than in use: left alone
        xt[:, :5] = x.T
        ref = xt.copy()
        for function, block in ((shaping.sosfilt_row, xt), (shaping.sosfilt_row.py_func, ref)):
            z1 = np.zeros((sos.shape[0], 7), dtype)
            z2 = np.zeros_like(z1)
            for t in range(300):
                function(sos.astype(dtype), block, t, 5, z1, z2)
        _close(xt, ref, dtype)
        _close(xt[:, :5].T, signal.sosfilt(sos, x, axis=1), dtype)
        assert not xt[:, 5:].any()

    def test_pole_zero_cancels_exponential(self) -> None:
        dt, tau = 0.2, 7.0
        x = np.exp(-np.arange(300) * dt / tau)[None, :]
        y = shaping.sosfilt(shaping.pole_zero_sos(tau, dt), x)[0]
        assert y[0] == 1.0
        np.testing.assert_allclose(y[1:], 0.0, atol=1e-14)

    def test_moving_average_and_trapezoid(
        self, rng: np.random.Generator, compiled_vs_python: Callable[..., Any]
    ) -> None:
        x = rng.normal(0, 1, (2, 200))
        ma, _ = compiled_vs_python(shaping.moving_average, x, 7, rtol=1e-12, atol=1e-12)
        _close(ma, np.array([np.convolve(r, np.ones(7) / 7)[:200] for r in x]))
        rise, flat = 5, 3
        kernel = np.concatenate([np.ones(rise), np.zeros(flat), -np.ones(rise)]) / rise
        tr, _ = compiled_vs_python(shaping.trapezoid, x, rise, flat, rtol=1e-12, atol=1e-12)
        _close(tr, np.array([np.convolve(r, kernel)[:200] for r in x]))

    def test_trapezoid_of_a_step_is_flat_topped(self) -> None:
        x = np.zeros((1, 60))
        x[0, 10:] = 2.0
        y = shaping.trapezoid(x, 5, 4)[0]
        np.testing.assert_allclose(y[14:19], 2.0)  # flat top of flat + 1 samples
        np.testing.assert_allclose(y[28:], 0.0, atol=1e-15)

    def test_design_errors_name_the_argument(self) -> None:
        with pytest.raises(DspValueError, match="tau_int"):
            shaping.crrc_sos(10.0, -1.0, 2, 0.2)
        with pytest.raises(DspValueError, match="order"):
            shaping.crrc_sos(10.0, 1.0, 9, 0.2)
        with pytest.raises(DspValueError, match="frequency"):
            shaping.notch_sos(3.0, 10.0, 0.2)


class TestRfRemoval:
    def test_fit_recovers_pickup_next_to_a_pulse(
        self, rng: np.random.Generator, compiled_vs_python: Callable[..., Any]
    ) -> None:
        n, m, dt, f = 4, 1024, 0.2, 0.61225
        cos_t, sin_t = rf_removal.rf_basis(m, dt, f)
        a, b, offset = 12.0, -7.0, 3.0
        x = 100.0 + offset + a * cos_t + b * sin_t + rng.normal(0, 1, (n, m))
        x[:, 400:430] += 400.0  # a pulse: must be masked out
        base = np.full(n, 100.0)
        good, _ = compiled_vs_python(rf_removal.pulse_free_mask, x, base, np.full(n, 40.0), 10, 75)
        assert not good[:, 384:512].any()
        assert good[:, :384].all()
        assert good[:, 512:].all()
        (coefficients, ok), _ = compiled_vs_python(
            rf_removal.rf_fit, x, base, good, cos_t, sin_t, rtol=1e-12, atol=1e-12
        )
        assert ok.all()
        # ~900 samples of unit noise: coefficient errors ~ sqrt(2/900) = 0.05; 4 sigma 0.2
        np.testing.assert_allclose(coefficients, [[a, b, offset]] * n, atol=0.2)
        y, _ = compiled_vs_python(
            rf_removal.rf_subtract, x, base, coefficients, cos_t, sin_t, rtol=1e-12, atol=1e-12
        )
        assert abs(y[:, good[0]].std() - 1.0) < 0.05

    def test_solve_and_failure(self) -> None:
        sums = np.zeros(9)
        assert rf_removal.solve_rf(sums) == (0.0, 0.0, 0.0, False)
        assert rf_removal.solve_rf.py_func(sums) == (0.0, 0.0, 0.0, False)
        # two lanes: an excursion at tile 2 of the first, below its threshold in the second
        tile_abs = np.array([[0, 0, 5.0, 0, 0, 0], [0, 0, 5.0, 0, 0, 0]]).T
        threshold = np.array([1.0, 6.0])
        expected = np.array([[True, False, False, False, False, True], [True] * 6]).T
        for function in (rf_tiles.good_tiles, rf_tiles.good_tiles.py_func):
            good = np.zeros((1, 2), dtype=np.uint64)  # one word of tile bits per lane
            function(np.ascontiguousarray(tile_abs), threshold, 1, 2, good)
            np.testing.assert_array_equal(rf_tiles.unpack_tiles(good, 6), expected)
            assert good[0, 0] == 0b100001

    def test_basis_rejects_frequency_above_nyquist(self) -> None:
        with pytest.raises(DspValueError, match="frequency"):
            rf_removal.rf_basis(100, 1.0, 0.7)


class TestTiming:
    def test_linear_crossing_on_a_ramp(self) -> None:
        y = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 4.0])
        for function in (timing.threshold_crossing, timing.threshold_crossing.py_func):
            time, ok = function(y, 5, 2.5, False)
            assert ok
            assert time == pytest.approx(2.5, abs=1e-14)

    def test_cubic_is_exact_for_cubic_signal(self) -> None:
        t = np.arange(12, dtype=float)
        y = 0.01 * (t - 1) ** 3 + 0.2 * t
        threshold = 0.01 * (4.3 - 1) ** 3 + 0.2 * 4.3
        u = timing.cubic_crossing(y, 4, threshold)
        assert u == pytest.approx(timing.cubic_crossing.py_func(y, 4, threshold), abs=1e-14)
        assert 4 + u == pytest.approx(4.3, abs=1e-10)

    def test_cubic_root_converges_quadratically_to_the_root(self, rng: np.random.Generator) -> None:
        # sampled Gaussian edges (sigma 1.5 to 4 samples, any sampling phase) and fractions
        # 0.1 to 0.9: the linear guess is within ~0.05 of the root, so Newton's quadratic
        # convergence needs at most 4 evaluations; the root is that of numpy's polynomial fit
        # through the four samples, to 1e-10 samples
        worst = 0
        for _ in range(500):
            sigma = rng.uniform(1.5, 4.0)
            t = np.arange(40.0)
            y = np.exp(-0.5 * ((t - rng.uniform(18.0, 19.0)) / sigma) ** 2)
            peak = int(np.argmax(y))
            threshold = rng.uniform(0.1, 0.9) * y[peak]
            i = int(np.flatnonzero(y[:peak] < threshold)[-1])
            u, iterations = timing.cubic_root(y[i - 1], y[i], y[i + 1], y[i + 2], threshold)
            assert (u, iterations) == timing.cubic_root.py_func(
                y[i - 1], y[i], y[i + 1], y[i + 2], threshold
            )
            cubic = np.polynomial.Polynomial.fit([-1, 0, 1, 2], y[i - 1 : i + 3], 3).convert()
            roots = (cubic - threshold).roots()
            real = roots[(abs(roots.imag) < 1e-9) & (roots.real >= 0) & (roots.real <= 1)].real
            assert real.size >= 1
            assert np.min(abs(real - u)) < 1e-10
            worst = max(worst, iterations)
        assert worst <= 4

    @pytest.mark.parametrize("dtype", FLOATS)
    def test_cfd_compiled_python(self, dtype: type) -> None:
        t = np.arange(64, dtype=float)
        y = (100 * np.exp(-0.5 * ((t - 30.37) / 3.0) ** 2)).astype(dtype)
        for cubic in (False, True):
            for parabola in (False, True):
                got = timing.cfd_time(y, 25, 40, 0.3, cubic, parabola)
                py = timing.cfd_time.py_func(y, 25, 40, 0.3, cubic, parabola)
                assert got == pytest.approx(py, rel=1e-6 if dtype == np.float32 else 1e-12)
        # parabola vertex of a Gaussian sampled 3 samples per sigma: within 0.2 % of the peak
        assert timing.peak_value(y, 30, True) == pytest.approx(100, rel=2e-3)
        assert timing.peak_value(y, 30, True) == pytest.approx(
            timing.peak_value.py_func(y, 30, True), rel=1e-12 if dtype == np.float64 else 1e-6
        )
        assert timing.peak_index(y, 0, 64) == timing.peak_index.py_func(y, 0, 64) == 30

    def test_no_crossing_is_flagged(self) -> None:
        y = np.array([5.0, 4.0, 3.0, 2.0])
        time, amplitude, ok = timing.cfd_time(y, 0, 4, 0.5, True, True)
        assert not ok
        assert time == 0.0
        assert amplitude == 5.0

    def test_walk_correction_of_a_linear_edge(self) -> None:
        # linear edge from t0 over rise r to height A: crossing = t0 + r * thr / A
        t0, rise, threshold = 10.0, 4.0, 3.0
        for amplitude in (5.0, 20.0, 300.0):
            t = np.arange(40, dtype=float)
            y = np.clip((t - t0) / rise, 0, 1) * amplitude
            time, ok = timing.threshold_crossing(y, 30, threshold, False)
            corrected = timing.walk_correct(time, amplitude, threshold, rise, 1.0)
            assert ok
            assert corrected == pytest.approx(t0, abs=1e-12)
            assert corrected == timing.walk_correct.py_func(time, amplitude, threshold, rise, 1.0)


class TestHitFinding:
    def test_window_sum_compiled_python_numpy(self, rng: np.random.Generator) -> None:
        # four interleaved partial sums and the remainder of 0 to 3 samples, on a strided view
        x = rng.normal(0, 100, (40, 3)).astype(np.float32)
        for low, high in ((0, 0), (3, 4), (5, 12), (2, 39), (0, 40)):
            expected = x[low:high, 1].astype(np.float64).sum()
            for function in (analysis.window_sum, analysis.window_sum.py_func):
                assert function(x[:, 1], low, high) == pytest.approx(expected, rel=1e-12, abs=1e-9)

    @pytest.mark.parametrize("dtype", [np.int16, np.uint16, np.int32, np.float32, np.float64])
    def test_raw_window_sum_compiled_python_numpy(
        self, rng: np.random.Generator, dtype: type
    ) -> None:
        # integer samples summed exactly (int64), floats by window_sum; on a strided view too
        raw = rng.integers(0, 30000, (2, 70)).astype(dtype)

        @numba.njit
        def compiled(raw: np.ndarray, low: int, high: int) -> float:
            return analysis.raw_window_sum(raw, low, high)

        for view in (raw[0], raw[:, 3]):
            for low, high in ((0, 0), (0, view.size), (1, 2), (min(5, view.size), view.size)):
                expected = float(view[low:high].astype(np.float64).sum())
                for function in (compiled, analysis.raw_window_sum):
                    assert function(view, low, high) == pytest.approx(expected, rel=1e-13)

    @pytest.mark.parametrize("sign", [-1.0, 1.0])
    def test_window_charge_from_raw_equals_corrected_sum(
        self, rng: np.random.Generator, sign: float
    ) -> None:
        # the corrected raw samples summed through the basis prefix sums equal the sum of the
        # corrected waveform x = sign * raw - (level + a cos + b sin)
        n = 300
        t = np.arange(n)
        cos_t, sin_t = np.cos(0.77 * t), np.sin(0.77 * t)
        raw = rng.integers(1000, 3000, n).astype(np.int16)
        level, a, b = sign * 2047.3, 9.5, -4.25
        x = sign * raw - (level + a * cos_t + b * sin_t)
        for prefix_of in (analysis.basis_prefix, analysis.basis_prefix.py_func):
            prefix = prefix_of(cos_t, sin_t)
            np.testing.assert_allclose(prefix[0, 1:], np.cumsum(cos_t), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(prefix[1, 1:], np.cumsum(sin_t), rtol=1e-12, atol=1e-12)
            assert (prefix[:, 0] == 0).all()
        source = analysis.ChargeSource(True, sign, level, a, b)
        for low, high in ((0, 0), (0, n), (17, 70), (250, 300)):
            expected = x[low:high].sum()
            for function in (analysis.window_charge, analysis.window_charge.py_func):
                got = function(x[:0], raw, low, high, source, prefix)
                assert got == pytest.approx(expected, rel=1e-12, abs=1e-8)
                from_x = function(x, raw, low, high, analysis.FROM_X, prefix[:, :0])
                assert from_x == pytest.approx(expected, rel=1e-12, abs=1e-8)

    def test_compiled_python(self, rng: np.random.Generator) -> None:
        y = rng.normal(0, 1, 500)
        y[100:120] += 30
        y[300:305] += 8
        everything = np.ones(1, np.uint64)
        out = [np.zeros(4, np.int64), np.zeros(4, np.int64), np.zeros(4, np.uint32)]
        out.append(np.zeros(4, np.int64))
        ref = [a.copy() for a in out]
        got = hitfinding.find_hits(y, everything, 500, 5.0, 2.0, 10, 6.0, 20, *out)
        py = hitfinding.find_hits.py_func(y, everything, 500, 5.0, 2.0, 10, 6.0, 20, *ref)
        assert got == py
        assert got[0] >= 2
        for a, b in zip(out, ref, strict=True):
            np.testing.assert_array_equal(a, b)

    def test_tiles_skip_without_changing_result(self, rng: np.random.Generator) -> None:
        y = rng.normal(0, 1, 512)
        y[200:230] += np.hanning(30) * 40
        tiles = y.reshape(-1, 16).max(axis=1)
        words = np.zeros((1, 1), np.uint64)
        hitfinding.active_words(tiles[:, None], np.array([5.0]), 1, words)
        assert int(words[0, 0]).bit_count() == np.count_nonzero(tiles >= 5.0) >= 1
        a = [np.zeros(4, np.int64), np.zeros(4, np.int64), np.zeros(4, np.uint32)]
        a.append(np.zeros(4, np.int64))
        b = [x.copy() for x in a]
        c = [x.copy() for x in a]
        n_tiled = hitfinding.find_hits(y, words[:, 0], 16, 5.0, 2.0, 10, 6.0, 20, *a)
        n_full = hitfinding.find_hits(y, np.ones(1, np.uint64), 512, 5.0, 2.0, 10, 6.0, 20, *b)
        n_py = hitfinding.find_hits.py_func(y, words[:, 0], 16, 5.0, 2.0, 10, 6.0, 20, *c)
        assert n_tiled == n_full == n_py == (1, False)
        for x, z, v in zip(a, b, c, strict=True):
            np.testing.assert_array_equal(x, z)
            np.testing.assert_array_equal(x, v)


class TestAnalysisAndFused:
    def _inputs(self, rng: np.random.Generator, dtype: type = np.int16) -> tuple:
        n, m = 6, 160
        t = np.arange(m)
        x = 1000 + rng.normal(0, 2, (n, m)) + 8 * np.cos(0.77 * t)
        x[:, 80:] -= 150 * np.exp(-(t[80:] - 80) / 6.0)
        x[2] = 1000 + rng.normal(0, 2, m)  # no pulse
        x[4, 120:] = 0  # saturated at the ADC floor
        return np.round(x).astype(dtype)

    @pytest.mark.parametrize("precision", ["float32", "float64"])
    def test_fused_chain_compiled_python_and_composable(
        self, rng: np.random.Generator, precision: str
    ) -> None:
        from rfpmt.dsp.pulses import _run_composable as run_composable

        raw = self._inputs(rng)
        config = {
            "baseline": {"stop": "12 ns"},
            "rf": {"frequency": "612.7 MHz", "guard_after": "6 ns"},
            "hits": {"post": "4 ns"},
        }
        chain = load_chain(config)
        resolved = resolve(chain, 0.2, raw.shape[1], (0.0, 4095.0))
        q = fused.block_params(resolved)
        work = np.dtype(precision)
        results = []
        rf_sos = resolved.rf_sos.astype(work)
        sos = resolved.shaping_sos.astype(work)
        for function in (fused.fused_chain, fused.fused_chain.py_func):
            slots, status = analysis.allocate(raw.shape[0], resolved.max_hits)
            arrays = fused.block_work(raw, 4, resolved.cos_t, resolved.sin_t, rf_sos, sos)
            function(
                raw,
                q,
                rf_sos,
                sos,
                fused.strips_of(resolved, precision),
                resolved.analysis,
                arrays,
                slots,
                status,
                0,
                raw.shape[0],
            )
            results.append((slots, status))
        results.append(run_composable(raw, chain, resolved))
        tolerance = 1e-4 if precision == "float32" else 1e-9
        for slots, status in results[1:]:
            np.testing.assert_array_equal(status.n_hits, results[0][1].n_hits)
            np.testing.assert_array_equal(status.flags, results[0][1].flags)
            np.testing.assert_array_equal(slots.flags, results[0][0].flags)
            for name in ("time", "amplitude", "charge"):
                np.testing.assert_allclose(
                    getattr(slots, name),
                    getattr(results[0][0], name),
                    rtol=tolerance,
                    atol=tolerance,
                )
            np.testing.assert_allclose(status.baseline, results[0][1].baseline, rtol=1e-6)
        slots, status = results[0]
        assert status.n_hits[2] == 0
        assert status.flags[2] & NO_PULSE
        assert status.n_hits[0] == 1
        assert slots.flags[0, 0] == 0
        assert slots.flags[4, 0] & SATURATED

    @pytest.mark.parametrize("m", [64, 70])  # whole tiles and groups, and ragged ones
    @pytest.mark.parametrize(("dtype", "work"), [(np.int16, np.float32), (np.int32, np.float64)])
    def test_tile_stats_compiled_python_and_numpy(
        self, rng: np.random.Generator, m: int, dtype: type, work: type
    ) -> None:
        lanes, width = 16, 11  # a ragged lane vector and unused lanes
        sample_major = np.full((m, lanes), 7, dtype)
        sample_major[:, :width] = rng.integers(1900, 2200, (m, width))
        base = np.zeros((1, lanes), work)
        base[0, :width] = rng.uniform(-2050, -2030, width)
        cos_w = np.cos(np.arange(m) * 0.5).astype(work)
        sin_w = np.sin(np.arange(m) * 0.5).astype(work)
        n_tiles = -(-m // 16)
        outs = []
        for function in (fused.tile_stats, fused.tile_stats.py_func):
            stats = np.full((4, n_tiles, lanes), np.nan, work)
            totals = np.full((3, lanes), np.nan)
            function(sample_major, width, -1.0, base, cos_w, sin_w, stats, totals)
            outs.append((stats[:, :, :width], totals[:, :width]))
        # float32 sums of |v| <= 300 over 16 samples: 1e-6 of the sum of magnitudes (the
        # compiled sums fuse the products into multiply-adds)
        np.testing.assert_allclose(outs[0][0], outs[1][0], rtol=1e-5, atol=1e-3)
        stats, totals = outs[0]
        v = -sample_major[:, :width].astype(float) - base[0, :width]
        pad = 16 * n_tiles - m  # zeros count neither in sums nor maxima

        def tiled(x: np.ndarray) -> np.ndarray:
            return np.pad(x, ((0, pad), (0, 0))).reshape(n_tiles, 16, width)

        scale = 1e-6 * tiled(np.abs(v)).sum(1)
        np.testing.assert_allclose(stats[0], tiled(v).sum(1), rtol=0, atol=scale.max())
        np.testing.assert_array_equal(stats[1], tiled(np.abs(v)).max(1).astype(work))
        for row, basis in ((2, cos_w), (3, sin_w)):
            expected = tiled(v * basis.astype(float)[:, None]).sum(1)
            np.testing.assert_allclose(stats[row], expected, rtol=0, atol=scale.max())
        # the record totals: the tile sums added in tile order in float64
        for k, row in enumerate((2, 3, 0)):
            in_order = np.zeros(width)
            for j in range(n_tiles):
                in_order += stats[row, j].astype(float)
            np.testing.assert_array_equal(totals[k], in_order)
        np.testing.assert_allclose(outs[1][1], totals, rtol=1e-6, atol=1e-2)

    def test_tile_stats_needs_whole_lane_vectors(self) -> None:
        stats = np.zeros((4, 1, 16), np.float32)
        with pytest.raises(DspValueError, match="lanes_of"):
            fused.tile_stats(
                np.zeros((16, 8), np.int16),  # 8 columns: fewer than one vector of 16 lanes
                8,
                -1.0,
                np.zeros((1, 16), np.float32),
                np.zeros(16, np.float32),
                np.zeros(16, np.float32),
                stats,
                np.zeros((3, 16)),
            )

    @pytest.mark.parametrize("width", [3, 8, 13, 16])
    @pytest.mark.parametrize(
        ("m", "dtype"),
        [
            (20, np.int16),
            (22, np.int16),
            (20, np.uint16),
            (20, np.uint8),
            (22, np.float32),
            (20, np.float64),
        ],
    )
    def test_transpose_block_compiled_python(
        self, rng: np.random.Generator, width: int, m: int, dtype: type
    ) -> None:
        # m = 20, 22: whole 8 x 8 tiles, then 4 or 6 samples one by one; 8 and 16 lanes:
        # whole tiles, 13: one and 5 lanes one by one, 3: none; vector shuffles for 2 bytes
        block = rng.integers(0, 65535, (width, m)).astype(dtype)
        for function in (fused.transpose_block, fused.transpose_block.py_func):
            xt = np.full((m, 16), 7, dtype)
            function(block, xt, width)
            np.testing.assert_array_equal(xt[:, :width], block.T)
            assert (xt[:, width:] == 7).all()

    @pytest.mark.parametrize("dtype", [np.int16, np.uint16, np.int32, np.float32])
    def test_transpose_tile8_any_offset_and_stride(
        self, rng: np.random.Generator, dtype: type
    ) -> None:
        # tiles at unaligned offsets of rows of unit stride (the shuffles for 2-byte samples)
        # and of every other column (the element-wise loop), compiled and numpy's
        src = rng.integers(0, 30000, (21, 40)).astype(dtype)

        @numba.njit
        def tile(src: np.ndarray, row: int, col: int, dst: np.ndarray) -> None:
            simd.transpose_tile8(src, row, col, dst)

        for view in (src, src[:, ::2]):
            for function in (tile, simd.transpose_tile8):
                dst = np.full((30, 25), 7, dtype)
                function(view, 3, 5, dst)
                np.testing.assert_array_equal(dst[5:13, 3:11], view[3:11, 5:13].T)
                dst[5:13, 3:11] = 7
                assert (dst == 7).all()  # nothing outside the tile

    def test_prefetch_row_asks_for_its_lines_and_changes_nothing(
        self, rng: np.random.Generator
    ) -> None:
        @numba.njit
        def ask(array: np.ndarray, i: int) -> None:
            simd.prefetch_row(array, i)

        for array in (rng.integers(0, 4000, (5, 1000)).astype(np.int16), rng.normal(size=(3, 7))):
            before = array.copy()
            for i in range(array.shape[0]):
                ask(array, i)
                simd.prefetch_row(array, i)  # in Python: nothing
            np.testing.assert_array_equal(array, before)
        # a row that runs backwards (negative stride) compiles and runs: its byte count is
        # negative, so no line is asked for (a prefetch never faults, so this checks only that)
        assert ask(array[:, ::-1], 0) is None
        # in the IR: llvm.prefetch for reading (0), into L2 (locality 2), of data (1), in a loop
        # over the lines of the row
        ir = ask.inspect_llvm(ask.signatures[0])
        assert "call void @llvm.prefetch.p0(ptr" in ir
        assert ", i32 0, i32 2, i32 1)" in ir

    @pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.float64])
    def test_transpose_buffers_compiled_python(self, dtype: type) -> None:
        raw = np.zeros((3, 1024), dtype)
        for function in (fused.transpose_buffers, fused.transpose_buffers.py_func):
            sample_major, padded = function(raw, 5)
            # 5 lanes rounded up to a whole lane vector of tile_stats (whole 8 x 8 tiles), and
            # a row beyond the record (read ahead by the strips)
            assert sample_major.shape == (1024 + 1, fused.lanes_of(5)) == (1025, LANES)
            assert LANES % 8 == 0
            assert (sample_major == 0).all()  # the unused lanes hold zeros
            # rows one 64-byte cache line longer than the records
            assert padded.shape == (5, 1024 + 64 // raw.itemsize)
            assert padded.strides[0] == 1024 * raw.itemsize + 64
            assert sample_major.dtype == padded.dtype == raw.dtype

    @pytest.mark.parametrize("with_moments", [True, False])
    def test_copy_rows_compiled_python(self, rng: np.random.Generator, with_moments: bool) -> None:
        block = rng.integers(-3000, 3000, (5, 21)).astype(np.int16)
        for function in (fused.copy_rows, fused.copy_rows.py_func):
            padded = np.full((7, 53), 7, np.int16)
            extremes = np.full((2, 7), 7.0)
            moments = np.full((2, 7), 7.0)
            function(block, padded, extremes, (3, 17), moments if with_moments else None)
            np.testing.assert_array_equal(padded[:5, :21], block)
            np.testing.assert_array_equal(extremes[:, :5], [block.min(1), block.max(1)])
            if with_moments:  # numpy's mean and std (n - 1) of the pre-trigger samples
                pre = block[:, 3:17].astype(float)
                np.testing.assert_allclose(moments[0, :5], pre.mean(1), rtol=1e-12)
                np.testing.assert_allclose(moments[1, :5], pre.std(1, ddof=1), rtol=1e-12)
            else:
                assert (moments == 7).all()
            assert (extremes[:, 5:] == 7).all()
            assert (moments[:, 5:] == 7).all()
            assert (padded[:5, 21:] == 7).all()  # the padding and the rows beyond: left alone
            assert (padded[5:] == 7).all()

    @pytest.mark.parametrize("m", [64, 70])
    @pytest.mark.parametrize("notch", [False, True])
    def test_shape_block_compiled_python_and_scipy(
        self, rng: np.random.Generator, m: int, notch: bool
    ) -> None:
        lanes, width = 16, 11  # a whole 8-lane group, a ragged one, unused lanes
        block = rng.integers(1900, 2200, (width, m)).astype(np.int16)
        cos_t, sin_t = np.cos(np.arange(m) * 0.5), np.sin(np.arange(m) * 0.5)
        pickup = np.zeros((3, lanes), np.float32)  # level, cosine and sine amplitudes
        pickup[0, :width] = rng.uniform(-2100, -2000, width)
        pickup[1:, :width] = rng.normal(0, 3, (2, width))
        level, ca, cb = pickup
        rf_sos = shaping.notch_sos(0.1, 5.0, 1.0) if notch else np.zeros((0, 6))
        sos = shaping.crrc_sos(20.0, 0.4, 2, 0.2)
        n_tiles = -(-m // 16)
        outs = []
        rf_w, sos_w = rf_sos.astype(np.float32), sos.astype(np.float32)
        q = fused.BlockParams(-1.0, 4, 36, False, False, 5.0, 0, 0)
        for function in (fused.shape_block, fused.shape_block.py_func):
            work = fused.block_work(block, lanes, cos_t, sin_t, rf_w, sos_w)
            # rows in xt also without a notch, to see that they are left alone
            work = work._replace(xt=np.zeros((m, lanes), np.float32))
            work.sample_major[:m, :width] = block.T
            work.pickup[:, :lanes] = pickup
            for name in ("xt", "yt", "z_rf1", "z_rf2", "z1", "z2", "noise_sums", "tile_max"):
                getattr(work, name).fill(np.nan)  # outputs and states: all written or reset
            function(work, width, q, rf_w, sos_w)
            xt, yt, tiles = work.xt, work.yt, work.tile_max
            s1, s2 = work.noise_sums
            outs.append((xt[:, :width], yt[:, :width], s1[:width], s2[:width], tiles[:, :width]))
        # the compiled form contracts multiply-adds (one rounding less): float32 values that
        # cancel a raw level of ~2048 (an ulp of 2.4e-4) then differ by a few of its ulps
        for a, b, atol in zip(outs[0], outs[1], (1e-3, 1e-3, 3e-2, 1e-1, 1e-3), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=atol)
        w = slice(0, width)
        corrected = -block.T - (level[w] + np.outer(cos_t, ca[w]) + np.outer(sin_t, cb[w]))
        if notch:  # xt: the notched unshaped samples, which give the charges
            corrected = signal.sosfilt(rf_sos, corrected, axis=0)
            # float32: an ulp of the raw level (~2048) is 2.4e-4; a few of them through the
            # sections
            np.testing.assert_allclose(outs[0][0], corrected, rtol=1e-5, atol=1e-3)
        else:  # the charges come from the raw samples: xt is left alone
            assert np.isnan(outs[0][0]).all()
        reference = signal.sosfilt(sos, corrected, axis=0)
        np.testing.assert_allclose(outs[0][1], reference, rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(outs[0][2], reference[4:36].sum(0), rtol=1e-4, atol=3e-2)
        np.testing.assert_allclose(outs[0][3], (reference[4:36] ** 2).sum(0), rtol=1e-4)
        padded = np.pad(reference, ((0, 16 * n_tiles - m), (0, 0)), constant_values=-np.inf)
        tile_max = padded.reshape(n_tiles, 16, width).max(1)
        np.testing.assert_allclose(outs[0][4], tile_max, rtol=1e-4, atol=1e-3)
        cos_t64, sin_t64 = np.cos(np.arange(64) * 0.5), np.sin(np.arange(64) * 0.5)
        basis = fused.tile_basis_sums(cos_t64, sin_t64, 16)
        np.testing.assert_allclose(basis, fused.tile_basis_sums.py_func(cos_t64, sin_t64, 16))
        np.testing.assert_allclose(basis[5], 16.0)


def test_pulse_table_equals_masked_slots(rng: np.random.Generator) -> None:
    # compiled and pure-Python gathering against numpy's masks over the used slots
    from rfpmt.dsp.pulses import PULSE_DTYPE
    from rfpmt.dsp.pulses import _gather_hits as gather_hits
    from rfpmt.dsp.pulses import _pulse_table as pulse_table

    n, max_hits, dt = 50, 4, 0.2
    slots, status = analysis.allocate(n, max_hits)
    status.n_hits[:] = rng.integers(0, max_hits + 1, n)
    status.flags[:] = rng.integers(0, 2**10, n)
    for name in ("time", "amplitude", "charge"):
        getattr(slots, name)[:] = rng.normal(0, 100, (n, max_hits))
    slots.flags[:] = rng.integers(0, 2**10, (n, max_hits))
    used = np.arange(max_hits)[None, :] < status.n_hits[:, None]
    wf, _ = np.nonzero(used)
    first = 1000  # the waveform index of row 0 (a pass of the fused chain over a later chunk)
    table = pulse_table(slots, status, dt, first)
    python = np.empty(table.shape, PULSE_DTYPE)
    gather_hits.py_func(slots, status, dt, first, python)
    for got in (table, python):
        np.testing.assert_array_equal(got["wf"], first + wf)
        np.testing.assert_array_equal(got["time"], slots.time[used] * dt)
        np.testing.assert_array_equal(got["amplitude"], slots.amplitude[used])
        np.testing.assert_array_equal(got["charge"], slots.charge[used] * dt)
        np.testing.assert_array_equal(got["flags"], slots.flags[used] | status.flags[wf])
