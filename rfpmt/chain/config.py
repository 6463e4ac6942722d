"""Configuration of a simulated calibration run (``rfpmt run CONFIG.toml``, ``rfpmt demo``).

A TOML file with the sections below; every key is optional and defaults to the paper's SpekC
case at MAMI. Quantities carry units as strings (``length = "853 cm"``) and are parsed with
:func:`rfpmt.core.units.parse_quantity`; an unknown section or key, a wrong type, a unit of the
wrong dimension or a value out of range raises :class:`rfpmt.core.errors.ConfigError` naming
the key, the value and what is allowed. The schema (keys, dimensions, ranges) is that of the
dataclass fields below: each field's ``metadata["spec"]`` is its
:class:`~rfpmt.core.validation.Validator`.

``[run]``
    ``seed`` (int), ``particles`` (particles simulated per species, int >= 20),
    ``flat_field`` (records of the uniform-illumination run for the charge-division
    calibration, or clusters for the pixel readout's ellipse fit, int >= 600), ``readout``
    (``"resistive"``: charge division on the resistive ring; ``"delay-line"``: time
    difference of the two ends of a delay line around the ring, with the time-sum check;
    ``"pixel"``: a Timepix3 quad, the phase from the cluster centroid on the fitted ellipse,
    see :mod:`rfpmt.chain.pixel_backend`), ``radiator_correction`` (bool),
    ``charge_division`` (``"linear"``, the default: theta = 2 pi Q1/(Q0+Q1), or
    ``"flat-field"``: the quantile calibration from the uniform-illumination run).
``[setup]``
    ``length`` (flight path), ``sigma_length`` (its spread per particle), ``sigma_p``
    (momentum spread per particle), ``rf_frequency`` (deflector), ``bunch_spacing`` (MAMI
    bunch period), ``particle_spacing`` (mean time between calibration particles; default
    :data:`PARTICLE_SPACING`, :data:`PIXEL_PARTICLE_SPACING` with the pixel readout),
    ``nominal_length`` (the
    path the run states to fix the RF cycles; default the true ``length``) and
    ``length_prior`` (1-sigma width of the prior on the path around it; default the
    estimators').
``[triplet]``, ``[pair]``
    ``species`` (list of names: reference/1/2, light/heavy), ``momentum``, ``sweep_phase``
    (deflector phase at t = 0 in turns, chosen so that no species sits on the cut of the
    ring), ``nominal_momentum`` (the momentum the run states; default the true
    ``momentum``) and ``p_prior`` (1-sigma width of the prior on the momentum around it).
``[detector]``
    ``qe`` (peak quantum efficiency of the photocathode; the spectral shape is the stage
    radiator's, :func:`rfpmt.chain.photons.phototube_for`), ``tts`` (phototube transit-time
    spread), ``spot_sigma`` (deflector spot), ``mcp_gain`` (mean MCP gain; default 2e5, :data:`PIXEL_MCP_GAIN` with
    the pixel readout), ``record_length`` (digitizer record), ``pretrigger`` (both unused
    by the pixel readout). The record must hold the pulse at the far end of a delay line: its
    default is 64 ns for the resistive ring and :data:`DELAY_LINE_RECORD` for the delay line.
``[systematics]``
    ``radiator_model`` (relative uncertainty of the radiator-delay model),
    ``phase_drift`` (drift of the phase reference between species runs, a time; default 0,
    what the simulation has: a measured drift is stated here),
    ``line_velocity`` (relative uncertainty of the delay line's signal speed).

Units are hepunits: mm, ns, MeV.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, NoReturn, TypeVar, get_args

from hepunits import MeV, MHz, cm, mm, ns, ps

from rfpmt.calib.cycles import DEFAULT_BUNCH_SPACING, DEFAULT_RF_FREQUENCY
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.core.errors import ConfigError
from rfpmt.core.typing import PathLike
from rfpmt.core.validation import OptionError, Validator, check, choice, integer, number, quantity

__all__ = [
    "DELAY_LINE_RECORD",
    "PARTICLE_SPACING",
    "PIXEL_MCP_GAIN",
    "PIXEL_PARTICLE_SPACING",
    "READOUTS",
    "RECORD_TAIL",
    "STAGES",
    "ChargeDivision",
    "Detector",
    "Readout",
    "RunConfig",
    "Setup",
    "Stage",
    "StageName",
    "Systematics",
    "check_record",
    "from_dict",
    "from_mapping",
    "load",
]

Readout = Literal["resistive", "delay-line", "pixel"]
"""The anode readout: resistive ring, delay line or Timepix3 quad."""
READOUTS: tuple[Readout, ...] = get_args(Readout)
ChargeDivision = Literal["linear", "flat-field"]
"""Charge-division models of the resistive ring: the linear split (default; its residual
ballistic deficit is modelled, :mod:`rfpmt.readout.charge_window`), or the quantile
calibration from the uniform-illumination run."""
StageName = Literal["triplet", "pair"]
"""The two calibration stages: the triplet gives the path ``L``, the pair the momentum."""
STAGES: tuple[StageName, ...] = get_args(StageName)
DELAY_LINE_RECORD = 128.0 * ns
"""Default record length with the delay-line readout: the pretrigger plus the line's delay
(63 ns for the default line) plus the pulse."""
PIXEL_MCP_GAIN = 3.0e4
"""Default MCP gain with the pixel readout: a single photoelectron's brightest pixel gets
~1.4 ke over the ~600 e threshold and a bright positron stays within the ToT range."""
PARTICLE_SPACING = 10.0e6 * ns
"""Default mean time between calibration particles (10 ms, 100 Hz): the MCP operating point of
a real run, every species a factor >= 2.5 below the plate's current limit
(:doc:`/physics/mcp-at-rate`); at the former 2 us the gain sagged to 0.07-0.66 of nominal."""
PIXEL_PARTICLE_SPACING = 2.0e6 * ns
"""Default mean time between particles with the pixel readout (2 ms, 500 Hz; MCP gain 3e4):
below the plate's limit (:doc:`/physics/mcp-at-rate`), and all particles of a species hit the
same pixels without dead-time losses."""
RECORD_TAIL = 10.0 * ns
"""Record time needed after the far end's pulse arrival of a delay line (pulse and window)."""

