"""HDF5 tables, provenance and atomic writes."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import rfpmt
from rfpmt import h5io
from rfpmt.errors import DataFileError


def test_table_round_trip_with_attributes(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    columns = {
        "time": rng.normal(size=50),
        "values": rng.integers(-2000, 2000, size=(50, 16)).astype(np.int16),
        "flags": np.arange(50, dtype=np.uint16),
    }
    path = tmp_path / "t.h5"
    with h5io.atomic_output(path) as tmp, h5py.File(tmp, "w") as file:
        h5io.write_provenance(file, {"a": 1}, seed=7)
        h5io.create_table(file, "hits", columns, {"time": "ns", "values": "ADC", "flags": ""})
    with h5py.File(path, "r") as file:
        back = h5io.read_table(file, "hits")
        units = h5io.table_units(file, "hits")
        assert file["hits"].attrs["datatype"] == "table{time,values,flags}"
        assert file["hits/values"].attrs["datatype"] == "array_of_equalsized_arrays<1,1>{real}"
        assert file["hits/time"].attrs["datatype"] == "array<1>{real}"
        assert file.attrs["rfpmt_version"] == rfpmt.__version__
        assert file.attrs["seed"] == 7
        assert json.loads(file.attrs["config_json"]) == {"a": 1}
        assert file.attrs["config_hash"] == h5io.config_hash({"a": 1})
    assert units == {"time": "ns", "values": "ADC", "flags": ""}
    for key, value in columns.items():
        np.testing.assert_array_equal(back[key], value)
        assert back[key].dtype == value.dtype


def test_appender_streams_blocks(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    blocks = [
        {"x": np.arange(n, dtype=np.float64), "w": np.ones((n, 4), np.int16)} for n in (3, 5, 1)
    ]
    with h5py.File(path, "w") as file:
        appender = h5io.TableAppender(file, "t", blocks[0], {"x": "mm", "w": "ADC"}, chunk_rows=2)
        for block in blocks[1:]:
            appender.append(block)
        assert appender.rows == 9
    with h5py.File(path, "r") as file:
        assert h5io.table_length(file, "t") == 9
        np.testing.assert_array_equal(
            h5io.read_table(file, "t", start=3, stop=8)["x"], np.arange(5)
        )
    with h5py.File(path, "a") as file:
        appender = h5io.TableAppender(file, "u", blocks[0], {"x": "mm", "w": "ADC"})
        with pytest.raises(ValueError, match=r"block columns \['x'\] differ"):
            appender.append({"x": np.zeros(2)})


def test_atomic_output_leaves_nothing_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "out.h5"
    path.write_bytes(b"old")

    def write_then_fail() -> None:
        with h5io.atomic_output(path) as tmp:
            tmp.write_bytes(b"partial")
            msg = "boom"
            raise RuntimeError(msg)

    with pytest.raises(RuntimeError, match="boom"):
        write_then_fail()
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]


def test_unequal_columns_and_missing_units_rejected(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "x.h5", "w") as file:
        with pytest.raises(ValueError, match="equal length"):
            h5io.create_table(file, "t", {"a": np.zeros(2), "b": np.zeros(3)}, {"a": "", "b": ""})
        with pytest.raises(ValueError, match=r"units missing for columns \['b'\]"):
            h5io.create_table(file, "t", {"a": np.zeros(2), "b": np.zeros(2)}, {"a": ""})


def test_open_input_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="does not exist"):
        h5io.open_input(tmp_path / "missing.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(DataFileError, match="not a readable HDF5 file"):
        h5io.open_input(bad)
    with h5py.File(tmp_path / "g.h5", "w") as file:
        file.create_group("plain")
        with pytest.raises(DataFileError, match="is not a table"):
            h5io.read_table(file, "plain")
        with pytest.raises(DataFileError, match="no table 'none'"):
            h5io.read_table(file, "none")
