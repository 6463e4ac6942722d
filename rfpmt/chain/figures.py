"""Figures of a simulated calibration run (written by :func:`rfpmt.io.figure_files.save_png`).

The builders return :class:`matplotlib.figure.Figure` objects made directly, without pyplot:
nothing here selects a backend, registers a figure with a GUI or keeps a reference to it, so
they are safe in a notebook or an application; the caller shows or saves them
(:func:`~rfpmt.io.figure_files.save_png` renders with the Agg canvas whatever the session's
backend is).

``hitmap``
    Reconstructed positions on the scanning circle, one panel per stage, one marker per species.
``phases``
    Histograms of the reconstructed RF phase per species, one panel per stage.
``tof``
    Flight times per species (cycle number plus unwrapped phase), measured and true.
``dt_p``
    Event-by-event Delta T of the pair and the momentum it gives with the triplet's path.
``residuals``
    Phase residuals against the simulated truth (ps) per species, one panel per stage, and the
    pulls of the two estimates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from hepunits import mm, ns, ps
from matplotlib.figure import Figure

from rfpmt.calib.cycles import unwrap
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.calib.tof import solve_pair
from rfpmt.chain.config import RunConfig, StageName
from rfpmt.chain.photons import anode_for
from rfpmt.chain.records import SpeciesRun, StageResult, circular_residual
from rfpmt.core.typing import FloatArray
from rfpmt.io.figure_files import LEGEND, new_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "RUN_FIGURES",
    "dt_p_figure",
    "hitmap_figure",
    "phases_figure",
    "residuals_figure",
    "run_figures",
    "tof_figure",
]

_MARKERS = ("o", "s", "^", "D", "v", "P", "X")

RUN_FIGURES = ("hitmap", "phases", "tof", "dt_p", "residuals")
"""Names of the figures of :func:`run_figures`, in order (each saved as ``<name>.png``)."""


def _colours(runs: Mapping[str, SpeciesRun]) -> dict[str, str]:
    """One colour per run key, the same in every figure."""
    return {key: f"C{index}" for index, key in enumerate(runs)}


def _circular_spread(phase: FloatArray) -> float:
    """Circular variance of phases (0 all equal, 1 uniform)."""
    if phase.size == 0:
        return 0.0
    return 1.0 - float(np.abs(np.mean(np.exp(2j * math.pi * phase))))


def _by_stage(runs: Mapping[str, SpeciesRun]) -> dict[StageName, list[str]]:
    """The run keys of each stage, stages and keys in the order of ``runs``."""
    stages: dict[StageName, list[str]] = {}
    for key, run in runs.items():
        stages.setdefault(run.stage, []).append(key)
    return stages


def hitmap_figure(runs: Mapping[str, SpeciesRun], config: RunConfig) -> Figure:
    """Reconstructed positions on the scanning circle (mm): one panel per stage.

    Each species has hollow markers of its own shape, and the narrower a species' spread the
    higher it is drawn, so a narrow cluster (the e+ inside the deuterons) stays visible.
    """
    radius = anode_for(config).radius
    stages = _by_stage(runs)
    colours = _colours(runs)
    figure = new_figure(4.6 * len(stages), 5.0)
    angle = np.linspace(0.0, 2.0 * math.pi, 361)
    panels = figure.subplots(1, len(stages), squeeze=False)[0]
    for axes, (stage, keys) in zip(panels, stages.items(), strict=True):
        sweep = config.stage(stage).sweep_phase
        axes.plot(radius * np.cos(angle) / mm, radius * np.sin(angle) / mm, color="0.85", lw=1)
        widest_first = sorted(keys, key=lambda k: -_circular_spread(runs[k].phase))
        for key in keys:
            theta = 2.0 * math.pi * (runs[key].phase + sweep)
            axes.scatter(
                radius * np.cos(theta) / mm,
                radius * np.sin(theta) / mm,
                s=14,
                marker=_MARKERS[list(runs).index(key) % len(_MARKERS)],
                facecolors="none",
                edgecolors=colours[key],
                linewidths=0.8,
                alpha=0.7,
                zorder=2 + widest_first.index(key),
                label=runs[key].species,
            )
        axes.set(xlabel="x (mm)", ylabel="y (mm)", title=f"{stage} run", aspect="equal")
        axes.legend(loc="center", markerscale=1.8, **LEGEND)
    return figure


def _histograms_by_stage(
    panels: Sequence[Axes],
    runs: Mapping[str, SpeciesRun],
    values: Mapping[str, FloatArray],
    bins: int,
    value_range: tuple[float, float],
    xlabel: str,
) -> None:
    """Step histograms of ``values`` (by run key) in one panel per stage, a legend of species."""
    colours = _colours(runs)
    for axes, (stage, keys) in zip(panels, _by_stage(runs).items(), strict=True):
        for key in keys:
            axes.hist(
                values[key],
                bins=bins,
                range=value_range,
                histtype="step",
                color=colours[key],
                label=runs[key].species,
            )
        axes.set(xlabel=xlabel, ylabel="particles per bin", title=f"{stage} run")
        axes.legend(**LEGEND)


def phases_figure(runs: Mapping[str, SpeciesRun]) -> Figure:
    """Histograms of the reconstructed RF phase (turns) per species, one panel per stage."""
    n_stages = len(_by_stage(runs))
    figure = new_figure(4.0 * n_stages, 3.8)
    panels = figure.subplots(1, n_stages, squeeze=False)[0]
    phases = {key: run.phase for key, run in runs.items()}
    _histograms_by_stage(panels, runs, phases, 200, (0.0, 1.0), "RF phase (turns)")
    return figure


def _times(run: SpeciesRun, result: StageResult, period: float, phase: FloatArray) -> FloatArray:
    """Flight times (ns) of ``phase`` in the cycle of the stage's mean time of the species."""
    mean = result.estimate.mean_times[run.species]
    return np.asarray((mean.cycle + unwrap(phase, mean.phase)) * period)