_REPORT_UNITS: dict[str, tuple[str, float, str]] = {
    "length": ("mm", mm, "mm"),
    "time": ("ns", ns, "ns"),
    "momentum": ("MeV", MeV, "MeV/c"),
    "frequency": ("MHz", MHz, "MHz"),
}
"""Per dimension: the key suffix and the unit of :meth:`RunConfig.to_dict`, and the unit
shown in error messages."""


def _quantity(dimension: str, *, positive: bool = False) -> dict[str, Validator]:
    """Field metadata of a quantity >= 0 (> 0 if ``positive``) of ``dimension``."""
    unit = _REPORT_UNITS[dimension][2]
    return {"spec": quantity(dimension, 0.0, low_open=positive, unit=unit)}


def _number(low: float, high: float) -> dict[str, Validator]:
    """Field metadata of a plain number in ``low..high``."""
    return {"spec": number(low, high)}


def _integer(low: int, high: int) -> dict[str, Validator]:
    """Field metadata of an integer in ``low..high``."""
    return {"spec": integer(low, high)}


def _choice(kind: Any) -> dict[str, Validator]:
    """Field metadata of one of the words of the ``Literal`` type ``kind``."""
    return {"spec": choice(get_args(kind))}


_SECTION = {"section": True}
"""Field metadata of a section (a ``[table]`` of the file)."""


@dataclass(frozen=True)
class Setup:
    """Spectrometer and beam (mm, ns, MeV; ``[setup]``); the stated path and the prior's
    width (None: the true path, the estimators' default)."""

    length: float = field(default=853.0 * cm, metadata=_quantity("length", positive=True))
    sigma_length: float = field(default=1.0 * cm, metadata=_quantity("length"))
    sigma_p: float = field(default=0.1 * MeV, metadata=_quantity("momentum"))
    rf_frequency: float = field(
        default=DEFAULT_RF_FREQUENCY, metadata=_quantity("frequency", positive=True)
    )
    bunch_spacing: float = field(
        default=DEFAULT_BUNCH_SPACING, metadata=_quantity("time", positive=True)
    )
    particle_spacing: float = field(
        default=PARTICLE_SPACING, metadata=_quantity("time", positive=True)
    )
    nominal_length: float | None = field(default=None, metadata=_quantity("length", positive=True))
    length_prior: float | None = field(default=None, metadata=_quantity("length", positive=True))

    @property
    def stated_length(self) -> float:
        """The path stated to fix the RF cycles: ``nominal_length``, else the true ``length``."""
        return self.length if self.nominal_length is None else self.nominal_length


