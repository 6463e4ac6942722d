"""Quantities with units at the edges: CLI options, configuration files, HDF5 attributes.

Inside the toolkit every number is in :mod:`hepunits` base units (mm, ns, MeV). Strings such as
``"3 ns"``, ``"612.25 MHz"`` or ``"853 cm"`` are converted once, here, and checked for the
expected dimension.
"""

from __future__ import annotations

import re
from typing import Final

import hepunits as u

from rfpmt.core.errors import UnitError

__all__ = ["DIMENSIONS", "parse_quantity", "units_of"]

# unit symbol -> (value in hepunits base units, dimension)
_UNITS: Final[dict[str, tuple[float, str]]] = {
    "day": (u.day, "time"),
    "days": (u.day, "time"),
    "h": (u.hour, "time"),
    "hour": (u.hour, "time"),
    "hours": (u.hour, "time"),
    "min": (u.minute, "time"),
    "minute": (u.minute, "time"),
    "minutes": (u.minute, "time"),
    "s": (u.s, "time"),
    "ms": (u.ms, "time"),
    "us": (u.us, "time"),
    "µs": (u.us, "time"),
    "ns": (u.ns, "time"),
    "ps": (u.ps, "time"),
    "fs": (u.fs, "time"),
    "Hz": (u.hertz, "frequency"),
    "kHz": (u.kilohertz, "frequency"),
    "MHz": (u.megahertz, "frequency"),
    "GHz": (u.gigahertz, "frequency"),
    "km": (u.km, "length"),
    "m": (u.m, "length"),
    "cm": (u.cm, "length"),
    "mm": (u.mm, "length"),
    "um": (u.micrometer, "length"),
    "µm": (u.micrometer, "length"),
    "nm": (u.nanometer, "length"),
    "eV": (u.eV, "energy"),
    "keV": (u.keV, "energy"),
    "MeV": (u.MeV, "energy"),
    "GeV": (u.GeV, "energy"),
    "eV/c": (u.eV, "momentum"),
    "keV/c": (u.keV, "momentum"),
    "MeV/c": (u.MeV, "momentum"),
    "GeV/c": (u.GeV, "momentum"),
    "V": (u.volt, "voltage"),
    "mV": (1e-3 * u.volt, "voltage"),
    "kV": (u.kilovolt, "voltage"),
    "A": (u.ampere, "current"),
    "mA": (u.milliampere, "current"),
    "uA": (u.microampere, "current"),
    "µA": (u.microampere, "current"),
    "nA": (u.nanoampere, "current"),
    "pC": (1e-12 * u.coulomb, "charge"),
    "fC": (1e-15 * u.coulomb, "charge"),
    "ohm": (u.ohm, "resistance"),
    "kohm": (u.kilo * u.ohm, "resistance"),
    "pF": (u.picofarad, "capacitance"),
    "nF": (u.nanofarad, "capacitance"),
    "K": (u.kelvin, "temperature"),
    "mbar": (u.millibar, "pressure"),
    "Pa": (u.pascal, "pressure"),
    "mV/pC": (1e-3 * u.volt / (1e-12 * u.coulomb), "gain"),
    "mm/ns": (u.mm / u.ns, "velocity"),
    "nA/mm^2": (u.nanoampere / u.mm**2, "current density"),
    "W": (u.watt, "power"),
    "mW": (1e-3 * u.watt, "power"),
    "GS/s": (1.0 / u.ns, "frequency"),
    "MS/s": (1e-3 / u.ns, "frequency"),
}

DIMENSIONS: Final[frozenset[str]] = frozenset(dim for _, dim in _UNITS.values())

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\d\s.+-]\S*)\s*$")


def parse_quantity(text: str, dimension: str, *, name: str = "value") -> float:
    """Convert a string with a unit to a float in hepunits base units.

    Parameters
    ----------
    text : str
        A number followed by a unit symbol, e.g. ``"2.5 ns"`` or ``"612.25 MHz"``.
    dimension : str
        The expected dimension: one of :data:`DIMENSIONS` (``"time"``, ``"frequency"``,
        ``"length"``, ``"momentum"``, ...).
    name : str
        Name of the option or key, used in error messages.

    Returns
    -------
    float
        The value in hepunits base units (ns, mm, MeV, ...).

    Raises
    ------
    UnitError
        If the string has no number, an unknown unit, or a unit of another dimension.

    Examples
    --------
    >>> parse_quantity("853 cm", "length")  # mm
    8530.0
    >>> parse_quantity("612.25 MHz", "frequency")  # 1/ns
    0.61225
    >>> parse_quantity("3 ns", "length", name="gap")
    Traceback (most recent call last):
    ...
    rfpmt.core.errors.UnitError: gap='3 ns': unit 'ns' is a time, expected a length (km, m, cm, mm, um, µm, nm)
    """
    if dimension not in DIMENSIONS:
        msg = f"dimension={dimension!r} is not known; use one of {sorted(DIMENSIONS)}"
        raise UnitError(msg)
    match = _QUANTITY.match(str(text))
    if match is None:
        msg = f"{name}={text!r} is not a number followed by a unit of {dimension}"
        raise UnitError(msg)
    number, symbol = match.groups()
    if symbol not in _UNITS:
        msg = f"{name}={text!r}: unknown unit {symbol!r}; known units of {dimension}: " + ", ".join(
            units_of(dimension)
        )
        raise UnitError(msg)
    scale, dim = _UNITS[symbol]
    if dim != dimension:
        msg = (
            f"{name}={text!r}: unit {symbol!r} is a {dim}, expected a {dimension} "
            f"({', '.join(units_of(dimension))})"
        )
        raise UnitError(msg)
    return float(number) * scale


def units_of(dimension: str) -> list[str]:
    """Return the unit symbols known for one dimension (in the order of the table).

    Examples
    --------
    >>> units_of("frequency")
    ['Hz', 'kHz', 'MHz', 'GHz', 'GS/s', 'MS/s']
    """
    return [sym for sym, (_, dim) in _UNITS.items() if dim == dimension]