def tof_figure(
    runs: Mapping[str, SpeciesRun], triplet: StageResult, pair: StageResult, config: RunConfig
) -> Figure:
    """Measured and true flight times (ns) per species, with the mean time of the estimate."""
    period = 1.0 / config.setup.rf_frequency
    results = {"triplet": triplet, "pair": pair}
    figure = new_figure(3.0 * len(runs), 3.4)
    for axes, (key, run) in zip(
        np.atleast_1d(figure.subplots(1, len(runs))), runs.items(), strict=True
    ):
        result = results[run.stage]
        measured = _times(run, result, period, run.phase)
        true = _times(run, result, period, run.phase_true)
        bins = np.histogram_bin_edges(np.concatenate([measured, true]), bins=60)
        axes.hist(measured, bins=bins, histtype="step", color="C0", label="measured")
        axes.hist(true, bins=bins, histtype="step", color="C1", ls="--", label="true")
        mean = result.estimate.mean_times[run.species].time
        axes.axvline(mean / ns, color="k", lw=0.8, label="mean measured time")
        axes.set(xlabel="t (ns)", ylabel="particles per bin", title=key)
        axes.xaxis.get_major_locator().set_params(nbins=4)
    figure.legend(
        *figure.axes[0].get_legend_handles_labels(), loc="outside upper center", ncols=3, **LEGEND
    )
    return figure


def dt_p_figure(
    runs: Mapping[str, SpeciesRun], triplet: StageResult, pair: StageResult, config: RunConfig
) -> Figure:
    """Delta T (ps) of the pair event by event and the momentum (MeV/c) each pair gives."""
    period = 1.0 / config.setup.rf_frequency
    light, heavy = (runs[f"pair/{s}"] for s in config.pair.species)
    offsets = pair.estimate.time_offsets
    t_light = _times(light, pair, period, light.phase) - offsets[light.species]
    t_heavy = _times(heavy, pair, period, heavy.phase) - offsets[heavy.species]
    n = min(t_light.size, t_heavy.size)
    dts = t_heavy[:n] - t_light[:n]
    dts = dts[dts > 0]
    figure = new_figure(9.0, 3.6)
    left, right = figure.subplots(1, 2)
    left.hist(dts / ps, bins=80, histtype="step", color="C0")
    left.axvline(pair.estimate.dt / ps, color="r", label="estimate (mean)")  # type: ignore[union-attr]
    left.set(
        xlabel="Delta T (ps)",
        ylabel="pairs per bin",
        title="Delta T " + "-".join(config.pair.species),
    )
    left.xaxis.get_major_locator().set_params(nbins=5)
    left.legend(**LEGEND)
    p = np.asarray(
        solve_pair(dts, triplet.value, particle_mass(light.species), particle_mass(heavy.species)).p
    )
    right.hist(p, bins=80, histtype="step", color="C0")
    right.axvline(pair.truth, color="k", label="truth")
    right.axvline(pair.value, color="r", ls="--", label="estimate")
    right.set(xlabel="p (MeV/c)", ylabel="pairs per bin", title="momentum per event pair")
    right.legend(**LEGEND)
    return figure


def residuals_figure(
    runs: Mapping[str, SpeciesRun], triplet: StageResult, pair: StageResult, config: RunConfig
) -> Figure:
    """Phase residuals against the truth (ps) per species, one panel per stage, and the pull
    of each stage's estimate."""
    period = 1.0 / config.setup.rf_frequency
    residuals = {
        key: circular_residual(run.phase, run.phase_true) * period / ps for key, run in runs.items()
    }
    # the 99th percentile of the widest species sets the range: the peaks get the bins
    half = max(
        [1.0] + [1.1 * float(np.percentile(np.abs(r), 99)) for r in residuals.values() if r.size]
    )
    n_stages = len(_by_stage(runs))
    figure = new_figure(3.6 * (n_stages + 1), 3.6)
    *panels, pulls = figure.subplots(1, n_stages + 1)
    _histograms_by_stage(panels, runs, residuals, 80, (-half, half), "phase - truth (ps)")
    pulls.bar(["L (triplet)", "p (pair)"], [triplet.pull, pair.pull], color="C0")
    pulls.axhline(0, color="k", lw=0.5)
    pulls.set(
        xlabel="estimated quantity",
        ylabel="pull (stat + syst)",
        ylim=(-4, 4),
        title="(estimate - truth) / error",
    )
    return figure


def run_figures(
    runs: Mapping[str, SpeciesRun], triplet: StageResult, pair: StageResult, config: RunConfig
) -> dict[str, Figure]:
    """The figures of a run by name (:data:`~rfpmt.chain.figures.RUN_FIGURES`), for
    :func:`~rfpmt.io.figure_files.save_figures`.

    Parameters
    ----------
    runs : mapping of str to SpeciesRun
        The species runs keyed ``"<stage>/<species>"``, with their phases in turns.
    triplet, pair : StageResult
        The two stage estimates of the run.
    config : RunConfig
        The run's configuration (RF frequency, sweep phases, pair species).

    Returns
    -------
    dict of str to matplotlib.figure.Figure
    """
    return {
        "hitmap": hitmap_figure(runs, config),
        "phases": phases_figure(runs),
        "tof": tof_figure(runs, triplet, pair, config),
        "dt_p": dt_p_figure(runs, triplet, pair, config),
        "residuals": residuals_figure(runs, triplet, pair, config),
    }
