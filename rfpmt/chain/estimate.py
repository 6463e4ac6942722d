r"""Estimation of a stage from the reconstructed phases: cycles, then the triplet's path ``L``
or the pair's momentum with that ``L``, with statistical and systematic errors.

Systematic uncertainties and how each is estimated:

``radiator_model``
    The radiator delays subtracted come from a model; their uncertainty is taken as the
    configured fraction (default 10 %) of each species' delay; the estimate is repeated with
    the delays scaled by ``1 + fraction`` and the shift is the systematic.
``phase_drift``
    A constant phase reference (sweep phase) cancels in every time difference; what does not
    cancel is a drift of the reference between the runs of the species. Each species' time in
    turn is shifted by the configured drift (default 0.5 ps); the shifts add in quadrature.
``charge_division`` (resistive ring)
    With the linear charge division, the ballistic deficit of the DSP's finite integration
    window (:func:`rfpmt.readout.charge_window.window_fraction_bias`, per record): the mean
    bias of each species is applied as a time offset to all species at once and the shift
    of the result is the systematic (the model is not used as a correction). With
    ``"flat-field"``, the phases reconstructed with the calibrations of each half of the
    uniform run: half the difference of the two results.
``line_velocity`` (delay line)
    A relative error ``systematics.line_velocity`` of the signal speed moves a species at line
    position ``u`` by that fraction of ``u - 1/2`` turns; all species are shifted at once and
    the shift of the result is the systematic.
``ellipse_fit`` (pixel)
    The phases with the ellipses fitted to each half of the uniform run: half the difference
    of the two results.
``rf_removal`` (waveform readouts), ``centroid`` (pixel)
    The phases of an alternative reconstruction (the DSP's RF fit instead of the notch; the
    unweighted cluster centroid): the shift of the result.

Units are hepunits: MeV, mm, ns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from rfpmt.calib.estimators import PairEstimate, TripletEstimate, estimate_pair, estimate_triplet
from rfpmt.chain.config import RunConfig, StageName
from rfpmt.chain.photons import STAGE_RADIATORS
from rfpmt.chain.records import StageResult
from rfpmt.core.errors import ConfigError
from rfpmt.core.typing import FloatArray
from rfpmt.readout.radiator import species_delay

__all__ = ["ALTERNATIVE_SYSTEMATIC", "POSITION_SYSTEMATIC", "Halves", "estimate_stage"]

POSITION_SYSTEMATIC = {"delay-line": "line_velocity", "pixel": "ellipse_fit"}
"""Name of the position systematic by readout (``charge_division`` for the resistive ring)."""
ALTERNATIVE_SYSTEMATIC = {"pixel": "centroid"}
"""Name of the alternative-reconstruction systematic by readout (``rf_removal`` otherwise)."""

Halves = tuple[Mapping[str, FloatArray], Mapping[str, FloatArray]]
"""Phases by species with the calibrations of the two halves of the uniform run."""
_Solver = Callable[[Mapping[str, FloatArray], Mapping[str, float] | None], float]
"""The stage's quantity from phases by species and extra time offsets (ns) by species."""


def _systematics(
    solve: _Solver,
    phases: Mapping[str, FloatArray],
    halves: Halves | None,
    delays: Mapping[str, float],
    config: RunConfig,
    position_offsets: Mapping[str, float] | None,
    alternative: Mapping[str, FloatArray] | None,
) -> dict[str, float]:
    central = solve(phases, None)
    model = config.systematics.radiator_model
    radiator = abs(solve(phases, {k: model * v for k, v in delays.items()}) - central)
    drift = math.sqrt(
        sum(
            (solve(phases, {name: config.systematics.phase_drift}) - central) ** 2
            for name in phases
        )
    )
    if halves is not None:
        position = abs(solve(halves[0], None) - solve(halves[1], None)) / 2.0
    elif position_offsets is not None:
        position = abs(solve(phases, position_offsets) - central)
    else:
        position = 0.0
    name = POSITION_SYSTEMATIC.get(config.readout, "charge_division")
    out = {"radiator_model": radiator, "phase_drift": drift, name: position}
    if alternative is not None:
        method = ALTERNATIVE_SYSTEMATIC.get(config.readout, "rf_removal")
        out[method] = abs(solve(alternative, None) - central)
    return out


def estimate_stage(
    name: StageName,
    phases: Mapping[str, FloatArray],
    halves: Halves | None,
    config: RunConfig,
    *,
    length: float | None = None,
    length_error: float = 0.0,
    position_offsets: Mapping[str, float] | None = None,
    alternative: Mapping[str, FloatArray] | None = None,
) -> StageResult:
    """The path ``L`` (triplet) or the momentum (pair) of a stage, with its errors.

    Parameters
    ----------
    name : {"triplet", "pair"}
        The stage of ``config`` (species, momentum, radiator).
    phases : mapping of str to ndarray
        Reconstructed phases (turns) by species.
    halves : tuple of two mappings, or None
        The same phases with the calibrations of the two halves of the uniform run; they give
        the position systematic where the run has them.
    config : RunConfig
        The run (RF period, nominal path, radiator correction, systematics).
    length, length_error : float
        The pair's path and its error (mm), from the triplet; required for the pair. The
        pair's statistical uncertainty includes the path's.
    position_offsets : mapping of str to float, optional
        Without ``halves``: the modelled time biases (ns) of the positions per species
        (ballistic deficit or line speed), for the position systematic.
    alternative : mapping of str to ndarray, optional
        The phases of the alternative reconstruction (``rf_removal`` or ``centroid``
        systematic; none without them).

    Returns
    -------
    StageResult
        ``quantity`` ``"length"`` (mm) for the triplet, ``"p"`` (MeV) for the pair; the
        systematics of the module notes.

    Raises
    ------
    ConfigError
        If ``name`` is ``"pair"`` and ``length`` is not given.
    """
    if name == "pair" and length is None:
        msg = "the pair stage needs the triplet's path: length=None"
        raise ConfigError(msg)
    path = 0.0 if length is None else length
    stage = config.stage(name)
    delay = species_delay(STAGE_RADIATORS[name])
    used_delay = delay if config.radiator_correction else None
    period = 1.0 / config.setup.rf_frequency

    def solve(
        values: Mapping[str, FloatArray], offsets: Mapping[str, float] | None
    ) -> TripletEstimate | PairEstimate:
        if name == "triplet":
            return estimate_triplet(
                values,
                (stage.species[0], stage.species[1], stage.species[2]),
                period=period,
                p_nominal=stage.momentum,
                length_nominal=config.setup.length,
                time_offsets=offsets,
                species_delay=used_delay,
            )
        return estimate_pair(
            values,
            (stage.species[0], stage.species[1]),
            path,
            period=period,
            p_nominal=stage.momentum,
            time_offsets=offsets,
            length_error=length_error,
            species_delay=used_delay,
        )

    def measured(estimate: TripletEstimate | PairEstimate) -> tuple[float, float]:
        if isinstance(estimate, TripletEstimate):
            return estimate.length, estimate.length_error
        return estimate.p, estimate.p_error

    estimate = solve(phases, None)
    value, stat = measured(estimate)
    systematics = _systematics(
        lambda v, o: float(measured(solve(v, o))[0]),
        phases,
        halves,
        {s: delay(s, stage.momentum) for s in stage.species},
        config,
        position_offsets,
        alternative,
    )
    quantity, truth = (
        ("length", config.setup.length) if name == "triplet" else ("p", stage.momentum)
    )
    return StageResult(name, quantity, value, stat, truth, systematics, estimate)
