"""The monitor's model follows the real commands while they work: ``rfpmt run --out OUT``
(which writes ``.OUT.<pid>.part`` and renames it at its end) and ``rfpmt process -o FOLDER``
(one ``<stem>.hits.h5`` per input as each finishes). The model polls from hooks inside the
commands, after each file they write, so what it sees mid-run is deterministic."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hepunits import mm
from mcp_waveforms import write_mcp_run
from monitor_run import offline

from rfpmt.chain.files import process_file
from rfpmt.chain.records import write_table
from rfpmt.cli import main
from rfpmt.monitor import RunModel

EXTENT = 15 * mm
BINS = 60


def polled_after(
    function: Callable[..., Any], model: RunModel, seen: list[tuple[list[Path], bool]], out: Path
) -> Callable[..., Any]:
    """``function`` that then polls ``model``, noting the files read and whether ``out``
    existed."""

    def hooked(*args: Any, **kwargs: Any) -> Any:
        result = function(*args, **kwargs)
        seen.append((model.poll(), out.exists()))
        return result

    return hooked


def no_figures(*_: object) -> dict[str, Any]:
    """No figures: drawing them (3 s) is no part of what the monitor reads."""
    return {}


def test_model_follows_rfpmt_run_from_its_temporary_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tmp_path / "run.toml"
    config.write_text("[run]\nparticles = 20\nflat_field = 600\nseed = 5\n")
    out = tmp_path / "out"
    model = RunModel([out], extent=EXTENT, bins=BINS)
    seen: list[tuple[list[Path], bool]] = []
    # after each positions file: the hit files of the DSP are there before the first
    hooked = polled_after(write_table, model, seen, out)
    monkeypatch.setattr("rfpmt.chain.waveform_backend.write_table", hooked)
    monkeypatch.setattr("rfpmt.chain.pipeline.run_figures", no_figures)
    assert model.poll() == []
    assert main(["run", str(config), "--out", str(out), "--no-progress"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == f"writing {out}; follow it live: rfpmt monitor {out}"

    assert len(seen) == 5  # one positions file per species
    assert not any(existed for _, existed in seen)  # every poll ran before the rename
    # read in the run's temporary folder (atomic_folder's, named by this process)
    assert {path.parent for new, _ in seen for path in new} == {
        tmp_path / f".out.{os.getpid()}.part"
    }
    assert [len(new) for new, _ in seen] == [6, 1, 1, 1, 1]  # 5 hit files, then positions
    assert model.poll() == []  # the rename reads nothing again
    assert model.following == {out: out}
    names = sorted(path.name for path in model.read)
    assert names == sorted(
        path.name for pattern in ("positions_*.h5", "hits_*.h5") for path in out.glob(pattern)
    )
    assert len(names) == 10

    expected = offline(out, EXTENT, BINS)
    snapshot = model.snapshot()
    assert snapshot["hitmap"]["counts"] == expected["hitmap"]
    assert snapshot["phases"]["species"] == expected["phases"]
    assert snapshot["flags"] == expected["flags"]
    assert snapshot["hits"] == expected["hits"] > 0
    assert sum(map(sum, expected["phases"].values())) > 0


def test_model_follows_rfpmt_process_of_several_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    inputs = [tmp_path / f"run{index}.h5" for index in range(3)]
    for seed, path in enumerate(inputs):
        write_mcp_run(path, seed)
    out = tmp_path / "hits"
    model = RunModel([out], extent=EXTENT, bins=BINS)
    assert model.poll() == []
    assert model.following == {out: None}  # waited for: rfpmt process makes it
    seen: list[tuple[list[Path], bool]] = []
    monkeypatch.setattr(
        "rfpmt.chain.files.process_file", polled_after(process_file, model, seen, out)
    )
    arguments = ["process", *map(str, inputs), "-o", str(out), "--no-progress", "--json"]
    assert main(arguments) == 0
    # each hit file is read as soon as it is written, once
    assert [[path.name for path in new] for new, _ in seen] == [
        [f"run{index}.hits.h5"] for index in range(3)
    ]
    assert model.poll() == []
    expected = offline(out, EXTENT, BINS)
    snapshot = model.snapshot()
    assert snapshot["hits"] == expected["hits"] > 0
    assert snapshot["flags"] == expected["flags"]
    assert snapshot["phases"]["species"] == {}
