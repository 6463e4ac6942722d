"""Tests of rfpmt.calib.particles: the mass table, its sources, names and aliases."""

from __future__ import annotations

import pytest

from rfpmt.calib import particles
from rfpmt.calib.errors import PhysicsValueError, UnknownParticleError

# values typed from the sources (MeV): CODATA 2022 and PDG 2024
SOURCE_VALUES = {
    "e": 0.51099895069,
    "mu": 105.6583755,
    "pi": 139.57039,
    "K": 493.677,
    "p": 938.27208943,
    "d": 1875.61294500,
}


@pytest.mark.parametrize(("name", "value"), SOURCE_VALUES.items())
def test_mass_matches_source(name: str, value: float) -> None:
    assert particles.mass(name) == value


def test_docstring_cites_every_source() -> None:
    doc = particles.__doc__ or ""
    assert "CODATA 2022" in doc
    assert "PDG 2024" in doc
    for name in SOURCE_VALUES:
        assert f"\n{name} (" in doc
    assert "nucleus" in doc  # the deuteron is the bare nucleus, not the atom


def test_deuteron_is_the_nucleus_not_the_atom() -> None:
    # the atomic mass would include an electron: 1876.124 MeV
    assert particles.mass("d") < 1875.62


@pytest.mark.parametrize(
    ("alias", "name"), [("e+", "e"), ("positron", "e"), ("pi-", "pi"), ("deuteron", "d")]
)
def test_aliases(alias: str, name: str) -> None:
    assert particles.mass(alias) == particles.mass(name)
    assert particles.canonical(alias) == name


def test_custom_mass_passes_through() -> None:
    assert particles.mass(1000.5) == 1000.5


def test_unknown_name_lists_known_species() -> None:
    with pytest.raises(UnknownParticleError, match=r"unknown particle 'kaon0'.*'e', 'mu', 'pi'"):
        particles.mass("kaon0")
    with pytest.raises(KeyError, match="known species"):
        particles.mass("X")


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_custom_mass(bad: float) -> None:
    with pytest.raises(PhysicsValueError, match="mass="):
        particles.mass(bad)
