"""HDF5 tables, provenance and atomic writes."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

import rfpmt
from rfpmt.core.errors import DataFileError
from rfpmt.core.validation import OutputExistsError
from rfpmt.io import hdf5


def test_table_round_trip_with_attributes(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    columns = {
        "time": rng.normal(size=50),
        "values": rng.integers(-2000, 2000, size=(50, 16)).astype(np.int16),
        "flags": np.arange(50, dtype=np.uint16),
    }
    path = tmp_path / "t.h5"
    with hdf5.atomic_output(path) as tmp, h5py.File(tmp, "w") as file:
        hdf5.write_provenance(file, {"a": 1}, seed=7)
        hdf5.create_table(file, "hits", columns, {"time": "ns", "values": "ADC", "flags": ""})
    with h5py.File(path, "r") as file:
        back = hdf5.read_table(file, "hits")
        units = hdf5.table_units(file, "hits")
        assert file["hits"].attrs["datatype"] == "table{flags,time,values}"
        assert file["hits/values"].attrs["datatype"] == "array_of_equalsized_arrays<1,1>{real}"
        assert file["hits/time"].attrs["datatype"] == "array<1>{real}"
        assert file.attrs["rfpmt_version"] == rfpmt.__version__
        assert file.attrs["seed"] == 7
        assert json.loads(file.attrs["config_json"]) == {"a": 1}
        assert file.attrs["config_hash"] == hdf5.config_hash({"a": 1})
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
        appender = hdf5.TableAppender(file, "t", blocks[0], {"x": "mm", "w": "ADC"}, chunk_rows=2)
        for block in blocks[1:]:
            appender.append(block)
        assert appender.rows == 9
    with h5py.File(path, "r") as file:
        assert hdf5.table_length(file, "t") == 9
        np.testing.assert_array_equal(
            hdf5.read_table(file, "t", start=3, stop=8)["x"], np.arange(5)
        )
    with h5py.File(path, "a") as file:
        appender = hdf5.TableAppender(file, "u", blocks[0], {"x": "mm", "w": "ADC"})
        with pytest.raises(ValueError, match=r"block columns \['x'\] differ"):
            appender.append({"x": np.zeros(2)})


def test_atomic_output_leaves_nothing_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "out.h5"
    path.write_bytes(b"old")

    def write_then_fail() -> None:
        with hdf5.atomic_output(path) as tmp:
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
            hdf5.create_table(file, "t", {"a": np.zeros(2), "b": np.zeros(3)}, {"a": "", "b": ""})
        with pytest.raises(ValueError, match=r"units missing for columns \['b'\]"):
            hdf5.create_table(file, "t", {"a": np.zeros(2), "b": np.zeros(2)}, {"a": ""})


def test_open_input_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="does not exist"):
        hdf5.open_input(tmp_path / "missing.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(DataFileError, match="not a readable HDF5 file"):
        hdf5.open_input(bad)
    with h5py.File(tmp_path / "g.h5", "w") as file:
        file.create_group("plain")
        with pytest.raises(DataFileError, match="is not a table"):
            hdf5.read_table(file, "plain")
        with pytest.raises(DataFileError, match="no table 'none'"):
            hdf5.read_table(file, "none")


def test_atomic_folder_appears_only_when_complete(tmp_path: Path) -> None:
    out = tmp_path / "run"

    def half_a_run() -> None:
        with hdf5.atomic_folder(out) as folder:
            (folder / "tof.png").write_bytes(b"half of a run")
            raise RuntimeError

    with pytest.raises(RuntimeError):
        half_a_run()
    assert list(tmp_path.iterdir()) == []  # neither the run nor its temporary folder
    out.mkdir()
    (out / "old.h5").write_bytes(b"the previous run")
    with hdf5.atomic_folder(out) as folder:
        (folder / "summary.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_folder_keeps_the_old_run_if_the_new_cannot_replace_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("the previous run")
    rename = Path.rename

    def failing(self: Path, target: Any) -> Path:
        if self.name.endswith(".part") and not self.name.endswith(".old.part"):
            raise OSError(28, "No space left on device")  # the new folder cannot move in
        return rename(self, target)

    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError, match="No space"), hdf5.atomic_folder(out) as folder:
        (folder / "summary.json").write_text("the new run")
    assert (out / "summary.json").read_text() == "the previous run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_create_output_refuses_an_input_and_keeps_it(tmp_path: Path) -> None:
    source = tmp_path / "in.h5"
    with hdf5.create_output(source) as file:
        hdf5.create_table(file, "t", {"x": np.arange(3)}, {"x": ""})
    before = source.read_bytes()

    def reopen(**options: Any) -> None:
        with hdf5.create_output(source, **options):
            pass

    with pytest.raises(OutputExistsError, match="would overwrite the input"):
        reopen(inputs=[tmp_path / "." / "in.h5"])
    with pytest.raises(OutputExistsError, match="exists; give --force"):
        reopen(overwrite=False)
    assert source.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.h5"]


def test_temporaries_of_a_killed_run(tmp_path: Path) -> None:
    import subprocess
    import sys

    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    stale = tmp_path / f".out.h5.{gone}.k3j2.part"
    stale.write_bytes(b"")
    (tmp_path / ".other.h5.1.x.part").write_bytes(b"")  # another output's
    assert hdf5.temporaries_of(tmp_path / "out.h5") == [stale]
    hdf5.check_output(tmp_path / "out.h5", force=True)
    assert not stale.exists()


def test_live_temporaries_of_a_folder_being_written(tmp_path: Path) -> None:
    """Only ``.<name>.<pid>.part`` of a running process: not a killed run's, not a folder
    moved aside (``.old.part``), not a file's ``.<pid>.<random>.part``, not another
    folder's."""
    import subprocess
    import sys

    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    out = tmp_path / "out"
    assert hdf5.live_temporaries_of(tmp_path / "no" / "out") == []
    with hdf5.atomic_folder(out) as part:
        older = tmp_path / f".out.{os.getppid()}.part"
        for other in (
            older,
            tmp_path / f".out.{gone}.part",
            tmp_path / f".out.{os.getpid()}.old.part",
            tmp_path / f".out.{os.getpid()}.k3j2.part",
            tmp_path / f".out.x.{os.getpid()}.part",
        ):
            other.mkdir()
        assert hdf5.live_temporaries_of(out) == sorted([part, older])
        assert tmp_path / f".out.{gone}.part" in hdf5.temporaries_of(out)
    assert hdf5.live_temporaries_of(out) == [older]
