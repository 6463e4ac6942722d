"""The monitor's model follows a run file by file and ends where an offline pass over the
same files ends (exactly)."""

from __future__ import annotations

import html
import itertools
import json
import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hepunits import MHz, mm, ps
from monitor_run import CONFIG, RUN, offline, write_species

from rfpmt.dsp.flags import PILEUP, SATURATED
from rfpmt.io.hdf5 import atomic_folder, create_output, create_table, write_provenance
from rfpmt.monitor import MonitorError, RunModel
from rfpmt.monitor.model import SpeciesPhases
from rfpmt.monitor.view import status_html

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
    delta = snapshot["delta_t_ps"]
    assert set(delta) == {"pair/pi-e", "triplet/p-eplus", "triplet/d-eplus"}
    wrapped = (means["pair/pi"] - means["pair/e"] + 0.5) % 1 - 0.5
    assert delta["pair/pi-e"]["value"] == pytest.approx(wrapped * period / ps, rel=1e-9)
    assert delta["pair/pi-e"]["value"] == pytest.approx(0.2 * period / ps, abs=10.0)
    # standard error of two means of 0.03-turn spreads over ~3800 rows each
    error = math.sqrt(2) * 0.03 / math.sqrt(3800) * period / ps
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


def test_a_rerun_with_force_is_followed_and_replaces_the_old_run(tmp_path: Path) -> None:
    """``rfpmt run --force --out OUT`` over a finished OUT: its live temporary is read, not
    the old OUT; the old run's state is cleared (a rerun replaces it), and after the rename
    nothing is read twice: the final state is that of the new OUT alone."""
    out = tmp_path / "out"
    with atomic_folder(out) as part:
        for index in (0, 1, 4):
            write_species(part, index)
    model = RunModel([out], extent=EXTENT, bins=BINS)
    assert len(model.poll()) == 6
    assert model.runs == 1
    with atomic_folder(out) as part:  # the rerun, replacing out at its end
        assert model.poll() == []
        assert model.following == {out: part}
        assert model.runs == 2
        assert model.hits == 0
        assert model.hitmap.sum() == 0
        assert model.phases == {}
        assert model.read == []
        write_species(part, 0, rows=1000)  # other rows than the old run's, same names
        new = model.poll()
        assert sorted(p.name for p in new) == [
            "hits_triplet_eplus.h5",
            "positions_triplet_eplus.h5",
        ]
        assert {path.parent for path in new} == {part}
        late = RunModel([out], extent=EXTENT, bins=BINS)  # started during the rerun
        assert {path.parent for path in late.poll()} == {part}
        write_species(part, 3)  # left for after the rename
    new = model.poll()
    assert model.following == {out: out}
    assert model.runs == 2
    assert sorted(p.name for p in new) == ["hits_pair_e.h5", "positions_pair_e.h5"]
    assert model.poll() == []
    expected = offline(out, EXTENT, BINS)
    snapshot = model.snapshot()
    assert snapshot["hitmap"]["counts"] == expected["hitmap"]
    assert snapshot["phases"]["species"] == expected["phases"]
    assert set(expected["phases"]) == {"triplet/eplus", "pair/e"}
    assert snapshot["flags"] == expected["flags"]
    assert snapshot["hits"] == expected["hits"] == 2 * 1000 + 2 * 4000


def test_the_page_redraws_a_skipped_file_refused_for_another_reason(tmp_path: Path) -> None:
    """A skipped file written again and refused again, for another reason: as many files
    skipped as before, and the page shows the new reason (it redrew on the count only)."""
    from rfpmt.monitor.view import RunView

    phases = {"x": np.zeros(3), "y": np.zeros(3), "phase": np.full(3, 0.5)}
    path = tmp_path / "positions_triplet_d.h5"
    _table(path, "positions", phases | {"valid": np.ones(3, bool)}, "{not json")
    view = RunView(RunModel([tmp_path], extent=EXTENT, bins=BINS))
    view.update()
    assert "config_json is not JSON" in html.unescape(view.status.text)
    _table(path, "positions", phases | {"valid": np.ones(3, bool)}, "[1, 2]")
    view.update()
    text = html.unescape(view.status.text)
    assert "config_json is a JSON list, not an object" in text
    assert "config_json is not JSON" not in text


def test_model_reads_the_hit_files_of_rfpmt_process(tmp_path: Path) -> None:
    """``rfpmt process -o FOLDER`` names its hit files ``<stem>.hits.h5``."""
    write_species(tmp_path, 0)
    (tmp_path / "hits_triplet_eplus.h5").rename(tmp_path / "run7.hits.h5")
    (tmp_path / "notes.h5").write_bytes(b"not a run file")
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    assert sorted(p.name for p in model.poll()) == ["positions_triplet_eplus.h5", "run7.hits.h5"]
    assert model.hits == 2 * 4000
    assert RunModel([tmp_path / "run7.hits.h5"]).poll() == [tmp_path / "run7.hits.h5"]


