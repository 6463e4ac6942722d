"""The monitor's model follows a run file by file and ends where an offline pass over the
same files ends (exactly)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hepunits import MHz, mm, ns
from monitor_run import RUN, write_species

from rfpmt.dsp.flags import count_flags
from rfpmt.io.hdf5 import open_input, read_table
from rfpmt.monitor import MonitorError, RunModel
from rfpmt.monitor.model import PHASE_BINS

EXTENT = 15 * mm
BINS = 60


def offline(folder: Path) -> dict[str, Any]:
    """Histograms and counts of the whole folder in one pass, with numpy."""
    xs, ys, phases, flags = [], [], {}, []
    for path in sorted(folder.glob("positions_*.h5")):
        with open_input(path) as file:
            table = read_table(file, "positions")
        valid = table["valid"]
        xs.append(table["x"][valid])
        ys.append(table["y"][valid])
        phases[path.stem.removeprefix("positions_").replace("_", "/", 1)] = table["phase"][valid]
    for path in sorted(folder.glob("hits_*.h5")):
        with open_input(path) as file:
            flags.append(read_table(file, "hits")["flags"])
    edges = np.linspace(-EXTENT / mm, EXTENT / mm, BINS + 1)
    hitmap, _, _ = np.histogram2d(np.concatenate(xs), np.concatenate(ys), bins=(edges, edges))
    return {
        "hitmap": hitmap.T.astype(int).tolist(),
        "phases": {
            name: np.histogram(values, bins=PHASE_BINS, range=(0.0, 1.0))[0].tolist()
            for name, values in sorted(phases.items())
        },
        "flags": count_flags(np.concatenate(flags)),
        "phase_values": phases,
    }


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

    expected = offline(tmp_path)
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
        ({"sources": ["missing.txt"]}, "source='missing.txt' is neither"),
        ({"bins": 2}, "bins=2 must be in \\[4, 1000\\]"),
        ({"extent": -1 * mm}, "extent=-1.0 mm must be > 0 mm"),
        ({"rf_frequency": 0.0}, "rf_frequency=0.0 MHz must be > 0 MHz"),
    ],
)
def test_model_refuses_bad_arguments(tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    arguments = {"sources": [tmp_path], **kwargs}
    with pytest.raises(MonitorError, match=match):
        RunModel(**arguments)
