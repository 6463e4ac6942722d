"""Tests of waveform run files: streaming round trip, attributes, atomic writes, bad input."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rfpmt.core.errors import DataFileError
from rfpmt.io.waveform_files import (
    DigitizerCalibration,
    iter_waveforms,
    read_attributes,
    read_calibration,
    read_truth,
    read_waveforms,
    waveform_rows,
    write_waveform_run,
)

CAL = DigitizerCalibration(
    adc_bits=12, adc_offset=3481.0, adc_lsb_mV=1000 / 4096, polarity=-1, sampling_rate_GHz=5.0
)


def _block(rng: np.random.Generator, first_event: int, n_events: int, n_samples: int) -> dict:
    rows = 2 * n_events
    return {
        "event": np.repeat(np.arange(first_event, first_event + n_events), 2),
        "channel": np.tile(np.array([0, 1], dtype=np.int16), n_events),
        "t0": np.repeat(rng.uniform(0, 1e9, n_events), 2),
        "dt": np.full(rows, 0.2),
        "values": rng.integers(0, 4096, (rows, n_samples)).astype(np.int16),
        "saturated": rng.uniform(size=rows) < 0.1,
        "trigger_time": np.repeat(rng.uniform(0, 1e9, n_events), 2),
    }


def _write(path: Path, blocks: list[dict], n_samples: int) -> None:
    with write_waveform_run(
        path,
        anode="resistive",
        n_channels=2,
        n_samples=n_samples,
        calibration=CAL,
        config={"test": 1},
        seed=42,
        attributes={"ring_radius_mm": 10.0},
        chunk_rows=8,
    ) as writer:
        for index, block in enumerate(blocks):
            writer.append_waveforms(block)
            truth = {"event": block["event"][::2], "time": block["t0"][::2] + 40.0}
            writer.append_truth(truth, {"event": "", "time": "ns"})
            assert writer.rows == sum(len(b["event"]) for b in blocks[: index + 1])


def test_round_trip_with_attributes(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    blocks = [_block(rng, 0, 5, 64), _block(rng, 5, 3, 64)]
    path = tmp_path / "run.h5"
    _write(path, blocks, 64)
    joined = {key: np.concatenate([b[key] for b in blocks]) for key in blocks[0]}
    block = read_waveforms(path)
    for key, value in joined.items():
        np.testing.assert_array_equal(getattr(block, key), value)
    assert block.values.dtype == np.int16
    part = read_waveforms(path, 3, 9)
    np.testing.assert_array_equal(part.values, joined["values"][3:9])
    streamed = list(iter_waveforms(path, block_rows=3))
    assert [b.start for b in streamed] == [0, 3, 6, 9, 12, 15]
    np.testing.assert_array_equal(np.concatenate([b.values for b in streamed]), joined["values"])
    assert read_calibration(path) == CAL
    attrs = read_attributes(path)
    assert attrs["anode"] == "resistive"
    assert attrs["n_channels"] == 2
    assert attrs["ring_radius_mm"] == 10.0
    assert waveform_rows(path) == 16
    truth = read_truth(path)
    np.testing.assert_array_equal(truth["event"], np.arange(8))
    with h5py.File(path) as file:
        assert file.attrs["seed"] == 42
        group = file["waveforms"]
        assert group.attrs["datatype"].startswith("table{event,channel,t0,dt,values")
        assert group["values"].attrs["units"] == "ADC"
        assert group["t0"].attrs["units"] == "ns"
        assert group["values"].chunks == (8, 64)
        assert file["truth/time"].attrs["units"] == "ns"


def test_calibration_converts_to_millivolts() -> None:
    assert CAL.millivolts([3481, 3481 - 4096]) == pytest.approx([0.0, -1000.0])


@settings(max_examples=20)
@given(hnp.arrays(np.int16, st.tuples(st.integers(1, 6), st.integers(1, 17))))
def test_values_round_trip_property(values: np.ndarray) -> None:
    import tempfile

    rows, n_samples = values.shape
    block = {
        "event": np.arange(rows),
        "channel": np.zeros(rows, dtype=np.int16),
        "t0": np.linspace(0.0, 1.0, rows),
        "dt": np.full(rows, 0.2),
        "values": values,
        "saturated": np.zeros(rows, dtype=bool),
        "trigger_time": np.zeros(rows),
    }
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "r.h5"
        with write_waveform_run(
            path,
            anode="delay-line",
            n_channels=1,
            n_samples=n_samples,
            calibration=CAL,
            config=None,
            seed=None,
        ) as writer:
            writer.append_waveforms(block)
        np.testing.assert_array_equal(read_waveforms(path).values, values)


def _write_then_fail(path: Path) -> None:
    with write_waveform_run(
        path, anode="resistive", n_channels=2, n_samples=8, calibration=CAL, config=None, seed=1
    ) as writer:
        writer.append_waveforms(_block(np.random.default_rng(0), 0, 2, 8))
        message = "boom"
        raise RuntimeError(message)


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    with pytest.raises(RuntimeError, match="boom"):
        _write_then_fail(path)
    assert list(tmp_path.iterdir()) == []
    with (
        pytest.raises(ValueError, match="no waveforms"),
        write_waveform_run(
            path, anode="resistive", n_channels=2, n_samples=8, calibration=CAL, config=None, seed=1
        ),
    ):
        pass
    assert list(tmp_path.iterdir()) == []


def test_bad_writes(tmp_path: Path) -> None:
    with (
        pytest.raises(ValueError, match="anode"),
        write_waveform_run(
            tmp_path / "a.h5",
            anode="pixel",
            n_channels=2,
            n_samples=8,
            calibration=CAL,
            config=None,
            seed=1,
        ),
    ):
        pass
    with (
        pytest.raises(ValueError, match="shape"),
        write_waveform_run(
            tmp_path / "b.h5",
            anode="resistive",
            n_channels=2,
            n_samples=9,
            calibration=CAL,
            config=None,
            seed=1,
        ) as writer,
    ):
        writer.append_waveforms(_block(np.random.default_rng(0), 0, 2, 8))
    with (
        pytest.raises(ValueError, match="columns"),
        write_waveform_run(
            tmp_path / "c.h5",
            anode="resistive",
            n_channels=2,
            n_samples=8,
            calibration=CAL,
            config=None,
            seed=1,
        ) as writer,
    ):
        writer.append_waveforms({"event": [0]})
    assert list(tmp_path.iterdir()) == []


def test_bad_reads(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="does not exist"):
        read_waveforms(tmp_path / "missing.h5")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as file:
        file.create_group("hits")
    with pytest.raises(DataFileError, match="no /waveforms"):
        read_waveforms(other)
    with pytest.raises(DataFileError, match="no /waveforms"):
        read_calibration(other)
    with pytest.raises(ValueError, match="block_rows"):
        list(iter_waveforms(other, block_rows=0))
    with pytest.raises(ValueError, match="start"):
        read_waveforms(other, start=-1)


@pytest.mark.parametrize(
    ("name", "value", "allowed"),
    [
        ("polarity", "sideways", "+1 or -1"),
        ("polarity", 2, "+1 or -1"),
        ("adc_bits", 0, "an integer 1 to 32"),
        ("adc_bits", 12.5, "an integer 1 to 32"),
        ("sampling_rate_GHz", -5.0, "a finite number > 0"),
        ("adc_offset", np.inf, "a finite number"),
    ],
)
def test_attributes_checked_on_open(tmp_path: Path, name: str, value: object, allowed: str) -> None:
    path = tmp_path / "run.h5"
    _write(path, [_block(np.random.default_rng(1), 0, 2, 16)], 16)
    with h5py.File(path, "a") as file:
        file["waveforms"].attrs[name] = value
    message = f"run.h5:/waveforms: attribute {name}=.* is invalid: must be {re.escape(allowed)}$"
    for read in (read_calibration, read_attributes, waveform_rows, read_waveforms):
        with pytest.raises(DataFileError, match=message):
            read(path)
