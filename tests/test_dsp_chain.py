"""Chain configuration: strict validation with units, TOML files, tiers that agree."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hepunits import MHz, ns

from rfpmt.dsp import find_pulses, flags, synthetic
from rfpmt.dsp import pulses as pulses_module
from rfpmt.dsp._fused import run_fused
from rfpmt.dsp.chain import default_chain_text, load_chain, resolve
from rfpmt.dsp.errors import ChainConfigError, DspTypeError, DspValueError
from rfpmt.dsp.pulses import process_waveforms

DT = 0.2 * ns


def test_default_chain_values() -> None:
    chain = load_chain()
    assert chain.polarity == -1
    assert chain.rf_method == "fit"
    assert chain.rf_frequency == pytest.approx(612.25 * MHz)
    assert chain.baseline_stop == pytest.approx(40 * ns)
    assert chain.shaping[0].kind == "crrc"
    assert chain.fusable
    assert load_chain(chain) is chain
    assert "612.25 MHz" in default_chain_text()


def test_default_tables_are_parsed_once_and_copied() -> None:
    # the built-in tables are parsed once per process; every chain gets its own copy, so a
    # caller who edits a chain's source tables does not change the next default chain
    first = load_chain()
    first.source["rf"]["threshold"] = 99.0
    first.source["shaping"].append({"type": "trapezoid"})
    again = load_chain()
    assert again.source["rf"]["threshold"] == 5.0
    assert len(again.source["shaping"]) == 1
    assert again == load_chain({"rf": {"threshold": 5.0}})


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"colour": 1}, "colour"),
        ({"hits": {"arms": 5}}, "arms"),
        ({"hits": {"min_gap": "2 MHz"}}, "hits.min_gap"),
        ({"hits": {"min_gap": 2}}, "hits.min_gap"),
        ({"hits": {"pre": "-1 ns"}}, "hits.pre"),
        ({"hits": {"disarm": 6.0}}, "hits.disarm"),
        ({"hits": {"max_hits": 0}}, "hits.max_hits"),
        ({"rf": {"frequency": "612.25 ns"}}, "rf.frequency"),
        ({"rf": {"method": "wavelet"}}, "rf.method"),
        ({"timing": {"fraction": 1.5}}, "timing.fraction"),
        ({"timing": {"interpolation": "spline"}}, "timing.interpolation"),
        ({"polarity": 0}, "polarity"),
        ({"precision": "float16"}, "precision"),
        ({"baseline": {"start": "50 ns"}}, "baseline.stop"),
        ({"shaping": [{"type": "crrc", "tau_int": "1 ns"}]}, r"shaping\[0\].*tau_diff"),
        (
            {"shaping": [{"type": "crrc", "tau_diff": "inf", "tau_int": "0 ns", "order": 2}]},
            r"shaping\[0\].tau_int",
        ),
        ({"shaping": [{"type": "bessel"}]}, r"shaping\[0\].type"),
        ({"shaping": [{"type": "sos", "sos": [[1, 0, 0]]}]}, r"shaping\[0\].sos"),
        ({"shaping": {"type": "crrc"}}, "shaping"),
        ({"saturation": {"low": 10, "high": 5}}, "saturation.high"),
    ],
)
def test_invalid_configurations_name_the_key(config: dict, match: str) -> None:
    with pytest.raises(ChainConfigError, match=match):
        load_chain(config)


def test_the_schema_from_the_fields_is_the_default_files() -> None:
    # the keys derived from the Chain fields are those of default_chain.toml (whose
    # [saturation] table is commented out), no more and no fewer
    from rfpmt.dsp.chain import _SECTIONS, _TOP

    tables = tomllib.loads(default_chain_text())
    assert set(tables) | {"saturation"} == _TOP
    assert set(_SECTIONS) == {name for name in _TOP if isinstance(tables.get(name, {}), dict)}
    for section, keys in _SECTIONS.items():
        assert keys == (set(tables[section]) if section != "saturation" else {"low", "high"})


def test_resolve_checks_the_record() -> None:
    chain = load_chain()
    with pytest.raises(ChainConfigError, match=r"baseline\.stop"):
        resolve(chain, DT, 100, (0.0, 1.0))  # 40 ns is 200 samples
    with pytest.raises(ChainConfigError, match="Nyquist"):
        resolve(chain, 1.0 * ns, 1000, (0.0, 1.0))  # 612 MHz above 500 MHz


def test_toml_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "chain.toml"
    path.write_text(
        'polarity = 1\n[hits]\narm = 7.0\n[[shaping]]\ntype = "moving_average"\nlength = "1 ns"\n'
    )
    chain = load_chain(path)
    assert chain.polarity == 1
    assert chain.arm == 7.0
    assert chain.disarm == 2.0
    assert chain.shaping[0].params["length"] == pytest.approx(1 * ns)
    assert not chain.fusable
    (tmp_path / "bad.toml").write_text("polarity = = 1")
    with pytest.raises(ChainConfigError, match="not valid TOML"):
        load_chain(tmp_path / "bad.toml")
    with pytest.raises(ChainConfigError, match="cannot be read"):
        load_chain(tmp_path / "missing.toml")


def _waves(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(4)
    starts = 60 * ns + rng.uniform(0, 50 * ns, n)
    x = synthetic.waveforms(
        synthetic.mcp_template(),
        768,
        DT,
        starts,
        rng.uniform(50, 500, n),
        noise=2.0,
        pickup=15.0,
        pickup_phase=rng.uniform(0, 2 * math.pi, n),
        baseline=2000,
        rng=rng,
    )
    return synthetic.quantise(x), starts


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {"rf": {"method": "notch"}},
        {"baseline": {"estimator": "median"}},
        {"timing": {"method": "leading_edge", "walk_coefficient": "0.5 ns"}},
        {
            "shaping": [
                {"type": "pole_zero", "tau": "30 ns"},
                {"type": "sos", "sos": [[0.5, 0.5, 0, 1, 0, 0]]},
            ]
        },
    ],
)
def test_fused_and_composable_tiers_agree(extra: dict) -> None:
    raw, _ = _waves()
    fused, fused_status = process_waveforms(raw, DT, {**extra, "precision": "float64", "block": 16})
    composable, status = process_waveforms(raw, DT, {**extra, "engine": "composable"})
    assert np.array_equal(fused["wf"], composable["wf"])
    assert np.array_equal(fused["flags"], composable["flags"])
    for name in ("time", "amplitude", "charge"):
        np.testing.assert_allclose(fused[name], composable[name], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fused_status["rf_amplitude"], status["rf_amplitude"], rtol=1e-9)
    # float32 blocks, several threads: the same pulses to float32 rounding (< 1 fs)
    single, _ = process_waveforms(raw, DT, {**extra, "block": 16}, threads=3)
    assert np.array_equal(single["wf"], fused["wf"])
    np.testing.assert_allclose(single["time"], fused["time"], atol=1e-5 * ns)


@pytest.mark.parametrize("threads", [1, 3])
def test_fused_passes_over_chunks_give_the_tables_of_one_pass(
    threads: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a waveform's results depend on it alone: the same tables from one pass and from passes
    # of 23 waveforms (ragged against blocks of 16) through the same reused hit slots
    raw, _ = _waves(100)
    raw[5, 300:310] = np.iinfo(raw.dtype).min  # saturated (SATURATED); no pulse (NO_PULSE)
    raw[7] = 2000
    config = {"block": 16}
    whole, whole_status = process_waveforms(raw, DT, config, threads=threads)
    monkeypatch.setattr(pulses_module, "FUSED_CHUNK", 23)
    assert raw.shape[0] > 3 * 23
    chunked, chunked_status = process_waveforms(raw, DT, config, threads=threads)
    assert np.array_equal(chunked, whole)
    assert np.array_equal(chunked_status, whole_status)
    assert np.array_equal(whole_status["wf"], np.arange(raw.shape[0]))
    assert whole_status["flags"][7] & flags.NO_PULSE
    assert np.any(whole["flags"][whole["wf"] == 5] & flags.SATURATED)


def test_run_fused_pieces_on_any_pool_fill_the_slots_of_one_thread() -> None:
    # 25 blocks of 4 in pieces of 3 blocks (the last ragged), taken by 3 threads of a pool
    # made per call or given for several calls: every slot and status row as one thread's
    raw, _ = _waves(99)
    chain = load_chain()
    resolved = resolve(chain, DT, raw.shape[1], (-32768.0, 32767.0), quantised=True)
    one = run_fused(raw, resolved, "float32", 4, 1)
    with ThreadPoolExecutor(max_workers=3) as pool:
        runs = [
            run_fused(raw, resolved, "float32", 4, 3),
            run_fused(raw, resolved, "float32", 4, 3, pool=pool),
        ]
    assert int(one[1].n_hits.sum()) >= raw.shape[0]
    for slots, status in runs:
        for mine, theirs in zip((*slots, *status), (*one[0], *one[1]), strict=True):
            assert np.array_equal(mine, theirs, equal_nan=True)


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.float32])
@pytest.mark.parametrize(("block", "length"), [(4, 768), (9, 766)])
def test_fused_tier_any_dtype_and_block(dtype: type, block: int, length: int) -> None:
    # the word-wise transpose of 2-byte samples, the element-wise one of the others and of
    # records whose length is no multiple of 4 (766: a ragged last tile too), and blocks
    # whose lanes are no multiple of 4 or 8, give the composable tier's pulses
    raw, _ = _waves()
    raw = (raw[:23, :length] // 16).astype(dtype)  # 8-bit codes fit every dtype
    config = {"precision": "float64", "block": block, "hits": {"noise_floor": 0.2}}
    fused, _ = process_waveforms(raw, DT, config)
    composable, _ = process_waveforms(raw, DT, {**config, "engine": "composable"})
    assert len(fused) >= len(raw)
    assert np.array_equal(fused["wf"], composable["wf"])
    assert np.array_equal(fused["flags"], composable["flags"])
    for name in ("time", "amplitude", "charge"):
        np.testing.assert_allclose(fused[name], composable[name], rtol=1e-9, atol=1e-9)


_IN_BOUNDS = """
import math
import numpy as np
from rfpmt.dsp import synthetic
from rfpmt.dsp.pulses import process_waveforms
rng = np.random.default_rng(5)
n = 45
x = synthetic.waveforms(
    synthetic.mcp_template(), 766, 0.2, 60.0 + rng.uniform(0, 50, n), rng.uniform(50, 500, n),
    noise=2.0, pickup=15.0, pickup_phase=rng.uniform(0, 2 * math.pi, n), baseline=2000,
    rng=rng,
)
raw = synthetic.quantise(x)
for block in (9, 40, 64):  # no whole lane vectors, a ragged last block, whole vectors
    for rf in ("fit", "notch", "none"):
        pulses, _ = process_waveforms(raw, 0.2, {"block": block, "rf": {"method": rf}}, threads=1)
        assert len(pulses) >= n, (block, rf, len(pulses))
