"""``rfpmt process`` on several files: serial and Dask give the same hits; a bad file is reported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcp_waveforms import write_mcp_run

from rfpmt.cli import main
from rfpmt.io import hdf5


@pytest.fixture
def batch(tmp_path: Path) -> list[Path]:
    paths = [tmp_path / f"run{i}.h5" for i in range(3)]
    for seed, path in enumerate(paths):
        write_mcp_run(path, seed)
    return paths


def _hits(path: Path) -> dict[str, np.ndarray]:  # type: ignore[type-arg]
    with hdf5.open_input(path) as file:
        return hdf5.read_table(file, "hits")


def test_serial_batch_equals_single_file_runs(
    batch: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["process", *map(str, batch), "-o", str(out), "--json", "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["failed"] == 0
    for path, entry in zip(batch, report["files"], strict=True):
        single = tmp_path / f"{path.stem}.single.h5"
        assert main(["process", str(path), "-o", str(single), "--no-progress"]) == 0
        expected, got = _hits(single), _hits(Path(entry["output"]))
        assert entry["n_hits"] == expected["time"].size > 0
        for key, column in expected.items():
            np.testing.assert_array_equal(got[key], column)


def test_dask_batch_equals_serial_and_reports_a_corrupt_file(
    batch: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(batch[0].read_bytes()[:2000])  # truncated HDF5
    inputs = [str(batch[0]), str(corrupt), str(batch[1])]
    serial, parallel = tmp_path / "serial", tmp_path / "dask"
    assert main(["process", *inputs, "-o", str(serial), "--json", "--no-progress"]) == 1
    serial_report = json.loads(capsys.readouterr().out)
    status = main(
        ["process", *inputs, "-o", str(parallel), "--workers", "2", "--json", "--no-progress"]
    )
    assert status == 1
    dask_report = json.loads(capsys.readouterr().out)
    for report in (serial_report, dask_report):
        assert report["failed"] == 1
        assert [f["ok"] for f in report["files"]] == [True, False, True]
        assert "corrupt.h5" in report["files"][1]["input"]
        assert report["files"][1]["error"]
    assert not (parallel / "corrupt.hits.h5").exists()
    for name in ("run0.hits.h5", "run1.hits.h5"):
        expected, got = _hits(serial / name), _hits(parallel / name)
        for key, column in expected.items():
            np.testing.assert_array_equal(got[key], column)


def test_inputs_with_the_same_stem_are_refused(
    batch: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "elsewhere"
    other.mkdir()
    twin = other / batch[0].name
    twin.write_bytes(batch[0].read_bytes())
    status = main(["process", str(batch[0]), str(twin), "-o", str(tmp_path / "out")])
    assert status == 2
    assert "would all write" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
