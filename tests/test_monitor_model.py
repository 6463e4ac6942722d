"""The monitor's model follows a run file by file and ends where an offline pass over the
same files ends (exactly)."""

from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hepunits import MHz, mm, ns
from monitor_run import RUN, offline, write_species

from rfpmt.io.hdf5 import atomic_folder
from rfpmt.monitor import MonitorError, RunModel

EXTENT = 15 * mm
BINS = 60


def test_model_follows_five_files_and_ends_equal_to_offline(tmp_path: Path) -> None:
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    assert model.poll() == []
    filled = []
    for index in range(len(RUN)):
        write_species(tmp_path, index)
        (tmp_path / ".positions_pair_x.h5.123.abc.part").write_bytes(b"not yet")
        new = model.poll()
        stage, species, _ = RUN[index]
        assert sorted(p.name for p in new) == [
            f"hits_{stage}_{species}.h5",
            f"positions_{stage}_{species}.h5",
        ]
        assert model.poll() == []  # a file is read once
        filled.append(int(model.hitmap.sum()))
        assert len(model.snapshot()["phases"]["species"]) == index + 1
    assert all(a < b for a, b in itertools.pairwise(filled))

    expected = offline(tmp_path, EXTENT, BINS)
    snapshot = model.snapshot()
    assert snapshot["hitmap"]["counts"] == expected["hitmap"]
    assert snapshot["phases"]["species"] == expected["phases"]
    assert snapshot["flags"] == expected["flags"]
    assert snapshot["hits"] == 2 * 4000 * len(RUN)
    assert snapshot["rf_frequency_MHz"] == pytest.approx(500.0)
    json.dumps(snapshot)  # the page gets it as JSON

    # delta T modulo the period: circular means of the same rows
    period = 1 / (500 * MHz)
    means = {
        name: math.atan2(np.sin(2 * np.pi * v).sum(), np.cos(2 * np.pi * v).sum()) / (2 * np.pi)
        for name, v in expected["phase_values"].items()
    }
    delta = snapshot["delta_t_ns"]
    assert set(delta) == {"pair/pi-e", "triplet/p-eplus", "triplet/d-eplus"}
    wrapped = (means["pair/pi"] - means["pair/e"] + 0.5) % 1 - 0.5
    assert delta["pair/pi-e"]["value"] == pytest.approx(wrapped * period / ns, rel=1e-9)
    assert delta["pair/pi-e"]["value"] == pytest.approx(0.2 * period / ns, abs=0.01)
    # standard error of two means of 0.03-turn spreads over ~3800 rows each
    error = math.sqrt(2) * 0.03 / math.sqrt(3800) * period / ns
    assert delta["pair/pi-e"]["error"] == pytest.approx(error, rel=0.1)


def test_model_retries_a_file_not_readable_yet(tmp_path: Path) -> None:
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    partial = tmp_path / "positions_pair_e.h5"
    partial.write_bytes(b"\x89HDF half written")
    assert model.poll() == []
    partial.unlink()
    write_species(tmp_path, 3)
    assert {p.name for p in model.poll()} == {"positions_pair_e.h5", "hits_pair_e.h5"}


def test_model_reads_named_files(tmp_path: Path) -> None:
    write_species(tmp_path, 0)
    model = RunModel([tmp_path / "positions_triplet_eplus.h5"], extent=EXTENT, bins=BINS)
    assert [p.name for p in model.poll()] == ["positions_triplet_eplus.h5"]
    assert model.hits == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sources": []}, "sources=\\[\\] is empty"),
        ({"sources": ["missing.h5"]}, "source='missing.h5' is neither"),
        ({"sources": ["no/such/run"]}, "source='no/such/run' is neither a folder \\(one to come"),
        ({"bins": 2}, "bins=2 must be in \\[4, 1000\\]"),
        ({"extent": -1 * mm}, "extent=-1.0 mm must be > 0 mm"),
        ({"rf_frequency": 0.0}, "rf_frequency=0.0 MHz must be > 0 MHz"),
    ],
)
def test_model_refuses_bad_arguments(tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    arguments = {"sources": [tmp_path], **kwargs}
    with pytest.raises(MonitorError, match=match):
        RunModel(**arguments)


def test_model_follows_a_run_folder_through_its_temporary_and_its_rename(tmp_path: Path) -> None:
    """``rfpmt run --out OUT`` writes ``.OUT.<pid>.part`` and renames it at the end: the model
    waits for OUT, reads the newest live temporary while OUT is missing, and reads nothing
    twice after the rename."""
    out = tmp_path / "out"
    model = RunModel([out], extent=EXTENT, bins=BINS)
    assert model.poll() == []
    assert model.following == {out: None}
    assert model.snapshot()["following"] == {str(out): None}
    # not followed: a killed run's temporary (no such pid), a finished folder moved aside, and
    # an older temporary of a process that still runs (the test's parent)
    dead = tmp_path / f".out.{2**31 - 7}.part"
    aside = tmp_path / f".out.{os.getpid()}.old.part"
    older = tmp_path / f".out.{os.getppid()}.part"
    for folder in (dead, aside, older):
        folder.mkdir()
        write_species(folder, 4)
    os.utime(older, (1.0e9, 1.0e9))
    with atomic_folder(out) as part:
        assert model.poll() == []
        assert model.following == {out: part}
        for index in range(3):
            write_species(part, index)
            new = model.poll()
            assert {path.parent for path in new} == {part}
            assert len(new) == 2
        write_species(part, 3)  # left for after the rename
    assert not part.exists()
    new = model.poll()
    assert model.following == {out: out}
    stage, species, _ = RUN[3]
    assert sorted(p.name for p in new) == [
        f"hits_{stage}_{species}.h5",
        f"positions_{stage}_{species}.h5",
    ]
    assert {path.parent for path in new} == {out}
    assert model.poll() == []
    write_species(out, 4)
    assert len(model.poll()) == 2
    names = [path.name for path in model.read]
    assert len(names) == len(set(names)) == 10
    expected = offline(out, EXTENT, BINS)
    snapshot = model.snapshot()
    assert snapshot["hitmap"]["counts"] == expected["hitmap"]
    assert snapshot["phases"]["species"] == expected["phases"]
    assert snapshot["flags"] == expected["flags"]
    assert snapshot["hits"] == expected["hits"]


def test_model_reads_the_hit_files_of_rfpmt_process(tmp_path: Path) -> None:
    """``rfpmt process -o FOLDER`` names its hit files ``<stem>.hits.h5``."""
    write_species(tmp_path, 0)
    (tmp_path / "hits_triplet_eplus.h5").rename(tmp_path / "run7.hits.h5")
    (tmp_path / "notes.h5").write_bytes(b"not a run file")
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    assert sorted(p.name for p in model.poll()) == ["positions_triplet_eplus.h5", "run7.hits.h5"]
    assert model.hits == 2 * 4000
    assert RunModel([tmp_path / "run7.hits.h5"]).poll() == [tmp_path / "run7.hits.h5"]
