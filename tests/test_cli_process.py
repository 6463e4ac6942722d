"""``rfpmt process``: waveform file to hit file from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import pytest
from mcp_waveforms import write_mcp_run

from rfpmt.cli import main


@pytest.fixture
def run_file(tmp_path: Path) -> Path:
    path = tmp_path / "run.h5"
    write_mcp_run(path, 8, n=120)
    return path


def test_process_json_summary(
    run_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "hits.h5"
    assert main(["process", str(run_file), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_waveforms"] == 120
    assert summary["n_hits"] == 120
    assert summary["flags"]["pileup"] == 0
    with h5py.File(out) as f:
        assert f["hits/time"].shape == (120,)


def test_process_table_and_config(
    run_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "chain.toml"
    config.write_text('[timing]\nmethod = "leading_edge"\n')
    out = tmp_path / "hits.h5"
    status = main(
        ["process", str(run_file), "-o", str(out), "--config", str(config), "--no-progress"]
    )
    text = capsys.readouterr().out
    assert status == 0
    assert "120 hits" in text
    assert "pileup" in text
    assert "M samples/s" in text


def test_process_errors(run_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "chain.toml"
    config.write_text("[hits]\narm = -1.0\n")
    out = tmp_path / "hits.h5"
    assert main(["process", str(run_file), "-o", str(out), "--config", str(config)]) == 2
    assert "hits.arm" in capsys.readouterr().err
    assert main(["process", str(tmp_path / "none.h5"), "-o", str(out)]) == 1  # a file: runtime
    assert "none.h5" in capsys.readouterr().err
    assert not out.exists()
