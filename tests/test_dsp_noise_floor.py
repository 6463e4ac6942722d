"""The noise floor of the hit thresholds: ``"auto"`` for ADC codes, and noiseless records.

A record without noise has a pre-trigger RMS of zero, which would make every threshold zero.
For integer samples the default ``hits.noise_floor = "auto"`` floors the shaped noise at the
quantisation noise (1/sqrt(12) LSB through the shaping); for float samples it stays 0 and
such records get no hits, with a warning that says what to set.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hepunits import ns
from scipy import signal

from rfpmt.chain.files import process_file
from rfpmt.dsp import find_pulses, process_waveforms, synthetic
from rfpmt.dsp.chain import load_chain, quantisation_floor, resolve, stage_sos
from rfpmt.dsp.errors import ChainConfigError, DspWarning
from rfpmt.dsp.flags import NO_PULSE, NOISE_ZERO
from rfpmt.dsp.shaping import notch_sos
from rfpmt.io.waveform_files import write_waveform_file

DT = 0.2 * ns
N_SAMPLES = 512


def _noiseless(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Quantised pulses on a flat baseline of 2000 codes, no noise, no pickup."""
    template = synthetic.mcp_template()
    starts = 60 * ns + np.linspace(0, DT, n, endpoint=False)
    x = synthetic.waveforms(template, N_SAMPLES, DT, starts, 400.0, baseline=2000.0)
    return synthetic.quantise(x), starts


def test_auto_floor_is_the_shaped_quantisation_noise() -> None:
    chain = load_chain(None)
    sos = np.concatenate([stage_sos(stage, DT) for stage in chain.shaping])
    impulse = np.zeros(N_SAMPLES)
    impulse[0] = 1.0
    gain = math.sqrt(float(np.sum(signal.sosfilt(sos, impulse) ** 2)))
    floor = quantisation_floor(chain, DT, N_SAMPLES)
    np.testing.assert_allclose(floor, gain / math.sqrt(12.0), rtol=1e-12)
    # rounding noise, uniform in +-1/2 LSB, through the shaping: its RMS is that floor; 4e5
    # samples measure an RMS to 1/sqrt(2 * 4e5) = 0.11 % (more for the correlated output)
    rng = np.random.default_rng(5)
    shaped = signal.sosfilt(sos, rng.uniform(-0.5, 0.5, 400_000))[N_SAMPLES:]
    assert abs(shaped.std() / floor - 1.0) < 0.02
    # with the notch, the noise gain is that of notch and shaping in series
    notched = load_chain({"rf": {"method": "notch"}})
    both = np.concatenate([notch_sos(notched.rf_frequency, notched.rf_quality, DT), sos])
    gain = math.sqrt(float(np.sum(signal.sosfilt(both, impulse) ** 2)))
    np.testing.assert_allclose(
        quantisation_floor(notched, DT, N_SAMPLES), gain / math.sqrt(12.0), rtol=1e-12
    )
    resolved = resolve(chain, DT, N_SAMPLES, (0.0, 4095.0), quantised=True)
    assert resolved.analysis.noise_floor == floor
    assert resolve(chain, DT, N_SAMPLES, (0.0, 4095.0)).analysis.noise_floor == 0.0


def test_noiseless_adc_codes_give_one_hit_each() -> None:
    raw, starts = _noiseless(10)
    pulses, status = process_waveforms(raw, DT, {"rf": {"method": "none"}})
    assert np.all(status["n_hits"] == 1)
    assert np.all(pulses["flags"] == NOISE_ZERO)  # the zero RMS is still reported
    # the 30 % CFD point of the noiseless pulses: the same delay from every start, to the
    # rounding of the codes (1 LSB of a 400-code pulse)
    delay = pulses["time"] - starts
    assert np.ptp(delay) < 5e-3 * ns


def test_noiseless_floats_warn_and_give_no_hits() -> None:
    raw, _ = _noiseless(4)
    with pytest.warns(DspWarning, match=r"4 of 4 waveforms have no noise.*hits\.noise_floor"):
        pulses, status = process_waveforms(raw.astype(np.float64), DT, {"rf": {"method": "none"}})
    assert pulses.size == 0
    assert np.all(status["flags"] == NO_PULSE | NOISE_ZERO)
    # a floor in input units gives the thresholds back, and no warning
    pulses = find_pulses(raw.astype(np.float64), DT, {"hits": {"noise_floor": 0.5}})
    assert pulses.size == 4


@pytest.mark.parametrize("value", ["manual", -1.0, True])
def test_bad_noise_floor_is_refused(value: object) -> None:
    with pytest.raises(ChainConfigError, match=r"hits\.noise_floor"):
        load_chain({"hits": {"noise_floor": value}})


def test_a_noiseless_run_without_floor_warns_once_at_the_caller(tmp_path: Path) -> None:
    raw, _ = _noiseless(12)
    path = tmp_path / "run.h5"
    write_waveform_file(path, raw, DT)
    config = {"rf": {"method": "none"}, "hits": {"noise_floor": 0.0}}  # "auto" would floor
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = process_file(path, tmp_path / "hits.h5", config, chunk_rows=5)
    ours = [w for w in caught if issubclass(w.category, DspWarning)]
    assert len(ours) == 1  # three chunks, one warning
    assert "12 of 12 waveforms have no noise" in str(ours[0].message)
    assert ours[0].filename == __file__  # points at the caller, not into rfpmt
    assert summary["no_thresholds"] == 12
    with pytest.warns(DspWarning) as record:
        find_pulses(raw.astype(np.float64), DT, {"rf": {"method": "none"}})
    assert record[0].filename == __file__