@dataclass(frozen=True)
class Stage:
    """One calibration stage: its species, momentum (MeV) and deflector phase (turns), the
    momentum it states and the prior's width (MeV, None: the true momentum, the estimators'
    default) (``[triplet]``, ``[pair]``)."""

    species: tuple[str, ...]
    momentum: float = field(metadata=_quantity("momentum", positive=True))
    sweep_phase: float = field(metadata=_number(0.0, 1.0))
    nominal_momentum: float | None = field(
        default=None, metadata=_quantity("momentum", positive=True)
    )
    p_prior: float | None = field(default=None, metadata=_quantity("momentum", positive=True))

    @property
    def stated_momentum(self) -> float:
        """The momentum stated to fix the RF cycles: ``nominal_momentum``, else the true
        ``momentum``."""
        return self.momentum if self.nominal_momentum is None else self.nominal_momentum


@dataclass(frozen=True)
class Detector:
    """Photon detector and digitizer parameters (ns, mm; ``[detector]``)."""

    qe: float = field(default=0.25, metadata=_number(1e-3, 1.0))
    tts: float = field(default=10.0 * ps, metadata=_quantity("time"))
    spot_sigma: float = field(default=0.05 * mm, metadata=_quantity("length"))
    mcp_gain: float = field(default=2.0e5, metadata=_number(1e3, 1e8))
    record_length: float = field(default=64.0 * ns, metadata=_quantity("time"))
    pretrigger: float = field(default=45.0 * ns, metadata=_quantity("time"))


@dataclass(frozen=True)
class Systematics:
    """Inputs of the systematic uncertainties (``[systematics]``, see
    :mod:`rfpmt.chain.estimate`)."""

    radiator_model: float = field(default=0.1, metadata=_number(0.0, 1.0))
    phase_drift: float = field(default=0.0 * ps, metadata=_quantity("time"))
    line_velocity: float = field(default=0.001, metadata=_number(0.0, 0.5))


