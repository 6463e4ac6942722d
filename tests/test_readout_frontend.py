"""Tests of the front end: shaper against analytic values, RF pickup, noise and digitizer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hepunits import GHz, MHz, ns, ps, volt
from scipy import integrate, signal

from rfpmt.readout.errors import ReadoutValueError
from rfpmt.readout.frontend import (
    MILLIVOLT,
    Digitizer,
    NoiseModel,
    RFPickup,
    Shaper,
    shaped_noise_rms,
    white_sample_sigma,
)

F_RF = 612.25 * MHz


class TestShaper:
    def test_analytic_impulse_response_peak_and_area(self) -> None:
        shaper = Shaper(tau=1.5 * ns, order=3)
        t = np.linspace(0, 60 * ns, 600001)
        h = shaper.impulse_response(t)
        # peak n*tau with value `gain` (definition of the gain), area = DC transimpedance
        assert t[np.argmax(h)] == pytest.approx(4.5 * ns, abs=1e-3 * ns)
        assert h.max() == pytest.approx(shaper.gain, rel=1e-9)
        assert integrate.trapezoid(h, t) == pytest.approx(shaper.dc_gain, rel=1e-9)
        assert shaper.impulse_response(-1 * ns) == 0.0

    @pytest.mark.parametrize("order", [1, 2, 4])
    def test_digital_impulse_response_converges_to_analytic(self, order: int) -> None:
        shaper = Shaper(tau=1 * ns, order=order)
        errors = []
        for fs in (50 * GHz, 100 * GHz):
            sos = shaper.digital_sos(fs, F_RF)
            n = int(40 * ns * fs)
            x = np.zeros(n)
            x[0] = fs  # unit charge in one sample: current 1/T
            y = signal.sosfilt(sos, x)
            exact = shaper.impulse_response(np.arange(n) / fs)
            # sample 0 is left out: for order 1, h' jumps at t = 0 and the trapezoid rule of
            # the bilinear transform gives that sample an O(T/tau) error
            errors.append(np.max(np.abs(y - exact)[1:]) / shaper.gain)
        # bilinear transform: error O((T/tau)^2); below 1e-3 of the peak at T = tau/50 and
        # falling by ~4 when T halves
        assert errors[0] < 1e-3
        assert 3.0 < errors[0] / errors[1] < 5.0

    @pytest.mark.parametrize("fs", [5 * GHz, 100 * GHz])
    def test_prewarped_response_exact_at_rf(self, fs: float) -> None:
        shaper = Shaper(tau=1 * ns, order=2)
        sos = shaper.digital_sos(fs, F_RF)
        _, h = signal.sosfreqz(sos, worN=[F_RF], fs=fs)
        assert abs(h[0]) == pytest.approx(abs(shaper.response(F_RF)), rel=1e-9)
        assert np.angle(h[0]) == pytest.approx(np.angle(shaper.response(F_RF)), abs=1e-9)
        _, dc = signal.sosfreqz(sos, worN=[0.0], fs=fs)
        assert abs(dc[0]) == pytest.approx(shaper.dc_gain, rel=1e-9)

    def test_attenuation_at_rf_analytic_and_filtered(self) -> None:
        shaper = Shaper(tau=2 * ns, order=2)
        omega_tau = 2 * math.pi * F_RF * shaper.tau
        expected = (1 + omega_tau**2) ** -1.5
        assert shaper.attenuation(F_RF) == pytest.approx(expected, rel=1e-12)
        assert abs(shaper.response(F_RF)) / shaper.dc_gain == pytest.approx(expected, rel=1e-12)
        # a long sinusoid through the discretised filter settles to the analytic amplitude
        fs = 5 * GHz
        t = np.arange(int(400 * ns * fs)) / fs
        y = signal.sosfilt(shaper.digital_sos(fs, F_RF), np.sin(2 * math.pi * F_RF * t))
        steady = y[len(y) // 2 :]
        assert np.max(np.abs(steady)) / shaper.dc_gain == pytest.approx(expected, rel=2e-3)

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"tau": 0.0}, "tau"),
            ({"order": 0}, "order"),
            ({"order": 2.0}, "order"),
            ({"gain": -1.0}, "gain"),
        ],
    )
    def test_bad_parameters(self, kwargs: dict[str, float], match: str) -> None:
        with pytest.raises(ReadoutValueError, match=match):
            Shaper(**kwargs)  # type: ignore[arg-type]

    def test_prewarp_above_nyquist_rejected(self) -> None:
        with pytest.raises(ReadoutValueError, match="prewarp"):
            Shaper().digital_sos(1 * GHz, F_RF)


class TestNoise:
    def test_shaped_white_noise_matches_parseval(self) -> None:
        shaper = Shaper(tau=1 * ns, order=2)
        density = NoiseModel().amplifier_current_density
        fs = 50 * GHz
        rng = np.random.default_rng(3)
        x = white_sample_sigma(density, fs) * rng.standard_normal(400_000)
        y = signal.sosfilt(shaper.digital_sos(fs, F_RF), x)[2000:]
        expected = shaped_noise_rms(shaper, density)
        # correlation time ~ 3 tau = 150 samples: ~2600 independent values, std of the rms
        # estimate ~ 1/sqrt(2*2600) = 1.4 %; 4 sigma plus the bilinear error gives 7 %
        assert np.std(y) == pytest.approx(expected, rel=0.07)

    def test_johnson_density(self) -> None:
        from hepunits import K, k_Boltzmann, ohm

        model = NoiseModel(temperature=300 * K)
        assert model.johnson_density(1000 * ohm) == pytest.approx(
            math.sqrt(4 * k_Boltzmann * 300 * K / (1000 * ohm))
        )
        with pytest.raises(ReadoutValueError, match="resistance"):
            model.johnson_density(0.0)

    def test_flicker_spectrum_slope(self) -> None:
        model = NoiseModel(output_rms=1 * MILLIVOLT, flicker_corner=50 * MHz)
        fs = 5 * GHz
        rng = np.random.default_rng(4)
        noise = model.flicker(2000, 1024, fs, rng)
        power = np.mean(np.abs(np.fft.rfft(noise, axis=-1)) ** 2, axis=0)
        # bins 8 and 32: a 1/f spectrum gives a power ratio of 4; each mean of 2000
        # exponential periodogram values has 2.2 % error, so 4 sigma of the ratio is 13 %
        assert power[8] / power[32] == pytest.approx(4.0, rel=0.13)
        assert np.all(NoiseModel().flicker(2, 16, fs, rng) == 0.0)

    def test_negative_noise_rejected(self) -> None:
        with pytest.raises(ReadoutValueError, match="output_rms"):
            NoiseModel(output_rms=-1.0)


class TestPickup:
    def test_record_voltage_equals_pointwise(self) -> None:
        shaper = Shaper()
        pickup = RFPickup(amplitude=1e6, harmonics=(0.5, 0.2), phase=0.3)
        rng = np.random.default_rng(5)
        t0 = rng.uniform(0, 1e6 * ns, size=7)
        dt = 0.2 * ns
        jitter = 1 * ps * rng.standard_normal((7, 256))
        times = t0[:, None] + dt * np.arange(256) + jitter
        exact = pickup.shaped_voltage(times, shaper, channel=1)
        fast = pickup.record_voltage(t0, 256, dt, shaper, channel=1, jitter=jitter)
        scale = np.max(np.abs(exact))
        # first-order jitter expansion: error (2 pi 3 f 1 ps)^2 / 2 ~ 7e-5 of the amplitude
        assert np.max(np.abs(fast - exact)) / scale < 2e-4
        plain = pickup.record_voltage(t0, 256, dt, shaper, channel=1)
        direct = pickup.shaped_voltage(t0[:, None] + dt * np.arange(256), shaper, channel=1)
        assert np.max(np.abs(plain - direct)) / scale < 1e-9

    def test_phase_locked_and_attenuated(self) -> None:
        shaper = Shaper()
        pickup = RFPickup(amplitude=1e6, harmonics=())
        t = np.linspace(0, 10 * ns, 101)
        v = pickup.shaped_voltage(t, shaper)
        period = 1 / pickup.frequency
        assert np.allclose(
            pickup.shaped_voltage(t + 12345 * period, shaper), v, atol=1e-9 * v.max()
        )
        assert np.max(np.abs(v)) == pytest.approx(
            pickup.amplitude * abs(shaper.response(pickup.frequency)), rel=1e-3
        )

    def test_bad_pickup(self) -> None:
        with pytest.raises(ReadoutValueError, match="amplitude"):
            RFPickup(amplitude=-1.0)
        with pytest.raises(ReadoutValueError, match="frequency"):
            RFPickup(amplitude=1.0, frequency=0.0)


class TestDigitizer:
    def test_quantisation_round_trip(self) -> None:
        adc = Digitizer(bits=12, full_range=1 * volt, polarity=-1)
        rng = np.random.default_rng(6)
        v = rng.uniform(-0.8, 0.1, size=(50, 100)) * volt
        codes, saturated = adc.digitize(v)
        assert codes.dtype == np.int16
        assert not saturated.any()
        assert np.max(np.abs(adc.volts(codes) - v)) <= adc.lsb / 2 * (1 + 1e-12)
        assert adc.lsb == pytest.approx(1 * volt / 4096)
        assert adc.baseline_code == round(0.85 * 4095)

    def test_saturation_flags(self) -> None:
        adc = Digitizer(bits=8, full_range=1 * volt, offset=200)
        v = np.zeros((3, 10))
        v[1, 4] = -1.0 * volt  # below code 0
        v[2, 0] = 0.5 * volt  # above code 255
        codes, saturated = adc.digitize(v)
        assert saturated.tolist() == [False, True, True]
        assert codes[1, 4] == 0
        assert codes[2, 0] == 255
        assert np.all(codes[0] == 200)

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"bits": 16}, "bits"),
            ({"polarity": 0}, "polarity"),
            ({"offset": 5000}, "offset"),
            ({"sampling_rate": 0.0}, "sampling_rate"),
            ({"full_range": -1.0}, "full_range"),
        ],
    )
    def test_bad_digitizer(self, kwargs: dict[str, float], match: str) -> None:
        with pytest.raises(ReadoutValueError, match=match):
            Digitizer(**kwargs)  # type: ignore[arg-type]


def test_quantise_kernel_matches_python_and_numpy() -> None:
    from rfpmt.readout.frontend import quantise

    rng = np.random.default_rng(12)
    v = rng.uniform(-1.2, 0.4, size=(6, 50)) * volt
    noise = rng.standard_normal((6, 50)).astype(np.float32)
    results = []
    for func in (quantise, quantise.py_func):
        codes = np.empty((6, 50), dtype=np.int16)
        flags = np.empty(6, dtype=bool)
        func(v, -1.0, noise, 1e-3 * volt, 1e-3 * volt, 3000.0, 4095.0, codes, flags)
        results.append((codes, flags))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    reference = np.clip(np.rint((-v + 1e-3 * volt * noise) / (1e-3 * volt)) + 3000, 0, 4095)
    np.testing.assert_array_equal(results[0][0], reference.astype(np.int16))


def test_phasor_sum_kernel_matches_python_and_matmul() -> None:
    from rfpmt.readout.frontend import phasor_sum

    rng = np.random.default_rng(13)
    rows, slopes, basis = rng.normal(size=(4, 6)), rng.normal(size=(4, 6)), rng.normal(size=(6, 30))
    jitter = rng.normal(size=(4, 30)).astype(np.float32)
    outputs = []
    for func in (phasor_sum, phasor_sum.py_func):
        out = np.ones((4, 30))
        func(rows, slopes, basis, jitter, out)
        outputs.append(out)
    np.testing.assert_allclose(outputs[0], outputs[1], rtol=1e-12)
    np.testing.assert_allclose(outputs[0], 1 + rows @ basis + jitter * (slopes @ basis), rtol=1e-6)
