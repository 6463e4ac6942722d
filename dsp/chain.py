"""Processing-chain configuration: TOML with units, validated strictly, resolved to samples.

A chain is read from a TOML file, a dict of the same layout, or taken as a :class:`Chain`; what
is given is merged over :file:`default_chain.toml` (section by section; a given ``shaping`` list
replaces the default one). Every time or frequency is a string with a unit (``"3 ns"``,
``"612.25 MHz"``). Unknown keys, wrong units and impossible values raise
:class:`~rfpmt.dsp.errors.ChainConfigError` naming the key (``hits.arm``, ``shaping[0].order``).

:func:`resolve` turns a chain into the numbers the kernels take for one sample spacing and
record length: sections, sample counts and an :class:`~rfpmt.dsp.analysis.AnalysisParams`,
with the ``"auto"`` noise floor of :func:`quantisation_floor` for integer records.
:func:`shape_rows` runs the chain's shaping stages along rows (the composable tier).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.core.errors import UnitError
from rfpmt.core.typing import FloatArray
from rfpmt.core.units import parse_quantity
from rfpmt.dsp.analysis import AnalysisParams
from rfpmt.dsp.errors import ChainConfigError
from rfpmt.dsp.rf_removal import rf_basis
from rfpmt.dsp.shaping import (
    crrc_sos,
    crrc_stages,
    moving_average,
    notch_sos,
    pole_zero_sos,
    sosfilt,
    trapezoid,
)

_TOP = {"polarity", "precision", "engine", "block", "threads", "baseline", "rf", "shaping"}
_TOP |= {"hits", "timing", "saturation"}
_SECTIONS: dict[str, set[str]] = {
    "baseline": {"start", "stop", "estimator"},
    "rf": {"method", "frequency", "threshold", "guard_before", "guard_after", "quality"},
    "hits": {"arm", "disarm", "noise_floor", "min_gap", "prominence", "pre", "post", "max_hits"},
    "timing": {
        "method",
        "fraction",
        "interpolation",
        "peak",
        "threshold",
        "walk_coefficient",
        "walk_exponent",
    },
    "saturation": {"low", "high"},
}
_STAGES: dict[str, set[str]] = {
    "crrc": {"tau_diff", "tau_int", "order"},
    "sos": {"sos"},
    "pole_zero": {"tau"},
    "moving_average": {"length"},
    "trapezoid": {"rise", "flat"},
}


@dataclasses.dataclass(frozen=True)
class Stage:
    """One shaping stage: ``kind`` (a key of the stage table) and its validated parameters.

    Times are in ns (hepunits); ``sos`` holds the rows of a ``sos`` stage.
    """

    kind: str
    params: dict[str, float] = dataclasses.field(default_factory=dict)
    sos: tuple[tuple[float, ...], ...] = ()


@dataclasses.dataclass(frozen=True)
class Chain:
    """A validated processing chain (times in ns, frequencies in 1/ns, hepunits).

    ``noise_floor`` is None for ``"auto"`` (see :func:`resolve`).
    """

    polarity: int
    precision: str
    engine: str
    block: int
    threads: int
    baseline_start: float
    baseline_stop: float
    estimator: str
    rf_method: str
    rf_frequency: float
    rf_threshold: float
    rf_guard_before: float
    rf_guard_after: float
    rf_quality: float
    shaping: tuple[Stage, ...]
    arm: float
    disarm: float
    noise_floor: float | None
    min_gap: float
    prominence: float
    pre: float
    post: float
    max_hits: int
    timing_method: str
    fraction: float
    interpolation: str
    peak: str
    le_threshold: float
    walk_coefficient: float
    walk_exponent: float
    saturation: tuple[float, float] | None
    source: dict[str, Any] = dataclasses.field(compare=False, repr=False, default_factory=dict)
    """The merged TOML-level configuration, for provenance."""

    @property
    def fusable(self) -> bool:
        """True when every shaping stage is recursive (the fused kernel can run it)."""
        return all(stage.kind in {"crrc", "sos", "pole_zero"} for stage in self.shaping)

    def replace(self, **changes: Any) -> Chain:
        """Return a copy with some fields changed (e.g. ``saturation`` from a file)."""
        source = dict(self.source)
        if "polarity" in changes:
            source["polarity"] = changes["polarity"]
        if "saturation" in changes and changes["saturation"] is not None:
            low, high = changes["saturation"]
            source["saturation"] = {"low": low, "high": high}
        return dataclasses.replace(self, source=source, **changes)


@dataclasses.dataclass(frozen=True)
class Resolved:
    """A chain resolved for one sample spacing and record length (kernel inputs)."""

    dt: float
    n_samples: int
    sign: float
    pre_start: int
    pre_stop: int
    robust: bool
    rf_fit: bool
    cos_t: npt.NDArray[np.float64]
    sin_t: npt.NDArray[np.float64]
    rf_threshold: float
    guard_before: int
    guard_after: int
    rf_sos: npt.NDArray[np.float64]
    shaping_sos: npt.NDArray[np.float64]
    shaping_stages: npt.NDArray[np.float64]
    """``(n_stages, 3)``: the shaping as first-order stages ``[b0, b1, a1]``
    (:func:`first_order_stages`), or no rows where a stage has a second-order section."""
    analysis: AnalysisParams
    max_hits: int


def default_chain_text() -> str:
    """The text of the built-in :file:`default_chain.toml`."""
    return resources.files("rfpmt.dsp").joinpath("default_chain.toml").read_text()


@functools.cache
def _default_tables() -> dict[str, Any]:
    """The built-in chain parsed, once per process (parsing costs more than a
    :func:`find_pulses <rfpmt.dsp.pulses.find_pulses>` call on one waveform); callers get
    deep copies (:func:`load_chain`)."""
    return tomllib.loads(default_chain_text())


def load_chain(config: Chain | Mapping[str, Any] | str | os.PathLike[str] | None = None) -> Chain:
    """Validate a chain configuration merged over the defaults.

    Parameters
    ----------
    config : Chain, mapping, path or None
        A :class:`Chain` (returned as is), a dict of the TOML layout, or the path of a TOML
        file; ``None`` gives the default chain.

    Returns
    -------
    Chain

    Raises
    ------
    ChainConfigError
        Unknown key, wrong unit, impossible value or unreadable file (the message names it).
    """
    if isinstance(config, Chain):
        return config
    defaults = copy.deepcopy(_default_tables())  # the merged tables become Chain.source
    if config is None:
        given: Mapping[str, Any] = {}
    elif isinstance(config, Mapping):
        given = config
    else:
        path = Path(config)
        try:
            given = tomllib.loads(path.read_text())
        except OSError as error:
            msg = f"chain configuration {os.fspath(path)!r} cannot be read: {error}"
            raise ChainConfigError(msg) from error
        except tomllib.TOMLDecodeError as error:
            msg = f"chain configuration {os.fspath(path)!r} is not valid TOML: {error}"
            raise ChainConfigError(msg) from error
    unknown = set(given) - _TOP
    if unknown:
        msg = f"unknown key(s) {sorted(unknown)} in chain configuration; known: {sorted(_TOP)}"
        raise ChainConfigError(msg)
    merged: dict[str, Any] = dict(defaults)
    for key, value in given.items():
        if key in _SECTIONS:
            if not isinstance(value, Mapping):
                msg = f"{key} must be a table (section), got {value!r}"
                raise ChainConfigError(msg)
            merged[key] = {**defaults.get(key, {}), **value}
        else:
            merged[key] = value
    return _build(merged)


def _build(c: dict[str, Any]) -> Chain:
    for section, allowed in _SECTIONS.items():
        extra = set(c.get(section, {})) - allowed
        if extra:
            msg = f"unknown key(s) {sorted(extra)} in [{section}]; known: {sorted(allowed)}"
            raise ChainConfigError(msg)
    b, rf, hits, timing = c["baseline"], c["rf"], c["hits"], c["timing"]
    polarity = _integer(c["polarity"], "polarity")
    if polarity not in (-1, 1):
        msg = f"polarity={polarity!r} must be -1 (negative pulses) or +1"
        raise ChainConfigError(msg)
    start = _time(b["start"], "baseline.start", minimum=0.0)
    stop = _time(b["stop"], "baseline.stop", minimum=0.0)
    if not stop > start:
        msg = f"baseline.stop={b['stop']!r} must lie after baseline.start={b['start']!r}"
        raise ChainConfigError(msg)
    arm = _number(hits["arm"], "hits.arm", low=0.0)
    disarm = _number(hits["disarm"], "hits.disarm", low=0.0)
    if disarm > arm:
        msg = f"hits.disarm={disarm!r} must not exceed hits.arm={arm!r} (hysteresis)"
        raise ChainConfigError(msg)
    saturation = None
    if "saturation" in c:
        low = _number(c["saturation"].get("low", -math.inf), "saturation.low")
        high = _number(c["saturation"].get("high", math.inf), "saturation.high")
        if not high > low:
            msg = f"saturation.high={high!r} must exceed saturation.low={low!r}"
            raise ChainConfigError(msg)
        saturation = (low, high)
    shaping = c["shaping"]
    if not isinstance(shaping, list):
        msg = f"shaping must be an array of tables ([[shaping]]), got {shaping!r}"
        raise ChainConfigError(msg)
    return Chain(
        polarity=polarity,
        precision=_choice(c["precision"], "precision", ("float32", "float64")),
        engine=_choice(c["engine"], "engine", ("fused", "composable")),
        block=_integer(c["block"], "block", 0, 4096),
        threads=_integer(c["threads"], "threads", 0, 1024),
        baseline_start=start,
        baseline_stop=stop,
        estimator=_choice(b["estimator"], "baseline.estimator", ("mean", "median")),
        rf_method=_choice(rf["method"], "rf.method", ("fit", "notch", "none")),
        rf_frequency=_quantity(rf["frequency"], "frequency", "rf.frequency", 0.0),
        rf_threshold=_number(rf["threshold"], "rf.threshold", low=0.0),
        rf_guard_before=_time(rf["guard_before"], "rf.guard_before", minimum=0.0),
        rf_guard_after=_time(rf["guard_after"], "rf.guard_after", minimum=0.0),
        rf_quality=_number(rf["quality"], "rf.quality", low=0.0),
        shaping=tuple(_stage(stage, index) for index, stage in enumerate(shaping)),
        arm=arm,
        disarm=disarm,
        noise_floor=_noise_floor(hits["noise_floor"]),
        min_gap=_time(hits["min_gap"], "hits.min_gap", minimum=0.0),
        prominence=_number(hits["prominence"], "hits.prominence", low=0.0),
        pre=_time(hits["pre"], "hits.pre", minimum=0.0),
        post=_time(hits["post"], "hits.post", minimum=0.0),
        max_hits=_integer(hits["max_hits"], "hits.max_hits", 1, 1024),
        timing_method=_choice(timing["method"], "timing.method", ("cfd", "leading_edge")),
        fraction=_number(timing["fraction"], "timing.fraction", low=0.0, high=1.0),
        interpolation=_choice(timing["interpolation"], "timing.interpolation", ("linear", "cubic")),
        peak=_choice(timing["peak"], "timing.peak", ("parabola", "sample")),
        le_threshold=_number(timing["threshold"], "timing.threshold", low=0.0),
        walk_coefficient=_time(timing["walk_coefficient"], "timing.walk_coefficient"),
        walk_exponent=_number(timing["walk_exponent"], "timing.walk_exponent"),
        saturation=saturation,
        source=c,
    )


def _stage(stage: Any, index: int) -> Stage:
    where = f"shaping[{index}]"
    if not isinstance(stage, Mapping) or "type" not in stage:
        msg = f"{where} must be a table with a 'type' key, got {stage!r}"
        raise ChainConfigError(msg)
    kind = _choice(stage["type"], f"{where}.type", tuple(_STAGES))
    extra = set(stage) - _STAGES[kind] - {"type"}
    missing = _STAGES[kind] - set(stage)
    if extra or missing:
        msg = (
            f"{where} (type {kind!r}): unknown key(s) {sorted(extra)}, missing key(s) "
            f"{sorted(missing)}; a {kind} stage takes {sorted(_STAGES[kind])}"
        )
        raise ChainConfigError(msg)
    if kind == "crrc":
        tau_diff = stage["tau_diff"]
        params = {
            "tau_diff": math.inf
            if tau_diff == "inf"
            else _time(tau_diff, f"{where}.tau_diff", minimum=0.0, strict=True),
            "tau_int": _time(stage["tau_int"], f"{where}.tau_int", minimum=0.0, strict=True),
            "order": float(_integer(stage["order"], f"{where}.order", 0, 8)),
        }
        return Stage(kind, params)
    if kind == "sos":
        rows = stage["sos"]
        ok = isinstance(rows, list) and rows and all(isinstance(r, list) for r in rows)
        array = np.asarray(rows, dtype=float) if ok else np.zeros((0, 0))
        if not ok or array.ndim != 2 or array.shape[1] != 6 or not np.all(np.isfinite(array)):
            msg = f"{where}.sos must be a list of rows [b0, b1, b2, a0, a1, a2], got {rows!r}"
            raise ChainConfigError(msg)
        if np.any(array[:, 3] == 0):
            msg = f"{where}.sos: a0 (column 3) must be non-zero in every row, got {rows!r}"
            raise ChainConfigError(msg)
        array = array / array[:, 3:4]
        return Stage(kind, sos=tuple(tuple(float(v) for v in row) for row in array))
    if kind == "pole_zero":
        return Stage(kind, {"tau": _time(stage["tau"], f"{where}.tau", minimum=0.0, strict=True)})
    if kind == "moving_average":
        return Stage(
            kind, {"length": _time(stage["length"], f"{where}.length", minimum=0.0, strict=True)}
        )
    return Stage(
        kind,
        {
            "rise": _time(stage["rise"], f"{where}.rise", minimum=0.0, strict=True),
            "flat": _time(stage["flat"], f"{where}.flat", minimum=0.0),
        },
    )


def _quantity(value: Any, dimension: str, name: str, minimum: float | None) -> float:
    if not isinstance(value, str):
        msg = f"{name}={value!r} must be a string with a unit of {dimension} (e.g. '3 ns')"
        raise ChainConfigError(msg)
    try:
        number = parse_quantity(value, dimension, name=name)
    except UnitError as error:
        raise ChainConfigError(str(error)) from None
    if minimum is not None and not number > minimum:
        msg = f"{name}={value!r} must be positive"
        raise ChainConfigError(msg)
    return number


def _time(value: Any, name: str, minimum: float | None = None, strict: bool = False) -> float:
    number = _quantity(value, "time", name, None)
    if minimum is not None and (number < minimum or (strict and number == minimum)):
        relation = ">" if strict else ">="
        msg = f"{name}={value!r} must be {relation} {minimum} ns"
        raise ChainConfigError(msg)
    return number


def _number(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    inclusive: bool = False,
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        msg = f"{name}={value!r} must be a number"
        raise ChainConfigError(msg)
    number = float(value)
    below = low is not None and (number < low if inclusive else number <= low)
    above = high is not None and number >= high
    if below or above:
        bound = "[" if inclusive else "("
        msg = f"{name}={value!r} must lie in {bound}{low}, {high if high is not None else 'inf'})"
        raise ChainConfigError(msg)
    return number


def _noise_floor(value: Any) -> float | None:
    """``"auto"`` (None: the quantisation noise for integer samples) or a number >= 0."""
    if value == "auto":
        return None
    if isinstance(value, str):
        msg = f'hits.noise_floor={value!r} must be "auto" or a number >= 0 (input units)'
        raise ChainConfigError(msg)
    return _number(value, "hits.noise_floor", low=0.0, inclusive=True)


def shape_rows(chain: Chain, dt: float, y: FloatArray) -> FloatArray:
    """Run the shaping stages of ``chain`` along the rows of ``y`` (float64, composable tier).

    Parameters
    ----------
    chain : Chain
    dt : float
        Sample spacing (ns).
    y : ndarray of float, shape (n_waveforms, n_samples)

    Returns
    -------
    ndarray of float, shape (n_waveforms, n_samples)
    """
    for stage in chain.shaping:
        if stage.kind == "moving_average":
            y = moving_average(y, max(1, round(stage.params["length"] / dt)))
        elif stage.kind == "trapezoid":
            rise = max(1, round(stage.params["rise"] / dt))
            y = trapezoid(y, rise, round(stage.params["flat"] / dt))
        else:
            y = sosfilt(stage_sos(stage, dt), y)
    return y


QUANTISATION_RMS = math.sqrt(1.0 / 12.0)
"""RMS of the rounding error of integer samples (LSB): the least noise an ADC record has."""


def quantisation_floor(chain: Chain, dt: float, n_samples: int) -> float:
    """Shaped RMS of the quantisation noise: :data:`QUANTISATION_RMS` times the noise gain.

    The noise gain is the root of the sum of squares of the impulse response of the notch (if
    any) and the shaping stages over the record (white noise of unit RMS in, RMS out). This is
    the ``"auto"`` noise floor of integer records, so that a record without noise (a
    synthetic test pulse, a quiet channel) still gets thresholds of a few LSB.
    """
    impulse: FloatArray = np.zeros((1, n_samples))
    impulse[0, 0] = 1.0
    if chain.rf_method == "notch":
        impulse = sosfilt(notch_sos(chain.rf_frequency, chain.rf_quality, dt), impulse)
    response = shape_rows(chain, dt, impulse)
    return QUANTISATION_RMS * float(np.sqrt(np.sum(response**2)))


def _integer(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f"{name}={value!r} must be an integer"
        raise ChainConfigError(msg)
    if (low is not None and value < low) or (high is not None and value > high):
        msg = f"{name}={value!r} must lie in [{low}, {high}]"
        raise ChainConfigError(msg)
    return value


def _choice(value: Any, name: str, options: tuple[str, ...]) -> str:
    if value not in options:
        msg = f"{name}={value!r} must be one of {list(options)}"
        raise ChainConfigError(msg)
    return str(value)


def stage_sos(stage: Stage, dt: float) -> npt.NDArray[np.float64]:
    """Second-order sections of a recursive stage (``crrc``, ``sos``, ``pole_zero``)."""
    if stage.kind == "crrc":
        p = stage.params
        return crrc_sos(p["tau_diff"], p["tau_int"], int(p["order"]), dt)
    if stage.kind == "pole_zero":
        return pole_zero_sos(stage.params["tau"], dt)
    if stage.kind == "sos":
        return np.array(stage.sos, dtype=np.float64).reshape(-1, 6)
    msg = f"shaping stage {stage.kind!r} is not recursive; it has no second-order sections"
    raise ChainConfigError(msg)


def first_order_stages(stage: Stage, dt: float) -> npt.NDArray[np.float64] | None:
    """First-order stages ``[b0, b1, a1]`` of a recursive stage, or None where it has a
    second-order section (``b2`` or ``a2`` not 0).

    Equal, multiplied out, to :func:`stage_sos` (``crrc`` before its stages are paired).
    """
    if stage.kind == "crrc":
        p = stage.params
        return crrc_stages(p["tau_diff"], p["tau_int"], int(p["order"]), dt)
    sos = stage_sos(stage, dt)
    if np.any(sos[:, 2] != 0.0) or np.any(sos[:, 5] != 0.0):
        return None
    return sos[:, [0, 1, 4]]


def _samples(value: float, dt: float, name: str, n_samples: int) -> int:
    count = round(value / dt)
    if count > n_samples:
        msg = (
            f"{name}={value:g} ns is {count} samples, beyond the record of {n_samples} samples "
            f"of {dt:g} ns"
        )
        raise ChainConfigError(msg)
    return int(count)


def resolve(
    chain: Chain,
    dt: float,
    n_samples: int,
    saturation: tuple[float, float],
    *,
    quantised: bool = False,
) -> Resolved:
    """Resolve a chain for one sample spacing and record length.

    Parameters
    ----------
    chain : Chain
    dt : float
        Sample spacing (ns).
    n_samples : int
        Samples per waveform.
    saturation : (float, float)
        Raw values counted as saturated when the chain sets none (e.g. the dtype limits).
    quantised : bool
        Integer samples (ADC codes): the ``"auto"`` noise floor is then their quantisation
        noise after shaping (:func:`quantisation_floor`), else zero.

    Returns
    -------
    Resolved

    Raises
    ------
    ChainConfigError
        If a window lies outside the record or the RF frequency is above Nyquist.
    """
    if not (math.isfinite(dt) and dt > 0):
        msg = f"dt={dt!r} must be a positive sample spacing (ns)"
        raise ChainConfigError(msg)
    pre_start = _samples(chain.baseline_start, dt, "baseline.start", n_samples)
    pre_stop = _samples(chain.baseline_stop, dt, "baseline.stop", n_samples)
    if pre_stop - pre_start < 4:
        msg = (
            f"baseline window [{chain.baseline_start:g}, {chain.baseline_stop:g}] ns holds "
            f"{pre_stop - pre_start} samples of {dt:g} ns; it needs at least 4"
        )
        raise ChainConfigError(msg)
    rf_fit = chain.rf_method == "fit"
    if chain.rf_method != "none" and not chain.rf_frequency < 0.5 / dt:
        msg = (
            f"rf.frequency={chain.rf_frequency:g} (1/ns) must be below the Nyquist frequency "
            f"{0.5 / dt:g} of dt={dt:g} ns"
        )
        raise ChainConfigError(msg)
    if rf_fit:
        cos_t, sin_t = rf_basis(n_samples, dt, chain.rf_frequency)
    else:
        cos_t = sin_t = np.zeros(n_samples)
    if chain.rf_method == "notch":
        rf_sos = notch_sos(chain.rf_frequency, chain.rf_quality, dt)
    else:
        rf_sos = np.zeros((0, 6))
    recursive = [stage_sos(stage, dt) for stage in chain.shaping] if chain.fusable else []
    shaping_sos = np.concatenate(recursive) if recursive else np.zeros((0, 6))
    stages = [first_order_stages(stage, dt) for stage in chain.shaping] if chain.fusable else []
    first_order = [part for part in stages if part is not None]
    if first_order and len(first_order) == len(stages):
        shaping_stages = np.concatenate(first_order)
    else:
        shaping_stages = np.zeros((0, 3))
    low, high = chain.saturation if chain.saturation is not None else saturation
    timing_dt = chain.walk_coefficient / dt
    if chain.noise_floor is not None:
        noise_floor = chain.noise_floor
    else:
        noise_floor = quantisation_floor(chain, dt, n_samples) if quantised else 0.0
    analysis = AnalysisParams(
        arm=chain.arm,
        disarm=chain.disarm,
        noise_floor=noise_floor,
        min_gap=_samples(chain.min_gap, dt, "hits.min_gap", n_samples),
        prominence=chain.prominence,
        pre=_samples(chain.pre, dt, "hits.pre", n_samples),
        post=_samples(chain.post, dt, "hits.post", n_samples),
        leading_edge=chain.timing_method == "leading_edge",
        fraction=chain.fraction,
        cubic=chain.interpolation == "cubic",
        parabola=chain.peak == "parabola",
        le_threshold=chain.le_threshold,
        walk_coefficient=timing_dt,
        walk_exponent=chain.walk_exponent,
        sat_low=float(low),
        sat_high=float(high),
    )
    return Resolved(
        dt=dt,
        n_samples=n_samples,
        sign=float(chain.polarity),
        pre_start=pre_start,
        pre_stop=pre_stop,
        robust=chain.estimator == "median",
        rf_fit=rf_fit,
        cos_t=cos_t,
        sin_t=sin_t,
        rf_threshold=chain.rf_threshold,
        guard_before=round(chain.rf_guard_before / dt),
        guard_after=round(chain.rf_guard_after / dt),
        rf_sos=rf_sos,
        shaping_sos=shaping_sos,
        shaping_stages=shaping_stages,
        analysis=analysis,
        max_hits=chain.max_hits,
    )
