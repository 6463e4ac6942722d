"""Tapped-delay-line TDC: code density recovers the bin widths; resolution against theory."""

from __future__ import annotations

import numpy as np
import pytest

from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.firmware_models.tdc import (
    Calibration,
    DelayLine,
    centre_table,
    code_density_calibration,
    expected_rms,
    fine_codes,
    make_delay_line,
    measure,
    resolution,
)

PERIOD = 2.5  # ns, a 400 MHz system clock
BIN = 0.02  # ns
TABLE_BITS = 16


def _exact_calibration(line: DelayLine) -> Calibration:
    widths = line.effective_widths()
    table = centre_table(widths, line.period, TABLE_BITS)
    return Calibration(widths, np.zeros_like(widths), table, TABLE_BITS, 0)


def _rms_error(line: DelayLine, calibration: Calibration, n: int, seed: int) -> float:
    return resolution(line, calibration, n, np.random.default_rng(seed))


def test_codes_count_cell_boundaries() -> None:
    line = DelayLine(np.array([[1.0, 2.0, 1.0, 5.0]]), np.zeros(1), 4.0)
    codes = fine_codes(line, [0.5, 1.0, 2.9, 3.0, 4.0])
    assert codes[:, 0].tolist() == [0, 1, 1, 2, 3]
    np.testing.assert_allclose(line.effective_widths(), [[1.0, 2.0, 1.0, 0.0, 0.0]])


def test_code_density_recovers_widths_within_multinomial_error() -> None:
    rng = np.random.default_rng(2024)
    line = make_delay_line(BIN, PERIOD, dnl=0.4, rng=rng)
    n_hits = 400_000
    calibration = code_density_calibration(
        line, fine_codes(line, rng.uniform(0.0, PERIOD, n_hits)), table_bits=TABLE_BITS
    )
    true = line.effective_widths()
    reachable = true > 0.0
    assert np.count_nonzero(reachable) > 100
    # multinomial standard error from the true probabilities; 5 sigma per bin keeps the
    # family-wise false-alarm probability of ~130 bins below 1e-4
    p = true / PERIOD
    sigma = PERIOD * np.sqrt(p * (1.0 - p) / n_hits)
    z = (calibration.widths - true)[reachable] / sigma[reachable]
    assert np.max(np.abs(z)) < 5.0
    assert np.all(calibration.widths[~reachable] == 0.0)
    # the pulls are standard normal: their mean square is 1 within 4 sigma of chi2/k
    k = z.size
    assert abs(np.mean(z**2) - 1.0) < 4.0 * np.sqrt(2.0 / k)
    # the widths sum to the period exactly (every hit lands in some bin)
    assert calibration.widths.sum() == pytest.approx(PERIOD, rel=1e-12)
    # errors from p-hat agree with the true ones: sqrt(p-hat) is off by 1 / (2 sqrt(n p)),
    # under 1 % for bins with more than 2500 hits
    reachable &= p * n_hits > 2500
    np.testing.assert_allclose(calibration.sigma[reachable], sigma[reachable], rtol=0.05)


def test_ideal_bins_give_lsb_over_sqrt12() -> None:
    line = make_delay_line(BIN, PERIOD)
    rms = _rms_error(line, _exact_calibration(line), 200_000, 1)
    # relative standard error of an RMS estimate of a uniform error: sqrt(0.8 / n) / 2;
    # the table LSB (38 fs) adds a negligible variance
    assert rms == pytest.approx(BIN / np.sqrt(12.0), rel=4.0 * np.sqrt(0.8 / 200_000) / 2 + 1e-4)


def test_dnl_resolution_matches_sum_of_cubed_widths() -> None:
    rng = np.random.default_rng(9)
    line = make_delay_line(BIN, PERIOD, dnl=0.5, rng=rng)
    expected = float(expected_rms(line)[0])
    assert expected > 1.1 * BIN / np.sqrt(12.0)  # DNL costs resolution
    rms = _rms_error(line, _exact_calibration(line), 200_000, 2)
    # the RMS estimate has a relative standard error sqrt((kurtosis - 1) / n) / 2 < 0.2 % for
    # a kurtosis below 3 (uniform: 1.8); 2 % is a 10-sigma tolerance
    assert rms == pytest.approx(expected, rel=0.02)


