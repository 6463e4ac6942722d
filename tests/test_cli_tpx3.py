"""``rfpmt tpx3 decode`` and ``rfpmt tpx3 cluster`` on real and simulated files."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from rfpmt.cli import main
from rfpmt.firmware_models import tpx3
from rfpmt.io import hdf5
from rfpmt.io.tpx3_files import write_tpx3
from rfpmt.readout import pixel_asic as pa


def test_decode_real_file_to_hdf5(
    tpx3_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tpx3_dir / "greg_220ms_TDC_GDC_enabled_20230214_3.tpx3"
    out = tmp_path / "hits.h5"
    assert main(["tpx3", "decode", str(source), "-o", str(out), "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["hits"], summary["tdc"], summary["gtime"]) == (365, 13291, 1712)
    with h5py.File(out, "r") as file:
        hits = hdf5.read_table(file, "hits")
        assert hdf5.table_units(file, "hits")["time"] == "ns"
        assert file.attrs["source_file"] == source.name
        assert "config_hash" in file.attrs
    reference = tpx3.decode_file(source)
    for name in ("col", "row", "toa", "tot", "ftoa", "spidr", "time"):
        np.testing.assert_array_equal(hits[name], reference[name])
    # and clustering from the HDF5 file gives the same clusters as from the raw file
    from_h5, from_raw = tmp_path / "c1.h5", tmp_path / "c2.h5"
    assert main(["tpx3", "cluster", str(out), "-o", str(from_h5), "--no-progress"]) == 0
    assert main(["tpx3", "cluster", str(source), "-o", str(from_raw), "--no-progress"]) == 0
    with h5py.File(from_h5, "r") as a, h5py.File(from_raw, "r") as b:
        ca, cb = hdf5.read_table(a, "clusters"), hdf5.read_table(b, "clusters")
    np.testing.assert_array_equal(ca["x"], cb["x"])
    assert np.sum(ca["n_hits"]) == 365


def test_cluster_simulated_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(4)
    n = 200
    angle = rng.uniform(0, 2 * np.pi, n)
    t = np.sort(rng.uniform(1e3, 1e6, n))
    out = pa.simulate(10 * np.cos(angle), 10 * np.sin(angle), t, np.full(n, 1e5), rng=4)
    raw = write_tpx3(tmp_path / "sim.tpx3", out)
    result = tmp_path / "clusters.h5"
    code = main(["tpx3", "cluster", str(raw), "-o", str(result), "--window", "300 ns", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert abs(summary["clusters"] - n) <= 5  # a few pairs merge or split
    with h5py.File(result, "r") as file:
        clusters = hdf5.read_table(file, "clusters")
        assert "time_walk" in file
    radius = np.hypot(clusters["x"], clusters["y"])
    assert np.median(np.abs(radius - 10.0)) < 0.05  # mm


def test_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "none.tpx3"
    assert main(["tpx3", "decode", str(missing), "-o", str(tmp_path / "o.h5")]) == 1
    assert "does not exist" in capsys.readouterr().err
    corrupt = tmp_path / "bad.tpx3"
    pixel = tpx3.encode_hits(1, 2, 3, 4, 5, 6).tobytes()
    corrupt.write_bytes(b"TPX3\x00\x00\x10\x00" + pixel + pixel[:4])
    assert main(["tpx3", "decode", str(corrupt), "-o", str(tmp_path / "o.h5")]) == 1
    assert "truncated at byte offset 16" in capsys.readouterr().err
    assert not (tmp_path / "o.h5").exists()
