"""Unit strings at the edges: parse, reject, and keep the dimension."""

from __future__ import annotations

import math

import pytest
from hepunits import GHz, MeV, MHz, mm, ns, ps

from rfpmt.core.errors import ConfigError, UnitError
from rfpmt.core.units import DIMENSIONS, parse_quantity, units_of


@pytest.mark.parametrize(
    ("text", "dimension", "expected"),
    [
        ("3 ns", "time", 3 * ns),
        ("10 ps", "time", 10 * ps),
        ("612.25 MHz", "frequency", 612.25 * MHz),
        ("2.449 GHz", "frequency", 2449 * MHz),
        ("853 cm", "length", 8530 * mm),
        ("1e-3 m", "length", 1 * mm),
        ("133 MeV/c", "momentum", 133 * MeV),
        ("5 GS/s", "frequency", 5 * GHz),
        ("-2.5e1 ps", "time", -25 * ps),
        ("10 min", "time", 600e9 * ns),
        ("1.5 h", "time", 5400e9 * ns),
        ("2 hour", "time", 7200e9 * ns),
        ("3 hours", "time", 10800e9 * ns),
        ("1 day", "time", 86400e9 * ns),
        ("2 days", "time", 172800e9 * ns),
        ("30 minutes", "time", 1800e9 * ns),
    ],
)
def test_parse_quantity_values(text: str, dimension: str, expected: float) -> None:
    assert math.isclose(parse_quantity(text, dimension), expected, rel_tol=1e-12)


def test_frequency_and_period_are_consistent() -> None:
    period = 1.0 / parse_quantity("612.25 MHz", "frequency")
    assert math.isclose(period / ns, 1.0 / 0.61225, rel_tol=1e-12)


def test_every_dimension_has_units() -> None:
    for dimension in DIMENSIONS:
        assert units_of(dimension)


@pytest.mark.parametrize(
    ("text", "dimension", "pattern"),
    [
        ("3 cm", "time", r"is a length, expected a time"),
        ("3 parsec", "length", r"unknown unit 'parsec'"),
        ("ns", "time", r"is not a number followed by a unit"),
        ("3", "time", r"is not a number followed by a unit"),
        ("139.57", "energy", r"is not a number followed by a unit"),
        ("3 ns", "colour", r"dimension='colour' is not known"),
    ],
)
def test_parse_quantity_rejects(text: str, dimension: str, pattern: str) -> None:
    with pytest.raises(UnitError, match=pattern):
        parse_quantity(text, dimension, name="shaping.tau")


def test_unit_error_is_a_config_and_value_error() -> None:
    with pytest.raises(ValueError, match=r"shaping\.tau='3 kg'") as info:
        parse_quantity("3 kg", "time", name="shaping.tau")
    assert isinstance(info.value, ConfigError)
