"""Configuration of a simulated calibration run (``rfpmt run CONFIG.toml``, ``rfpmt demo``).

A TOML file with the sections below; every key is optional and defaults to the paper's SpekC
case at MAMI. Quantities carry units as strings (``length = "853 cm"``) and are parsed with
:func:`rfpmt.core.units.parse_quantity`; an unknown section or key, a wrong type or a unit of the
wrong dimension raises :class:`rfpmt.core.errors.ConfigError` naming the key.

``[run]``
    ``seed`` (int), ``particles`` (particles simulated per species, int >= 20),
    ``flat_field`` (records of the uniform-illumination run for the charge-division
    calibration, or clusters for the pixel readout's ellipse fit, int >= 600), ``readout``
    (``"resistive"``: charge division on the resistive ring; ``"delay-line"``: time
    difference of the two ends of a delay line around the ring, with the time-sum check;
    ``"pixel"``: a Timepix3 quad, the phase from the cluster centroid on the fitted ellipse,
    see :mod:`rfpmt.chain.pixel`), ``radiator_correction`` (bool), ``charge_division``
    (``"linear"``, the default: theta = 2 pi Q1/(Q0+Q1), or ``"flat-field"``: the quantile
    calibration from the uniform-illumination run).
``[setup]``
    ``length`` (flight path), ``sigma_length`` (its spread per particle), ``sigma_p``
    (momentum spread per particle), ``rf_frequency`` (deflector), ``bunch_spacing`` (MAMI
    bunch period), ``particle_spacing`` (mean time between calibration particles; default
    2 us, :data:`PIXEL_PARTICLE_SPACING` with the pixel readout).
``[triplet]``, ``[pair]``
    ``species`` (list of names: reference/1/2, light/heavy), ``momentum``, ``sweep_phase``
    (deflector phase at t = 0 in turns, chosen so that no species sits on the cut of the
    ring).
``[detector]``
    ``qe`` (flat quantum efficiency), ``tts`` (phototube transit-time spread), ``spot_sigma``
    (deflector spot), ``mcp_gain`` (mean MCP gain; default 2e5, :data:`PIXEL_MCP_GAIN` with
    the pixel readout), ``record_length`` (digitizer record), ``pretrigger`` (both unused
    by the pixel readout). The record must hold the pulse at the far end of a delay line: its
    default is 64 ns for the resistive ring and :data:`DELAY_LINE_RECORD` for the delay line.
``[systematics]``
    ``radiator_model`` (relative uncertainty of the radiator-delay model),
    ``phase_drift`` (drift of the phase reference between species runs, a time),
    ``line_velocity`` (relative uncertainty of the delay line's signal speed).

Units are hepunits: mm, ns, MeV.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from hepunits import MeV, MHz, cm, mm, ns, ps

from rfpmt.calib.cycles import DEFAULT_BUNCH_SPACING, DEFAULT_RF_FREQUENCY
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.core.errors import ConfigError
from rfpmt.core.units import parse_quantity

READOUTS = ("resistive", "delay-line", "pixel")
CHARGE_DIVISION = ("linear", "flat-field")
"""Charge-division models: the linear split, or the flat-field quantile calibration. The
flat field is biased by records whose charge cloud straddles the ring's cut (their fraction
falls anywhere in [0, 1]), which stretches the quantile map by ~1-2 % of the circumference
(tens of ps) in the interior, and its statistical precision (binomial quantiles of a few
thousand records, ~10 ps) is far from the ps needed; the DSP integrates the full pulse, so
the linear split is unbiased to < 0.5 ps down to 2 photoelectrons (its residual ballistic
deficit is modelled, :mod:`rfpmt.readout.charge_window`). Linear is the default."""
DELAY_LINE_RECORD = 128.0 * ns
"""Default record length with the delay-line readout: the pretrigger plus the line's delay
(63 ns for the default line) plus the pulse."""
PIXEL_MCP_GAIN = 3.0e4
"""Default MCP gain with the pixel readout. The Timepix3 pixels want 1e4-1e5 e above their
~600 e threshold: a particle's photoelectrons land within ps at one spot as one charge cloud
(rms 0.1 mm, 1.8 pixels), whose brightest pixel gets ~5 % of the charge. At 3e4 a single
photoelectron puts ~1.4 ke on its brightest pixel (a cluster of ~18 pixels, so the
deuterons' one or two photoelectrons are seen: 99.96 % of them give a cluster) and a
33-photoelectron positron ~45 ke (ToT 4.5 us, ~90 pixels), within the 255 ke ToT range;
the 2e5 of the waveform readouts would fire hundreds of pixels per particle with ToTs of
tens of us."""
PIXEL_PARTICLE_SPACING = 50.0 * 1000.0 * ns
"""Default mean time between particles with the pixel readout (50 us, 20 kHz). All particles
of a species hit the same spot, so the same pixels and double columns: a pixel is dead for
its ToT plus 475 ns (up to ~5 us), and a double column drains 0.62 Mhit/s while a cluster
puts ~15 hits in each of its ~6 double columns. At 20 kHz 0.2 % of the positrons' hits are
lost to dead time and none to the FIFOs; at the waveform readouts' 0.5 MHz (gain 3e4) the
electrons lose 6 % of their hits to dead time and 55 % to the double-column FIFOs, their
clusters break up (median 1 hit) and the phase resolution per particle is 3 times worse."""
RECORD_TAIL = 10.0 * ns
"""Record time needed after the far end's pulse arrival of a delay line (pulse and window)."""


@dataclass(frozen=True)
class Setup:
    """Spectrometer and beam (mm, ns, MeV)."""

    length: float = 853.0 * cm
    sigma_length: float = 1.0 * cm
    sigma_p: float = 0.1 * MeV
    rf_frequency: float = DEFAULT_RF_FREQUENCY
    bunch_spacing: float = DEFAULT_BUNCH_SPACING
    particle_spacing: float = 2000.0 * ns


@dataclass(frozen=True)
class Stage:
    """One calibration stage: its species, momentum and deflector phase."""

    species: tuple[str, ...]
    momentum: float
    sweep_phase: float


@dataclass(frozen=True)
class Detector:
    """Photon detector and digitizer parameters (ns, mm)."""

    qe: float = 0.25
    tts: float = 10.0 * ps
    spot_sigma: float = 0.05 * mm
    mcp_gain: float = 2.0e5
    record_length: float = 64.0 * ns
    pretrigger: float = 45.0 * ns


@dataclass(frozen=True)
class Systematics:
    """Inputs of the systematic uncertainties (see :mod:`rfpmt.chain.pipeline`)."""

    radiator_model: float = 0.1
    phase_drift: float = 0.5 * ps
    line_velocity: float = 0.001


@dataclass(frozen=True)
class RunConfig:
    """A whole simulated calibration run (defaults: SpekC at MAMI)."""

    seed: int = 1
    particles: int = 3000
    flat_field: int = 3000
    readout: str = "resistive"
    radiator_correction: bool = True
    charge_division: str = "linear"
    setup: Setup = field(default_factory=Setup)
    triplet: Stage = field(
        default_factory=lambda: Stage(("e+", "p", "d"), 800.0 * MeV, sweep_phase=0.85)
    )
    pair: Stage = field(default_factory=lambda: Stage(("e", "pi"), 133.0 * MeV, sweep_phase=0.13))
    detector: Detector = field(default_factory=Detector)
    systematics: Systematics = field(default_factory=Systematics)

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary for provenance and ``summary.json``.

        Quantities with a dimension are numbers in one unit per dimension, the unit in the
        key: ``length_mm``, ``rf_frequency_MHz``, ``tts_ns``, ``momentum_MeV`` (MeV/c); pure
        numbers and names keep their keys.
        """
        plain = asdict(self)
        for section in ("setup", "triplet", "pair", "detector", "systematics"):
            kind = "stage" if section in ("triplet", "pair") else section
            values = plain[section]
            for key, dimension in _DIMENSIONS[kind].items():
                if dimension is not None:
                    name, unit = _REPORT_UNITS[dimension]
                    values[f"{key}_{name}"] = values.pop(key) / unit
        return plain


_DIMENSIONS: dict[str, dict[str, str | None]] = {
    "setup": {
        "length": "length",
        "sigma_length": "length",
        "sigma_p": "momentum",
        "rf_frequency": "frequency",
        "bunch_spacing": "time",
        "particle_spacing": "time",
    },
    "stage": {"species": None, "momentum": "momentum", "sweep_phase": None},
    "detector": {
        "qe": None,
        "tts": "time",
        "spot_sigma": "length",
        "mcp_gain": None,
        "record_length": "time",
        "pretrigger": "time",
    },
    "systematics": {"radiator_model": None, "phase_drift": "time", "line_velocity": None},
}
_REPORT_UNITS: dict[str, tuple[str, float]] = {
    "length": ("mm", mm),
    "time": ("ns", ns),
    "momentum": ("MeV", MeV),
    "frequency": ("MHz", MHz),
}
"""Unit (key suffix, hepunits value) of each dimension in :meth:`RunConfig.to_dict`."""
_RUN_KEYS = (
    "seed",
    "particles",
    "flat_field",
    "readout",
    "radiator_correction",
    "charge_division",
)


def _fail(key: str, value: object, rule: str) -> ConfigError:
    return ConfigError(f"{key}={value!r} {rule}")


def _number(key: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(key, value, "must be a number")
    if not (math.isfinite(value) and low <= value <= high):
        raise _fail(key, value, f"is out of range; valid: {low:g} to {high:g}")
    return float(value)


def _integer(key: str, value: object, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _fail(key, value, f"must be an integer from {low} to {high}")
    return value


def _quantity(key: str, value: object, dimension: str) -> float:
    if not isinstance(value, str):
        raise _fail(key, value, f"must be a string with a unit of {dimension}, e.g. '1 ns'")
    number = parse_quantity(value, dimension, name=key)
    if not (math.isfinite(number) and number >= 0.0):
        raise _fail(key, value, "must be finite and >= 0")
    return number


def _section(
    table: Mapping[str, Any], name: str, kinds: Mapping[str, str | None], default: Any
) -> Any:
    """Parse one section over the dataclass ``default``; plain-number keys handled by caller."""
    values: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{name}.{key}"
        if key not in kinds:
            msg = f"unknown key {full!r}; valid: {sorted(kinds)}"
            raise ConfigError(msg)
        dimension = kinds[key]
        values[key] = value if dimension is None else _quantity(full, value, dimension)
    return replace(default, **values)


def _stage(table: object, name: str, default: Stage) -> Stage:
    if not isinstance(table, Mapping):
        raise _fail(name, table, "must be a table")
    stage: Stage = _section(table, name, _DIMENSIONS["stage"], default)
    species = stage.species
    count = len(default.species)
    if not (
        len(species) == count  # a list from TOML, not yet a tuple
        and all(isinstance(s, str) for s in species)
    ):
        msg = f"{name}.species"
        raise _fail(msg, species, f"must be a list of {count} species names")
    try:
        masses = [particle_mass(s) for s in species]
    except (ValueError, LookupError) as error:
        msg = f"{name}.species: {error}"
        raise ConfigError(msg) from None
    if name == "pair" and not masses[0] < masses[1]:
        msg_0 = f"{name}.species"
        raise _fail(msg_0, species, "must be (light, heavy)")
    phase = _number(f"{name}.sweep_phase", stage.sweep_phase, 0.0, 1.0)
    if stage.momentum <= 0.0:
        msg_0 = f"{name}.momentum"
        raise _fail(msg_0, stage.momentum / MeV, "must be > 0 MeV/c")
    return Stage(tuple(species), stage.momentum, phase)


def _run(table: Mapping[str, Any], config: RunConfig) -> RunConfig:
    values: dict[str, Any] = {}
    for key, value in table.items():
        full = f"run.{key}"
        if key not in _RUN_KEYS:
            msg = f"unknown key {full!r}; valid: {sorted(_RUN_KEYS)}"
            raise ConfigError(msg)
        if key == "seed":
            values[key] = _integer(full, value, 0, 2**63 - 1)
        elif key == "particles":
            values[key] = _integer(full, value, 20, 10_000_000)
        elif key == "flat_field":
            values[key] = _integer(full, value, 600, 10_000_000)
        elif key == "readout":
            if value not in READOUTS:
                raise _fail(full, value, f"is not known; valid: {list(READOUTS)}")
            values[key] = value
        elif key == "charge_division":
            if value not in CHARGE_DIVISION:
                raise _fail(full, value, f"is not known; valid: {list(CHARGE_DIVISION)}")
            values[key] = value
        else:
            if not isinstance(value, bool):
                raise _fail(full, value, "must be true or false")
            values[key] = value
    return replace(config, **values)


def _detector(table: Mapping[str, Any], readout: str) -> Detector:
    default = Detector()
    if readout == "delay-line":
        default = replace(default, record_length=DELAY_LINE_RECORD)
    elif readout == "pixel":
        default = replace(default, mcp_gain=PIXEL_MCP_GAIN)
    detector: Detector = _section(table, "detector", _DIMENSIONS["detector"], default)
    _number("detector.qe", detector.qe, 1e-3, 1.0)
    _number("detector.mcp_gain", detector.mcp_gain, 1e3, 1e8)
    if not 0.0 < detector.pretrigger < detector.record_length:
        msg = "detector.pretrigger"
        raise _fail(msg, detector.pretrigger / ns, "must lie inside the record (ns)")
    check_record(detector, readout)
    return replace(detector, qe=float(detector.qe), mcp_gain=float(detector.mcp_gain))


def check_record(detector: Detector, readout: str) -> None:
    """Check that the record holds the far end's pulse of a delay line (no-op otherwise).

    Raises
    ------
    ConfigError
        If ``record_length < pretrigger + line delay + RECORD_TAIL`` for ``"delay-line"``.
    """
    if readout != "delay-line":
        return
    from rfpmt.readout.delay_line import DelayLineRing  # noqa: PLC0415 - only for this case

    needed = detector.pretrigger + DelayLineRing().line_delay + RECORD_TAIL
    if detector.record_length < needed:
        msg = "detector.record_length"
        raise _fail(
            msg,
            detector.record_length / ns,
            f"is too short for the delay line; valid: >= {needed / ns:.1f} ns "
            "(pretrigger + line delay + 10 ns)",
        )


def from_mapping(table: Mapping[str, Any]) -> RunConfig:
    """Validate a parsed TOML mapping into a :class:`RunConfig`.

    Raises
    ------
    ConfigError
        For an unknown section or key, a wrong type, a wrong unit or an impossible value;
        the message names the key.
    """
    sections = {"run", "setup", "triplet", "pair", "detector", "systematics"}
    config = RunConfig()
    for name, value in table.items():
        if name not in sections:
            msg = f"unknown section {name!r}; valid: {sorted(sections)}"
            raise ConfigError(msg)
        if not isinstance(value, Mapping):
            raise _fail(name, value, "must be a table")
    config = _run(table.get("run", {}), config)
    default_setup = config.setup
    if config.readout == "pixel":
        default_setup = replace(default_setup, particle_spacing=PIXEL_PARTICLE_SPACING)
    setup: Setup = _section(table.get("setup", {}), "setup", _DIMENSIONS["setup"], default_setup)
    for key in ("length", "rf_frequency", "bunch_spacing", "particle_spacing"):
        if getattr(setup, key) <= 0.0:
            msg_0 = f"setup.{key}"
            raise _fail(msg_0, getattr(setup, key), "must be > 0")
    systematics: Systematics = _section(
        table.get("systematics", {}), "systematics", _DIMENSIONS["systematics"], Systematics()
    )
    _number("systematics.radiator_model", systematics.radiator_model, 0.0, 1.0)
    _number("systematics.line_velocity", systematics.line_velocity, 0.0, 0.5)
    return replace(
        config,
        setup=setup,
        triplet=_stage(table.get("triplet", {}), "triplet", config.triplet),
        pair=_stage(table.get("pair", {}), "pair", config.pair),
        detector=_detector(table.get("detector", {}), config.readout),
        systematics=replace(
            systematics,
            radiator_model=float(systematics.radiator_model),
            line_velocity=float(systematics.line_velocity),
        ),
    )


def load(path: str | Path) -> RunConfig:
    """Read and validate a run configuration file (TOML).

    Raises
    ------
    ConfigError
        If the file cannot be read, is not TOML or does not validate.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        msg = f"cannot read run configuration {str(path)!r}: {error}"
        raise ConfigError(msg) from None
    except UnicodeDecodeError as error:
        msg = f"run configuration {str(path)!r} is not UTF-8 text (byte {error.start})"
        raise ConfigError(msg) from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        msg = f"run configuration {str(path)!r} is not valid TOML: {error}"
        raise ConfigError(msg) from None
    return from_mapping(table)
