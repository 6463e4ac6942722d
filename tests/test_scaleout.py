"""Tests of the file scale-out: serial and Dask give the same results, bad files are reported."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from rfpmt.chain.files import process_file
from rfpmt.chain.scaleout import map_files
from rfpmt.chain.waveform_run import simulate_run
from rfpmt.core.errors import ConfigError
from rfpmt.io.hdf5 import open_input, read_table
from rfpmt.readout.waveform_sim import WaveformSimConfig


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three small waveform files and one corrupted file (in the middle of the batch)."""
    folder = tmp_path_factory.mktemp("batch")
    config = WaveformSimConfig(n_samples=256)
    paths = []
    for seed in (1, 2, 3):
        path = folder / f"wf{seed}.h5"
        simulate_run(path, config, 40, seed)
        paths.append(path)
    bad = folder / "corrupt.h5"
    bad.write_bytes(paths[0].read_bytes()[:3000])  # truncated copy
    paths.insert(1, bad)
    return paths


def _hits(path: Path) -> dict[str, np.ndarray]:
    with open_input(path) as file:
        return read_table(file, "hits")


def test_serial_reports_corrupt_file_and_completes_the_others(
    batch: list[Path], tmp_path: Path
) -> None:
    outs = [tmp_path / f"hits_{p.name}" for p in batch]
    results = map_files(process_file, batch, outs)
    assert [r.ok for r in results] == [True, False, True, True]
    assert "corrupt.h5" in str(results[1].in_path)
    assert results[1].error is not None
    assert not outs[1].exists()  # no partial output
    for result, out in zip(results, outs, strict=True):
        if result.ok:
            assert result.result["n_waveforms"] == 80  # 40 records x 2 channels
            assert h5py.is_hdf5(out)


def test_dask_results_identical_to_serial(batch: list[Path], tmp_path: Path) -> None:
    serial = [tmp_path / "serial" / f"{p.stem}.h5" for p in batch]
    dask = [tmp_path / "dask" / f"{p.stem}.h5" for p in batch]
    for folder in ("serial", "dask"):
        (tmp_path / folder).mkdir()
    first = map_files(process_file, batch, serial)
    second = map_files(process_file, batch, dask, workers=2)
    assert [r.ok for r in first] == [r.ok for r in second] == [True, False, True, True]
    assert first[1].error == second[1].error
    for a, b, result in zip(serial, dask, first, strict=True):
        if result.ok:
            hits_a, hits_b = _hits(a), _hits(b)
            assert hits_a.keys() == hits_b.keys()
            for key in hits_a:
                np.testing.assert_array_equal(hits_a[key], hits_b[key])


def test_bad_arguments(batch: list[Path]) -> None:
    with pytest.raises(ConfigError, match="in_paths has 4 files but out_paths 1"):
        map_files(process_file, batch, batch[:1])
    with pytest.raises(ConfigError, match="workers=0 must be >= 1"):
        map_files(process_file, batch, batch, workers=0)
    with pytest.raises(ConfigError, match="not both"):
        map_files(process_file, batch, batch, workers=1, scheduler="tcp://127.0.0.1:1")
