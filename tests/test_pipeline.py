"""Tests of the end-to-end chain (reduced statistics) and its stage functions."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hepunits import MeV
from small_run import SMALL

from rfpmt.calib.particles import mass
from rfpmt.calib.planning import pair_jacobian
from rfpmt.chain.estimate import estimate_stage
from rfpmt.chain.photons import STAGE_RADIATORS, photoelectrons, simulate_particles
from rfpmt.io.hdf5 import open_input, read_table, table_length
from rfpmt.readout.phototube import Phototube
from rfpmt.readout.radiator import photon_yield, radiator_delay


def test_outputs_of_every_stage(small_chain: tuple[Path, dict[str, Any]]) -> None:
    out, summary = small_chain
    for kind in ("waveforms", "hits", "positions"):
        for name in ("triplet_eplus", "triplet_p", "triplet_d", "pair_e", "pair_pi"):
            assert (out / f"{kind}_{name}.h5").is_file()
    assert (out / "results.h5").is_file()
    for figure in ("hitmap", "phases", "tof", "dt_p", "residuals"):
        assert (out / f"{figure}.png").read_bytes()[:4] == b"\x89PNG"
    with open_input(out / "positions_pair_pi.h5") as file:
        assert "provenance" in json.dumps(dict(file.attrs), default=str) or file.attrs
        positions = read_table(file, "positions")
    assert positions["phase"].size == summary["species"]["pair/pi"]["particles_with_light"]
    for key in ("chain_triplet", "chain_pair"):
        entry = summary[key]
        assert set(entry["systematics"]) >= {
            k + ("_mm" if key == "chain_triplet" else "_MeV")
            for k in ("radiator_model", "phase_drift", "charge_division")
        }
    # the triplet's path and its closure-based error are what the pair used; the rest of the
    # path's error is the pair's path_systematics
    triplet, pair = summary["chain_triplet"], summary["chain_pair"]
    assert pair["length_assumed_mm"] == triplet["length_mm"]
    assert pair["length_error_mm"] == pytest.approx(triplet["length_error_closure_mm"])
    rest = (triplet["length_error_mm"] ** 2 - triplet["length_error_closure_mm"] ** 2) ** 0.5
    ratio = pair["systematics"]["path_systematics_MeV"] / pair["p_error_length_MeV"]
    assert ratio == pytest.approx(rest / pair["length_error_mm"], rel=1e-3)  # linear in L


def test_every_table_of_the_run_is_read_by_lgdo(small_chain: tuple[Path, dict[str, Any]]) -> None:
    """results.h5 (string columns), the waveform files (a WaveformTable), hits and positions:
    legend-pydataobj reads every table the run wrote, with the rows rfpmt reads."""
    import lh5
    from lgdo import types

    out, _ = small_chain
    files = sorted(out.glob("*.h5"))
    assert out / "results.h5" in files
    for path in files:
        with open_input(path) as file:
            tables = [name for name in file if isinstance(file[name], h5py.Group)]
            rows = {name: table_length(file, name) for name in tables}
        assert tables, path
        for name in tables:
            table = lh5.read(name, str(path))
            assert isinstance(table, types.Table), (path, name)
            assert len(table) == rows[name], (path, name)
        if path.name.startswith("waveforms_"):
            assert isinstance(lh5.read("waveforms", str(path))["waveform"], types.WaveformTable)
    results = lh5.read("results", str(out / "results.h5"))
    assert {s.decode() for s in results["stage"].nda} == {"triplet", "pair"}


def test_photoelectrons_follow_the_frank_tamm_yield() -> None:
    rng = np.random.default_rng(3)
    particles = simulate_particles(
        "pi", SMALL.pair, dataclasses.replace(SMALL, particles=2000), rng
    )
    tube = Phototube()  # flat 25 % QE
    pes = photoelectrons("pi", SMALL.pair.momentum, particles, STAGE_RADIATORS["pair"], tube, rng)
    expected = photon_yield("pi", SMALL.pair.momentum, STAGE_RADIATORS["pair"]) * 0.25
    # Poisson mean of 2000 particles: 4 sigma = 4 sqrt(mean / 2000)
    assert abs(np.mean(pes["n_pe"]) - expected) < 4 * np.sqrt(expected / 2000)
    assert np.all(np.diff(pes["time"]) >= 0)


def test_radiator_correction_off_gives_the_analytic_bias(
    small_chain: tuple[Path, dict[str, Any]],
) -> None:
    out, summary = small_chain
    phases = {}
    for name in ("e", "pi"):
        with open_input(out / f"positions_pair_{name}.h5") as file:
            table = read_table(file, "positions")
        phases[name] = table["phase"][table["valid"]]
    halves = (phases, phases)
    length = summary["chain_triplet"]["length_mm"]
    on = estimate_stage("pair", phases, halves, SMALL, length=length)
    off = estimate_stage(
        "pair", phases, halves, dataclasses.replace(SMALL, radiator_correction=False), length=length
    )
    p = 133.0 * MeV
    delay = radiator_delay("pi", p, STAGE_RADIATORS["pair"]) - radiator_delay(
        "e", p, STAGE_RADIATORS["pair"]
    )
    expected = pair_jacobian(p, length, mass("e"), mass("pi")).dp_ddt * delay
    # linear response over a 2 ps shift: curvature terms are ~1e-4 of it
    assert off.value - on.value == pytest.approx(expected, rel=0.02)
    assert expected > 0  # the radiator delays the electron more: ignoring it lowers Delta T


def test_the_package_names_resolve_to_their_modules() -> None:
    import importlib

    import rfpmt.chain

    homes = rfpmt.chain._HOMES
    assert sorted(rfpmt.chain.__all__) == sorted(homes)
    for name in rfpmt.chain.__all__:
        home = importlib.import_module(f"rfpmt.chain.{homes[name]}")
        assert getattr(rfpmt.chain, name) is getattr(home, name)
    with pytest.raises(AttributeError, match="no attribute 'pipeline_of_old'"):
        _ = rfpmt.chain.pipeline_of_old  # type: ignore[attr-defined]


def test_config_stage_names_its_choices() -> None:
    from rfpmt.core.errors import ConfigError

    assert SMALL.stage("pair") is SMALL.pair
    with pytest.raises(
        ConfigError, match=r"stage='quad' is not known; valid: \['triplet', 'pair'\]"
    ):
        SMALL.stage("quad")


def test_pair_stage_needs_the_path() -> None:
    from rfpmt.core.errors import ConfigError

    phases = {"e": np.array([0.1]), "pi": np.array([0.2])}
    with pytest.raises(ConfigError, match="needs the triplet's path"):
        estimate_stage("pair", phases, None, SMALL)


def test_closure_section_of_the_run(small_chain: tuple[Path, dict[str, Any]]) -> None:
    """The closure test of the chain: per species the whole reconstruction's bias is the
    residual the species summary reports; the truth-fed path is unbiased (4 sigma of its
    statistical error); the reconstruction_bias systematic is the shift less its noise."""
    from rfpmt.chain.estimate import beyond_noise

    _, summary = small_chain
    closure = summary["closure"]
    assert closure["stages"] == ["photoelectrons", "anode", "reconstructed"]
    for key, entry in closure["species"].items():
        assert entry["reconstructed_bias_ps"] == pytest.approx(
            summary["species"][key]["time_bias_ps"], abs=1e-9
        )
        assert entry["anode_bias_error_ps"] > 0
        assert entry["records"] <= entry["particles"]
        if entry["records"] == entry["particles"]:  # nothing dropped: no selection
            assert entry["selection_bias_ps"] == pytest.approx(0.0, abs=1e-9)
    triplet = closure["triplet"]
    assert abs(triplet["length_truth_fed_mm"] - 8530.0) < 4 * triplet["length_truth_fed_stat_mm"]
    for stage, unit in (("triplet", "mm"), ("pair", "MeV")):
        entry = closure[stage]
        expected = beyond_noise(
            entry[f"reconstructed_shift_{unit}"] + entry[f"selection_shift_{unit}"],
            math.hypot(
                entry[f"reconstructed_shift_error_{unit}"], entry[f"selection_shift_error_{unit}"]
            ),
        )
        systematic = summary[f"chain_{stage}"]["systematics"][f"reconstruction_bias_{unit}"]
        assert systematic == pytest.approx(expected, rel=1e-6, abs=1e-12)  # the pair: same L
