"""The current estimate of a run being watched: the chain's stage solvers on the phases read
so far (flight-time differences with their RF cycles, the triplet's path, the pair's
momentum), with their statistical errors.

Units are hepunits: MeV, mm, ns; the returned numbers carry their unit in the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hepunits import MeV, mm, ps

from rfpmt.calib.errors import CalibError
from rfpmt.calib.estimators import PairEstimate, TripletEstimate
from rfpmt.chain.config import RunConfig, StageName
from rfpmt.chain.estimate import stage_solver
from rfpmt.core.typing import FloatArray

MIN_ROWS = 2
"""Phases a species needs before its stage is solved (a standard error needs two)."""


def _waiting(config: RunConfig, stage: StageName, phases: Mapping[str, FloatArray]) -> str:
    short = [s for s in config.stage(stage).species if len(phases.get(s, ())) < MIN_ROWS]
    return f"waiting for {', '.join(short)}" if short else ""


def _triplet(estimate: TripletEstimate) -> dict[str, Any]:
    reference, first, second = estimate.species
    return {
        "dt": {
            f"{first}-{reference}": {
                "value_ps": estimate.dt1 / ps,
                "error_ps": estimate.dt1_error / ps,
            },
            f"{second}-{reference}": {
                "value_ps": estimate.dt2 / ps,
                "error_ps": estimate.dt2_error / ps,
            },
        },
        "length_mm": estimate.length / mm,
        "length_error_mm": estimate.length_error / mm,
        "p_MeV": estimate.p / MeV,
        "p_error_MeV": estimate.p_error / MeV,
        "cycles": list(estimate.cycles),
        "cycle_margin": estimate.cycle_margin,
    }


def _pair(estimate: PairEstimate) -> dict[str, Any]:
    light, heavy = estimate.species
    return {
        "dt": {
            f"{heavy}-{light}": {"value_ps": estimate.dt / ps, "error_ps": estimate.dt_error / ps}
        },
        "p_MeV": estimate.p / MeV,
        "p_error_MeV": estimate.p_error / MeV,
        "length_mm": estimate.length / mm,
        "cycles": list(estimate.cycles),
        "cycle_margin": estimate.cycle_margin,
    }


def current_estimates(
    config: RunConfig, phases: Mapping[str, Mapping[str, FloatArray]]
) -> dict[str, dict[str, Any]]:
    """Solve each stage of ``config`` whose species all have phases.

    Parameters
    ----------
    config : RunConfig
        The run (from its files' ``config_json``): RF period, stated kinematics and priors
        that fix the cycles, radiator correction.
    phases : mapping
        Stage -> species (the configuration's names) -> phases read so far (turns, shape
        (n,)); missing species are allowed.

    Returns
    -------
    dict
        Per stage (``"triplet"``, ``"pair"``) either the estimate (``dt`` per species
        difference ``"<species>-<reference>"`` with ``value_ps`` and ``error_ps``;
        ``length_mm``, ``p_MeV`` with their errors, ``cycles``, ``cycle_margin``) or
        ``{"status": reason}`` (species still missing, the pair waiting for the triplet's
        path, or the solver's refusal, e.g. an ambiguous RF cycle). The triplet's errors are
        statistical; the pair's include the path's statistical error.
    """
    result: dict[str, dict[str, Any]] = {}
    waiting = _waiting(config, "triplet", phases.get("triplet", {}))
    triplet: TripletEstimate | None = None
    if waiting:
        result["triplet"] = {"status": waiting}
    else:
        try:
            solved = stage_solver("triplet", config)(phases["triplet"], None)
        except CalibError as error:
            result["triplet"] = {"status": str(error)}
        else:
            assert isinstance(solved, TripletEstimate)
            triplet = solved
            result["triplet"] = _triplet(triplet)
    waiting = _waiting(config, "pair", phases.get("pair", {}))
    if waiting:
        result["pair"] = {"status": waiting}
    elif triplet is None:
        result["pair"] = {"status": "waiting for the triplet's path"}
    else:
        solver = stage_solver(
            "pair", config, length=triplet.length, length_error=triplet.length_error
        )
        try:
            pair = solver(phases["pair"], None)
        except CalibError as error:
            result["pair"] = {"status": str(error)}
        else:
            assert isinstance(pair, PairEstimate)
            result["pair"] = _pair(pair)
    return result
