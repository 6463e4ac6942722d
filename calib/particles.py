"""Masses of the particle species used for time-of-flight calibration.

Values are rest energies in MeV (hepunits: ``mass * c_light**2`` is implied, as everywhere in
the toolkit).

Sources
-------
e (electron/positron)
    CODATA 2022: m_e c^2 = 0.51099895069(16) MeV.
mu (muon)
    PDG 2024: 105.6583755(23) MeV.
pi (charged pion)
    PDG 2024: 139.57039(18) MeV.
K (charged kaon)
    PDG 2024: 493.677(15) MeV.
p (proton)
    CODATA 2022: m_p c^2 = 938.27208943(29) MeV.
d (deuteron nucleus)
    CODATA 2022: m_d c^2 = 1875.61294500(58) MeV (the bare nucleus, not the atomic mass).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Final

from hepunits import MeV

from rfpmt.calib.errors import PhysicsValueError, UnknownParticleError

MASSES: Final = MappingProxyType(
    {
        "e": 0.51099895069 * MeV,
        "mu": 105.6583755 * MeV,
        "pi": 139.57039 * MeV,
        "K": 493.677 * MeV,
        "p": 938.27208943 * MeV,
        "d": 1875.61294500 * MeV,
    }
)
"""Rest energies in MeV by canonical species name."""

ALIASES: Final = MappingProxyType(
    {
        "e+": "e",
        "e-": "e",
        "electron": "e",
        "positron": "e",
        "mu+": "mu",
        "mu-": "mu",
        "pi+": "pi",
        "pi-": "pi",
        "pion": "pi",
        "K+": "K",
        "K-": "K",
        "kaon": "K",
        "proton": "p",
        "deuteron": "d",
    }
)
"""Other accepted spellings of the species names."""


def canonical(name: str) -> str:
    """Return the canonical species name ("e", "mu", "pi", "K", "p", "d") for a name or alias.

    Raises
    ------
    UnknownParticleError
        If the name is neither a species nor an alias.
    """
    if name in MASSES:
        return name
    if name in ALIASES:
        return ALIASES[name]
    known = ", ".join(repr(n) for n in MASSES)
    msg = f"unknown particle {name!r}; known species: {known} (aliases: {', '.join(ALIASES)})"
    raise UnknownParticleError(msg)


def mass(name: str | float) -> float:
    """Rest energy of a species in MeV.

    Parameters
    ----------
    name : str or float
        Species name ("e", "mu", "pi", "K", "p", "d" or an alias such as "e+", "pi-",
        "deuteron"), or a custom mass in MeV (returned unchanged after a check).

    Returns
    -------
    float
        Mass in MeV (hepunits).

    Raises
    ------
    UnknownParticleError
        For an unknown name; the message lists the known ones.
    PhysicsValueError
        For a custom mass that is negative or not finite.

    Examples
    --------
    >>> mass("pi")
    139.57039
    >>> mass("e+") == mass("e")
    True
    >>> mass(105.0)  # a custom mass, MeV
    105.0
    """
    if isinstance(name, str):
        return MASSES[canonical(name)]
    value = float(name)
    if not value >= 0.0 or value == float("inf"):
        msg = f"mass={name!r} must be a finite non-negative mass in MeV or a species name"
        raise PhysicsValueError(msg)
    return value