@dataclass(frozen=True)
class RunConfig:
    """A whole simulated calibration run (defaults: SpekC at MAMI).

    The plain fields are the ``[run]`` table; the dataclass fields are the other sections.

    Examples
    --------
    >>> config = RunConfig()
    >>> config.readout, config.particles
    ('resistive', 3000)
    >>> config.stage("pair").species
    ('e', 'pi')
    >>> config.jobs
    (('triplet', 'e+'), ('triplet', 'p'), ('triplet', 'd'), ('pair', 'e'), ('pair', 'pi'))
    """

    seed: int = field(default=1, metadata=_integer(0, 2**63 - 1))
    particles: int = field(default=3000, metadata=_integer(20, 10_000_000))
    flat_field: int = field(default=3000, metadata=_integer(600, 10_000_000))
    readout: Readout = field(default="resistive", metadata=_choice(Readout))
    radiator_correction: bool = True
    charge_division: ChargeDivision = field(default="linear", metadata=_choice(ChargeDivision))
    setup: Setup = field(default_factory=Setup, metadata=_SECTION)
    triplet: Stage = field(
        default_factory=lambda: Stage(("e+", "p", "d"), 800.0 * MeV, sweep_phase=0.85),
        metadata=_SECTION,
    )
    pair: Stage = field(
        default_factory=lambda: Stage(("e", "pi"), 133.0 * MeV, sweep_phase=0.13),
        metadata=_SECTION,
    )
    detector: Detector = field(default_factory=Detector, metadata=_SECTION)
    systematics: Systematics = field(default_factory=Systematics, metadata=_SECTION)

    def stage(self, name: StageName) -> Stage:
        """The stage ``name`` (``"triplet"`` or ``"pair"``).

        Raises
        ------
        ConfigError
            If ``name`` is not a stage.

        Examples
        --------
        >>> from hepunits import MeV
        >>> RunConfig().stage("triplet").momentum / MeV
        800.0
        """
        if name not in STAGES:
            msg = f"stage={name!r} is not known; valid: {list(STAGES)}"
            raise ConfigError(msg)
        stage: Stage = getattr(self, name)
        return stage

    @property
    def jobs(self) -> tuple[tuple[StageName, str], ...]:
        """The species runs ``(stage, species)`` in run order: the triplet's, then the pair's
        (the run of index ``i`` is seeded ``seed + 1 + i``)."""
        return tuple((name, s) for name in STAGES for s in self.stage(name).species)

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary for provenance and ``summary.json``.

        Quantities with a dimension are numbers in one unit per dimension, the unit in the
        key: ``length_mm``, ``rf_frequency_MHz``, ``tts_ns``, ``momentum_MeV`` (MeV/c); pure
        numbers and names keep their keys.

        Examples
        --------
        >>> plain = RunConfig().to_dict()
        >>> plain["setup"]["length_mm"], plain["pair"]["momentum_MeV"]
        (8530.0, 133.0)
        """
        plain = asdict(self)
        for name in _section_names():
            values = plain[name]
            for item in dataclasses.fields(getattr(self, name)):
                spec = _spec(item)
                if spec is not None and spec.dimension is not None:
                    suffix, unit, _ = _REPORT_UNITS[spec.dimension]
                    value = values.pop(item.name)
                    values[f"{item.name}_{suffix}"] = None if value is None else value / unit
        return plain


def _spec(item: dataclasses.Field[Any]) -> Validator | None:
    spec: Validator | None = item.metadata.get("spec")
    return spec


def _section_names() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(RunConfig) if f.metadata.get("section"))


def _reject(key: str, value: object, rule: str) -> NoReturn:
    """Raise the :class:`ConfigError` of ``key=value``, which breaks ``rule``."""
    msg = f"{key}={value!r} {rule}"
    raise ConfigError(msg)


def _value(key: str, value: object, item: dataclasses.Field[Any]) -> Any:
    """One value of the file checked against its field's spec (a bool without one)."""
    spec = _spec(item)
    if spec is None:
        if item.type == "bool":
            if not isinstance(value, bool):
                _reject(key, value, "must be true or false")
            return value
        return value  # the species, checked by their stage
    if spec.kind == "quantity":
        if not isinstance(value, str):
            rule = f"must be a string with a unit of {spec.dimension}, e.g. '1 {spec.unit}'"
            _reject(key, value, rule)
        try:
            return spec(value)
        except OptionError as error:
            msg = f"{key}={error}"
            raise ConfigError(msg) from None
    if spec.kind == "choice":
        if value not in spec.choices:
            _reject(key, value, f"is not known; valid: {list(spec.choices)}")
        return value
    if spec.kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int) or not spec.contains(value):
            _reject(key, value, f"must be an integer from {spec.low} to {spec.high}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        _reject(key, value, "must be a number")
    return float(check(value, key, spec))


_Section = TypeVar("_Section", Setup, Stage, Detector, Systematics, RunConfig)


def _section(table: Mapping[str, Any], name: str, default: _Section) -> _Section:
    """The keys of ``table`` checked by their fields' specs, over ``default``."""
    items = {f.name: f for f in dataclasses.fields(default) if not f.metadata.get("section")}
    values: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{name}.{key}"
        if key not in items:
            msg = f"unknown key {full!r}; valid: {sorted(items)}"
            raise ConfigError(msg)
        values[key] = _value(full, value, items[key])
    return replace(default, **values)


def _stage(table: object, name: StageName, default: Stage) -> Stage:
    if not isinstance(table, Mapping):
        _reject(name, table, "must be a table")
    stage = _section(table, name, default)
    species = stage.species
    count = len(default.species)
    listed = isinstance(species, list | tuple)
    if not (listed and len(species) == count and all(isinstance(s, str) for s in species)):
        _reject(f"{name}.species", species, f"must be a list of {count} species names")
    try:
        masses = [particle_mass(s) for s in species]
    except (ValueError, LookupError) as error:
        msg = f"{name}.species: {error}"
        raise ConfigError(msg) from None
    if name == "pair" and not masses[0] < masses[1]:
        _reject(f"{name}.species", species, "must be (light, heavy)")
    return replace(stage, species=tuple(species))  # a list from TOML


def _detector(table: Mapping[str, Any], readout: Readout) -> Detector:
    default = Detector()
    if readout == "delay-line":
        default = replace(default, record_length=DELAY_LINE_RECORD)
    elif readout == "pixel":
        default = replace(default, mcp_gain=PIXEL_MCP_GAIN)
    detector = _section(table, "detector", default)
    if not 0.0 < detector.pretrigger < detector.record_length:
        _reject("detector.pretrigger", detector.pretrigger / ns, "must lie inside the record (ns)")
    check_record(detector, readout)
    return detector


def check_record(detector: Detector, readout: Readout) -> None:
    """Check that the record holds the far end's pulse of a delay line (no-op otherwise).

    Raises
    ------
    ConfigError
        If ``record_length < pretrigger + line delay + RECORD_TAIL`` for ``"delay-line"``.
    """
    if readout != "delay-line":
        return
    # the CLI's parsers import this module; the delay-line model imports scipy.special
    from rfpmt.readout.delay_line import DelayLineRing  # noqa: PLC0415  # lazy: start-up time

    needed = detector.pretrigger + DelayLineRing().line_delay + RECORD_TAIL
    if detector.record_length < needed:
        _reject(
            "detector.record_length",
            detector.record_length / ns,
            f"is too short for the delay line; valid: >= {needed / ns:.1f} ns "
            "(pretrigger + line delay + 10 ns)",
        )


def from_mapping(table: Mapping[str, Any]) -> RunConfig:
    """Validate a parsed TOML mapping into a :class:`RunConfig`.

    Parameters
    ----------
    table : mapping
        Sections (``run``, ``setup``, ``triplet``, ``pair``, ``detector``, ``systematics``)
        of keys; quantities as strings with a unit.

    Returns
    -------
    RunConfig
        The defaults (for the chosen readout) with the given keys.

    Raises
    ------
    ConfigError
        For an unknown section or key, a wrong type, a wrong unit or an impossible value;
        the message names the key, the value and what is allowed.

    Examples
    --------
    >>> from hepunits import m
    >>> config = from_mapping({"run": {"readout": "pixel"}, "setup": {"length": "5 m"}})
    >>> config.readout, config.setup.length / m, config.detector.mcp_gain
    ('pixel', 5.0, 30000.0)
    >>> from_mapping({"run": {"particles": 5}})
    Traceback (most recent call last):
    ...
    rfpmt.core.errors.ConfigError: run.particles=5 must be an integer from 20 to 10000000
    """
    sections = {"run", *_section_names()}
    for name, value in table.items():
        if name not in sections:
            msg = f"unknown section {name!r}; valid: {sorted(sections)}"
            raise ConfigError(msg)
        if not isinstance(value, Mapping):
            _reject(name, value, "must be a table")
    config = _section(table.get("run", {}), "run", RunConfig())
    default_setup = config.setup
    if config.readout == "pixel":
        default_setup = replace(default_setup, particle_spacing=PIXEL_PARTICLE_SPACING)
    return replace(
        config,
        setup=_section(table.get("setup", {}), "setup", default_setup),
        triplet=_stage(table.get("triplet", {}), "triplet", config.triplet),
        pair=_stage(table.get("pair", {}), "pair", config.pair),
        detector=_detector(table.get("detector", {}), config.readout),
        systematics=_section(table.get("systematics", {}), "systematics", Systematics()),
    )


def from_dict(plain: Mapping[str, Any]) -> RunConfig:
    """The configuration of :meth:`RunConfig.to_dict` (e.g. a file's ``config_json``).

    Parameters
    ----------
    plain : mapping
        The ``[run]`` keys at the top, the sections as mappings; quantities as numbers in the
        unit their key ends with (``length_mm``, ``rf_frequency_MHz``, ``momentum_MeV``).

    Returns
    -------
    RunConfig
        Validated by :func:`from_mapping`, as a TOML file would be.

    Raises
    ------
    ConfigError
        For what :func:`from_mapping` refuses, and a quantity's key without its unit.

    Examples
    --------
    >>> config = RunConfig(particles=500)
    >>> from_dict(config.to_dict()) == config
    True
    """
    sections = _section_names()
    suffixes = {f"_{suffix}": text for suffix, _, text in _REPORT_UNITS.values()}
    table: dict[str, Any] = {"run": {}}
    for key, value in plain.items():
        if key in sections and not isinstance(value, Mapping):
            table[key] = value  # refused by from_mapping as not a table
        elif key in sections:
            values: dict[str, Any] = {}
            for name, item in value.items():
                end = next((end for end in suffixes if name.endswith(end)), None)
                if end is None:
                    values[name] = list(item) if isinstance(item, list | tuple) else item
                elif item is not None:  # None: the default (the truth, no prior)
                    values[name.removesuffix(end)] = f"{item!r} {suffixes[end]}"
            table[key] = values
        else:
            table["run"][key] = value
    return from_mapping(table)


def load(path: PathLike) -> RunConfig:
    """Read and validate a run configuration file (TOML).

    Parameters
    ----------
    path : path-like
        The TOML file (UTF-8), see the module notes.

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigError
        If the file cannot be read, is not TOML or does not validate.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = Path(folder) / "run.toml"
    ...     _ = path.write_text('[run]\\nseed = 7\\n[pair]\\nmomentum = "400 MeV/c"\\n')
    ...     config = load(path)
    >>> config.seed, config.to_dict()["pair"]["momentum_MeV"]
    (7, 400.0)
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