def test_code_density_table_approaches_the_exact_one() -> None:
    rng = np.random.default_rng(4)
    line = make_delay_line(BIN, PERIOD, dnl=0.3, rng=rng)
    codes = fine_codes(line, rng.uniform(0.0, PERIOD, 1_000_000))
    calibration = code_density_calibration(line, codes, table_bits=TABLE_BITS)
    rms = _rms_error(line, calibration, 200_000, 3)
    exact = float(expected_rms(line)[0])
    # the centre errors (random walk of ~130 width errors, ~1.5 ps at 1e6 hits) add in
    # quadrature to the exact-table RMS
    assert exact <= rms < np.hypot(exact, 2.0e-3)


def test_wave_union_subdivides_ideal_bins() -> None:
    edges = 4
    line = make_delay_line(BIN, PERIOD, wave_union=edges)
    assert line.n_channels == edges
    rms = _rms_error(line, _exact_calibration(line), 200_000, 5)
    subdivided = BIN / edges / np.sqrt(12.0)
    # the ends of the range (a fraction 2 * BIN / PERIOD of hits) are not subdivided
    upper = np.sqrt(subdivided**2 + 2.0 * BIN / PERIOD * BIN**2 / 12.0)
    assert 0.99 * subdivided <= rms <= upper


def test_multi_sampling_averages_independent_lines() -> None:
    rng = np.random.default_rng(6)
    single = make_delay_line(BIN, PERIOD, dnl=0.3, rng=rng)
    lines = make_delay_line(BIN, PERIOD, dnl=0.3, n_lines=16, rng=rng)
    assert not np.array_equal(lines.widths[0], lines.widths[1])
    rms_1 = _rms_error(single, _exact_calibration(single), 100_000, 7)
    rms_16 = _rms_error(lines, _exact_calibration(lines), 100_000, 7)
    # independent quantisation errors average as 1/sqrt(16); factor 2 margin for one draw
    assert rms_16 < rms_1 / 4.0 * 2.0
    assert rms_16 > rms_1 / 16.0


def test_measure_reconstructs_absolute_times() -> None:
    rng = np.random.default_rng(8)
    line = make_delay_line(BIN, PERIOD, dnl=0.3, rng=rng)
    calibration = _exact_calibration(line)
    times = rng.uniform(0.0, 1e6, 50_000)  # up to 1 ms
    coarse, stamp = measure(line, calibration, times)
    assert np.all(coarse == np.floor(times / PERIOD) + 1)
    error = stamp * PERIOD / 2**TABLE_BITS - times
    # within the widest bin, and unbiased to 4 standard errors of the mean
    assert np.max(np.abs(error)) <= line.effective_widths().max()
    assert abs(np.mean(error)) < 4.0 * np.std(error) / np.sqrt(error.size)


class TestExceptions:
    def test_bad_line(self) -> None:
        with pytest.raises(FirmwareValueError, match=r"bin_width=3.0 must be in \(0, period"):
            make_delay_line(3.0, PERIOD)
        with pytest.raises(FirmwareValueError, match="rng must be given"):
            make_delay_line(BIN, PERIOD, dnl=0.2)
        with pytest.raises(
            FirmwareValueError, match=r"wave_union=0 is out of range: allowed integers 1 to 16"
        ):
            make_delay_line(BIN, PERIOD, wave_union=0)

    def test_bad_codes(self) -> None:
        line = make_delay_line(BIN, PERIOD)
        with pytest.raises(FirmwareValueError, match=r"codes must lie in \[0, "):
            code_density_calibration(line, np.full((10, 1), 10_000))
        with pytest.raises(FirmwareValueError, match="needs at least 2"):
            code_density_calibration(line, np.zeros((1, 1), dtype=np.int64))
        with pytest.raises(FirmwareValueError, match="shape"):
            code_density_calibration(line, np.zeros((10, 2), dtype=np.int64))
        with pytest.raises(FirmwareValueError, match="times must be finite"):
            measure(line, _exact_calibration(line), [-1.0])