@pytest.mark.parametrize(
    "case", ["broad: 0.2-turn Gaussian", "background: 0.03-turn Gaussian, 30 % uniform"]
)
def test_the_mean_phase_error_is_the_scatter_of_the_means(case: str) -> None:
    """Over 2000 runs of 400 phases (filled in two files), the mean standard error equals
    the observed scatter of the circular means. The sample standard deviation of 2000
    nearly Gaussian means is uncertain by 1/sqrt(2 * 1999) = 1.6 %: 4 sigma is 6.3 %. The
    wrapped-normal error (spread/sqrt n) is 0.83 and 1.40 of the scatter here (17 % low,
    40 % high: the cases of docs/monitor.md)."""
    rng = np.random.default_rng(28)
    repeats, rows, centre = 2000, 400, 0.3
    offsets, errors = np.empty(repeats), np.empty(repeats)
    for repeat in range(repeats):
        if case.startswith("broad"):
            phase = rng.normal(centre, 0.2, rows)
        else:
            uniform = rng.random(rows) < 0.3
            phase = np.where(uniform, rng.uniform(0, 1, rows), rng.normal(centre, 0.03, rows))
        species = SpeciesPhases()
        species.fill(np.mod(phase[: rows // 2], 1.0))
        species.fill(np.mod(phase[rows // 2 :], 1.0))
        mean, errors[repeat] = species.mean()
        offsets[repeat] = (mean - centre + 0.5) % 1.0 - 0.5
    ratio = float(np.mean(errors) / np.std(offsets, ddof=1))
    assert ratio == pytest.approx(1.0, abs=4 / math.sqrt(2 * (repeats - 1))), ratio


def _table(path: Path, kind: str, columns: dict[str, Any], config_json: str | None) -> None:
    """A run file with the given columns and ``config_json`` (None: no provenance)."""
    with create_output(path) as file:
        if config_json is not None:
            write_provenance(file, None, 0)
            file.attrs["config_json"] = config_json
        create_table(file, kind, columns, dict.fromkeys(columns, ""))


def test_a_malformed_file_is_skipped_once_and_the_others_are_read(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A hit file without ``flags`` and a positions file whose ``config_json`` is not JSON:
    each warned about once, listed as skipped, not read again until it changes; the files
    around them and those that come later are read."""
    write_species(tmp_path, 0)
    _table(tmp_path / "hits_triplet_p.h5", "hits", {"time": np.arange(5.0)}, None)
    phases = {"x": np.zeros(3), "y": np.zeros(3), "phase": np.full(3, 0.5)}
    _table(
        tmp_path / "positions_triplet_d.h5",
        "positions",
        phases | {"valid": np.ones(3, bool)},
        "{not json",
    )
    _table(tmp_path / "positions_triplet_p.h5", "positions", phases, json.dumps(CONFIG))
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    with caplog.at_level(logging.WARNING, logger="rfpmt.monitor.model"):
        assert sorted(p.name for p in model.poll()) == [
            "hits_triplet_eplus.h5",
            "positions_triplet_eplus.h5",
        ]
        assert model.poll() == []
    warned = sorted(record.getMessage() for record in caplog.records)
    assert len(warned) == 3
    skipped = model.snapshot()["skipped"]
    assert sorted(skipped) == [
        "hits_triplet_p.h5",
        "positions_triplet_d.h5",
        "positions_triplet_p.h5",
    ]
    assert "hits table has no column 'flags'" in skipped["hits_triplet_p.h5"]
    assert "config_json is not JSON" in skipped["positions_triplet_d.h5"]
    assert "positions table has no column 'valid'" in skipped["positions_triplet_p.h5"]
    assert all(str(tmp_path) in reason for reason in skipped.values())
    assert "<b>skipped hits_triplet_p.h5</b>" in status_html(model.snapshot())
    assert model.hits == 2 * 4000  # nothing of the refused hit file was added
    write_species(tmp_path, 3)  # later files are still read
    assert len(model.poll()) == 2
    # written again, still refused: looked at again, listed once with the new reason
    d = {**phases, "valid": np.ones(3, bool)}
    _table(tmp_path / "positions_triplet_d.h5", "positions", d, "[1, 2]")
    assert model.poll() == []
    reason = model.snapshot()["skipped"]["positions_triplet_d.h5"]
    assert reason.endswith("config_json is a JSON list, not an object")
    assert len(model.skipped) == 3
    # the hit file mended (a new write, atomically): read, no longer listed
    _table(
        tmp_path / "hits_triplet_p.h5",
        "hits",
        {"time": np.arange(5.0), "flags": np.zeros(5, np.uint32)},
        None,
    )
    assert [p.name for p in model.poll()] == ["hits_triplet_p.h5"]
    assert "hits_triplet_p.h5" not in model.snapshot()["skipped"]
    assert len(caplog.records) == 3


def test_a_species_without_valid_rows_is_not_the_reference(tmp_path: Path) -> None:
    """e+ first in the configuration but without a valid row: the stage's ΔT are to p, the
    first species that has a mean phase; e+'s own is NaN."""
    for species, phase, valid in (("eplus", 0.1, False), ("p", 0.2, True), ("d", 0.5, True)):
        columns = {"x": np.zeros(50), "y": np.zeros(50), "phase": np.full(50, phase)}
        columns["valid"] = np.full(50, valid)
        _table(
            tmp_path / f"positions_triplet_{species}.h5", "positions", columns, json.dumps(CONFIG)
        )
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    model.poll()
    delta = model.delta_t()
    assert set(delta) == {"triplet/eplus-p", "triplet/d-p"}
    period = 1 / (500 * MHz)
    assert delta["triplet/d-p"]["value"] == pytest.approx(0.3 * period / ps, rel=1e-9)
    assert math.isnan(delta["triplet/eplus-p"]["value"])


def test_hit_and_flag_rates_are_per_second_of_run_time(tmp_path: Path) -> None:
    """Two hit files spanning 2 ms and 1 ms of run time: 6002 hits over 3 ms; 1000 of them
    pile-up, 1 saturated. A third file of one pile-up hit has no span: counted, but not in
    the rates (it made them 6003 / 3 ms before)."""
    flags = np.zeros(5001, np.uint32)
    flags[:1000] = PILEUP
    flags[-1] = SATURATED | PILEUP
    _table(
        tmp_path / "a.hits.h5",
        "hits",
        {"time": np.linspace(0.0, 2.0e6, 5001), "flags": flags},
        None,
    )
    times = np.linspace(5.0e6, 6.0e6, 1001)
    _table(
        tmp_path / "b.hits.h5", "hits", {"time": times, "flags": np.zeros(1001, np.uint32)}, None
    )
    _table(
        tmp_path / "c.hits.h5",
        "hits",
        {"time": np.array([9.0e6]), "flags": np.array([PILEUP], np.uint32)},
        None,
    )
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    model.poll()
    snapshot = model.snapshot()
    assert snapshot["hits"] == 6003
    assert snapshot["flags"]["pileup"] == 1002
    assert snapshot["hit_rate_per_s"] == pytest.approx(6002 / 3.0e-3, rel=1e-12)
    rates = snapshot["flag_rates_per_s"]
    assert rates["pileup"] == pytest.approx(1001 / 3.0e-3, rel=1e-12)
    assert rates["saturated"] == pytest.approx(1 / 3.0e-3, rel=1e-12)
    assert rates["no_pulse"] == 0.0
    assert "pileup 1002 (3.337e+05/s)" in status_html(snapshot)


@pytest.mark.parametrize(
    ("config_json", "status"),
    [
        (None, "no estimate: no run configuration (config_json) read"),
        (
            json.dumps({"nonsense": 1}),
            "no estimate: the configuration of positions_pair_e.h5: unknown key 'run.nonsense'",
        ),
        (
            json.dumps({"triplet": 5}),
            "no estimate: the configuration of positions_pair_e.h5: triplet=5 must be a table",
        ),
    ],
    ids=["no-config_json", "refused-key", "section-not-a-mapping"],
)
def test_without_a_usable_configuration_the_estimate_says_why(
    tmp_path: Path, config_json: str | None, status: str
) -> None:
    """The rows are read all the same; the estimate is empty and its status says why."""
    columns = {"x": np.zeros(5), "y": np.zeros(5), "phase": np.full(5, 0.25)}
    columns["valid"] = np.ones(5, bool)
    _table(tmp_path / "positions_pair_e.h5", "positions", columns, config_json)
    model = RunModel([tmp_path], extent=EXTENT, bins=BINS)
    assert len(model.poll()) == 1
    snapshot = model.snapshot()
    assert snapshot["estimate"] == {}
    assert snapshot["estimate_status"].startswith(status)
    assert sum(snapshot["phases"]["species"]["pair/e"]) == 5
    assert html.escape(snapshot["estimate_status"]) in status_html(snapshot)