print("in bounds")
"""


def test_fused_kernel_stays_in_bounds() -> None:
    # numba's bounds checks on every array index (a fresh compile: no cache); the borrowed
    # views and lane vectors skip them, the rest of the kernel, its work arrays sized by
    # lanes_of, is checked: an index past a work array raises IndexError
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "RFPMT_NUMBA_CACHE": "0"}
    done = subprocess.run(
        [sys.executable, "-c", _IN_BOUNDS], env=env, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip() == "in bounds"


@pytest.mark.parametrize(
    "stage",
    [
        {"type": "moving_average", "length": "1 ns"},
        {"type": "trapezoid", "rise": "1 ns", "flat": "0.4 ns"},
    ],
)
def test_fir_shapers_run_composable(stage: dict) -> None:
    raw, starts = _waves()
    pulses = find_pulses(raw, DT, {"shaping": [stage]})
    assert np.array_equal(np.unique(pulses["wf"]), np.arange(len(starts)))
    main = pulses[np.r_[True, pulses["wf"][1:] != pulses["wf"][:-1]]]
    offset = main["time"] - starts
    assert np.std(offset) < 0.1 * ns  # the same delay for every pulse


def test_big_endian_and_half_precision_samples() -> None:
    # the same values in another byte order or as float16 give the same pulses
    raw, _ = _waves()
    raw = raw[:6]
    native = find_pulses(raw, DT)
    assert len(native) >= len(raw)
    for other in (raw.astype(">i2"), (raw - 2000).astype(np.float16)):
        pulses = find_pulses(other, DT)
        assert np.array_equal(pulses["wf"], native["wf"])
        np.testing.assert_allclose(pulses["time"], native["time"], rtol=1e-6, atol=1e-6)


def test_bad_waveforms() -> None:
    with pytest.raises(DspValueError, match="2-D"):
        find_pulses(np.zeros(100), DT)
    with pytest.raises(DspTypeError, match="dtype"):
        find_pulses(np.zeros((2, 100), dtype=complex), DT)
    with pytest.raises(DspValueError, match="dt"):
        find_pulses(np.zeros((2, 300)), -1.0)
    with pytest.raises(DspValueError, match="NaN"):
        find_pulses(np.full((2, 300), np.nan), DT)


def test_empty_batch() -> None:
    pulses, status = process_waveforms(np.zeros((0, 512), np.int16), DT)
    assert pulses.size == 0
    assert status.size == 0
