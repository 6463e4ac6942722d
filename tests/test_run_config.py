"""Tests of the run configuration (TOML with units, strict validation)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hepunits import MeV, MHz, cm, ns, ps, us

from rfpmt.chain.config import RunConfig, from_dict, from_mapping, load
from rfpmt.core.errors import ConfigError


def test_defaults_are_the_spekc_case() -> None:
    config = RunConfig()
    assert config.setup.length == pytest.approx(853 * cm)
    assert config.setup.rf_frequency == pytest.approx(612.25 * MHz)
    assert config.triplet.species == ("e+", "p", "d")
    assert config.triplet.momentum == pytest.approx(800 * MeV)
    assert config.pair.species == ("e", "pi")
    assert config.pair.momentum == pytest.approx(133 * MeV)
    assert from_mapping({}) == config


def test_file_with_units(tmp_path: Path) -> None:
    path = tmp_path / "run.toml"
    path.write_text(
        '[run]\nseed = 7\nparticles = 50\n[setup]\nlength = "5 m"\n'
        '[pair]\nspecies = ["pi", "p"]\nmomentum = "400 MeV/c"\n'
        '[systematics]\nphase_drift = "2 ps"\n'
    )
    config = load(path)
    assert config.seed == 7
    assert config.particles == 50
    assert config.setup.length == pytest.approx(500 * cm)
    assert config.pair.species == ("pi", "p")
    assert config.pair.momentum == pytest.approx(400 * MeV)
    assert config.systematics.phase_drift == pytest.approx(2 * ps)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"setup": {"lenght": "1 m"}}, "unknown key 'setup.lenght'"),
        ({"beam": {}}, "unknown section 'beam'"),
        ({"setup": {"length": "3 ns"}}, "setup.length"),
        ({"setup": {"length": 853}}, "setup.length=853 must be a string with a unit"),
        ({"run": {"particles": 5}}, "run.particles=5 must be an integer from 20"),
        ({"run": {"readout": "magic"}}, "run.readout='magic' is not known"),
        ({"pair": {"species": ["pi", "e"]}}, "pair.species.*must be \\(light, heavy\\)"),
        ({"triplet": {"species": ["e+", "p"]}}, "triplet.species.*list of 3"),
        ({"pair": {"species": ["e", "X"]}}, "pair.species: unknown particle 'X'"),
        ({"detector": {"qe": 2.0}}, "detector.qe=2.0 is out of range"),
        ({"run": {"radiator_correction": "no"}}, "run.radiator_correction='no' must be true"),
        ({"run": {"charge_division": "cubic"}}, "run.charge_division='cubic' is not known"),
        ({"run": {"readout": "strip"}}, r"valid: \['resistive', 'delay-line', 'pixel'\]"),
        ({"systematics": {"line_velocity": 0.9}}, "systematics.line_velocity=0.9 is out of"),
    ],
)
def test_bad_configuration_names_the_key(table: dict, match: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=match):
        from_mapping(table)


def test_bad_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[run\n")
    with pytest.raises(ConfigError, match="is not valid TOML"):
        load(path)
    with pytest.raises(ConfigError, match="cannot read run configuration"):
        load(tmp_path / "missing.toml")


def test_delay_line_readout_gets_a_longer_record() -> None:
    config = from_mapping(
        {"run": {"readout": "delay-line"}, "systematics": {"line_velocity": 0.01}}
    )
    assert config.readout == "delay-line"
    # pretrigger 45 ns + line delay 2 pi 10 mm / (1 mm/ns) = 62.8 ns + pulse: 128 ns default
    assert config.detector.record_length == pytest.approx(128 * ns)
    assert config.systematics.line_velocity == pytest.approx(0.01)
    assert RunConfig().detector.record_length == pytest.approx(64 * ns)


def test_pixel_readout_gets_its_own_gain_and_rate() -> None:
    config = from_mapping({"run": {"readout": "pixel"}})
    assert config.readout == "pixel"
    # Timepix3 pixels want 1e4-1e5 e: the gain is 3e4, not the waveform readouts' 2e5
    assert config.detector.mcp_gain == pytest.approx(3e4)
    assert RunConfig().detector.mcp_gain == pytest.approx(2e5)
    # the MCP's operating point below the plate's limit: 500 Hz (pixel), 100 Hz (waveforms)
    assert config.setup.particle_spacing == pytest.approx(2000 * us)
    assert RunConfig().setup.particle_spacing == pytest.approx(10_000 * us)
    given = from_mapping(
        {
            "run": {"readout": "pixel"},
            "detector": {"mcp_gain": 5e4},
            "setup": {"particle_spacing": "20 us"},
        }
    )
    assert given.detector.mcp_gain == pytest.approx(5e4)
    assert given.setup.particle_spacing == pytest.approx(20 * us)


def test_to_dict_names_the_unit_of_every_quantity() -> None:
    config = from_mapping({"setup": {"length": "5 m"}, "systematics": {"phase_drift": "2 ps"}})
    plain = config.to_dict()
    assert plain["setup"]["length_mm"] == pytest.approx(5000.0)
    assert plain["setup"]["rf_frequency_MHz"] == pytest.approx(612.25)
    assert plain["setup"]["bunch_spacing_ns"] == pytest.approx(8 / 0.61225)
    assert plain["pair"]["momentum_MeV"] == pytest.approx(133.0)
    assert plain["detector"]["tts_ns"] == pytest.approx(0.010)
    assert plain["systematics"]["phase_drift_ns"] == pytest.approx(0.002)
    # nothing with a dimension is left without its unit; pure numbers keep their names
    for section in ("setup", "pair", "triplet", "detector", "systematics"):
        assert not {"length", "momentum", "tts", "phase_drift"} & set(plain[section])
    assert plain["detector"]["qe"] == config.detector.qe
    assert list(plain["pair"]["species"]) == ["e", "pi"]


def test_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes("[run]\nseed = 1  # Müller\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1.toml' is not UTF-8 text \(byte 19\)"):
        load(path)


def test_stated_kinematics_default_to_the_true_ones(tmp_path: Path) -> None:
    config = RunConfig()
    assert config.setup.stated_length == config.setup.length
    assert config.triplet.stated_momentum == config.triplet.momentum
    assert config.to_dict()["setup"]["nominal_length_mm"] is None
    path = tmp_path / "off.toml"
    path.write_text(
        '[setup]\nnominal_length = "863 cm"\nlength_prior = "30 cm"\n'
        '[triplet]\nnominal_momentum = "820 MeV/c"\np_prior = "40 MeV/c"\n'
    )
    off = load(path)
    assert off.setup.length == pytest.approx(853 * cm)  # the truth is unchanged
    assert off.setup.stated_length == pytest.approx(863 * cm)
    assert off.setup.length_prior == pytest.approx(30 * cm)
    assert off.triplet.stated_momentum == pytest.approx(820 * MeV)
    assert off.triplet.p_prior == pytest.approx(40 * MeV)
    assert off.pair.stated_momentum == off.pair.momentum
    plain = off.to_dict()
    assert plain["setup"]["nominal_length_mm"] == pytest.approx(8630.0)
    assert plain["triplet"]["p_prior_MeV"] == pytest.approx(40.0)
    with pytest.raises(ConfigError, match=r"setup\.nominal_length"):
        from_mapping({"setup": {"nominal_length": "3 ns"}})


@pytest.mark.parametrize(
    "table",
    [
        {},
        {"run": {"readout": "pixel", "radiator_correction": False}},
        {"run": {"readout": "delay-line"}, "detector": {"tts": "25 ps"}},
        {
            "setup": {"nominal_length": "8.63 m", "length_prior": "3 cm", "rf_frequency": "1 GHz"},
            "triplet": {"species": ["e+", "p", "d"], "nominal_momentum": "801 MeV/c"},
            "pair": {"p_prior": "0.7 MeV/c"},
        },
    ],
)
def test_from_dict_reads_back_to_dict(table: dict) -> None:  # type: ignore[type-arg]
    config = from_mapping(table)
    assert from_dict(config.to_dict()) == config  # a file's config_json is the run again


def test_from_dict_refuses_a_quantity_without_its_unit() -> None:
    plain = RunConfig().to_dict()
    plain["setup"]["length"] = plain["setup"].pop("length_mm")
    with pytest.raises(ConfigError, match=r"setup\.length=8530\.0 must be a string with a unit"):
        from_dict(plain)
    with pytest.raises(ConfigError, match=r"^pair\.species=5 must be a list of 2 species names$"):
        from_mapping({"pair": {"species": 5}})  # as a TOML file may say
    with pytest.raises(ConfigError, match=r"^triplet=5 must be a table$"):
        from_dict({**RunConfig().to_dict(), "triplet": 5})
